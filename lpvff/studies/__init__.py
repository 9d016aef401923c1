"""Studies that use the layers below: the paper's benchmark, the noise study, the robustness sweep, the book's analysis and plotting glue.

Modules: analysis, benchmark, noise_study, plotting, robustness.
"""
