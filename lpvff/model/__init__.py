"""The feedforward model as data: terms, specs, model files, u_ff = d^n/dt^n w_ff, and the paper's Section 5.2 feedforwards with the plant's true parameters.

Modules: paper, spec.
"""
