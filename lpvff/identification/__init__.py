"""Identifying a model from a record: raw, low-pass and increments noise models (identify), and instrumental variables (iv).

Modules: identify, iv, batches (a record too long to hold, in batches of whole experiments).
"""
