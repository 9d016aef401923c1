"""Repository-wide pytest set-up.

``pyproject.toml`` passes ``--nbval-sanitize-with book/nbval_sanitize.cfg``; nbval opens that
path relative to the current directory.  Resolve it against the repository root instead, so that
``python -m pytest`` also works when started from a sub-directory.
"""
from pathlib import Path


def pytest_configure(config):
    path = getattr(config.option, "nbval_sanitize_with", None)
    if path and not Path(path).is_absolute() and not Path(path).exists():
        candidate = Path(config.rootpath) / path
        if candidate.exists():
            config.option.nbval_sanitize_with = str(candidate)
