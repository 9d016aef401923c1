"""The command line (python -m lpvff) and its progress line.

Modules: main, progress.
"""
