"""Exceptions raised for bad user input.

Every error that a user can cause (a malformed data file, an impossible
setting) is raised as an :class:`LpvffError` with a one-line message naming
the problem; the command line prints that line and exits non-zero.
"""


class LpvffError(ValueError):
    """Base class of all user-facing errors in :mod:`lpvff`."""


class DataError(LpvffError):
    """A data file is missing, malformed or unsuitable for the requested use."""


class SolverError(LpvffError):
    """A problem is too large or ill-posed for the requested solver."""
