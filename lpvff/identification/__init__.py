"""Identifying a model from a record: raw, low-pass and increments noise models (identify), and instrumental variables (iv).

Modules: identify, iv.
"""
