"""Closing the loop on measured data: what the model lacks, judged by the evidence.

Modules: search.
"""
