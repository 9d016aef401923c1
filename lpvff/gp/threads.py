"""How many threads the BLAS under numpy and scipy may use while the package computes.

The package's linear algebra is many small and medium problems (QR factors of a few thousand rows,
Cholesky factors of a few hundred, thousands of likelihood evaluations). A multi-threaded OpenBLAS
spends more time waking and synchronising its threads on such problems than it saves: on a 2-core
machine ``identify`` of a 3000-sample record ran 1.3-2.5 times slower with ``OPENBLAS_NUM_THREADS``
unset than with it set to 1 (issue 18), and results moved with the thread count: with
``OPENBLAS_NUM_THREADS=2`` the robot's kernel fits of chapter 7 ended at hyperparameters that differ
in the fourth digit. So the heavy computations run under :func:`limited_blas` (via
:func:`limits_blas`), with :mod:`threadpoolctl`, whatever the thread pools of the process:

* ``LPVFF_BLAS_THREADS=N`` sets the limit explicitly (``0``: no limit, BLAS as the process has it);
* otherwise BLAS runs on :data:`DEFAULT_THREADS` thread, also when ``OPENBLAS_NUM_THREADS``,
  ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS`` or ``BLIS_NUM_THREADS`` is set (they set the thread
  pools of the rest of the process): the package's results are then the same under any of them.
"""
from __future__ import annotations

import functools
import os
import threading
from contextlib import contextmanager

from threadpoolctl import ThreadpoolController

__all__ = ["limited_blas", "limits_blas", "blas_limit", "available_cores", "DEFAULT_THREADS", "LIMIT_ENV"]

DEFAULT_THREADS = 1
LIMIT_ENV = "LPVFF_BLAS_THREADS"
USER_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


def blas_limit() -> int | None:
    """The thread limit in force (None: leave BLAS as it is)."""
    value = os.environ.get(LIMIT_ENV, "").strip()
    if value:
        try:
            n = int(value)
        except ValueError:
            raise ValueError(f"{LIMIT_ENV}={value!r} is not a whole number of threads") from None
        return None if n <= 0 else n
    return DEFAULT_THREADS


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:            # not Linux
        return os.cpu_count() or 1


_state = threading.local()        # the limit in force in this thread's outermost limited block


@functools.lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    # finding the loaded BLAS libraries costs about 5 ms: done once, at the first limited block
    # (numpy's and scipy's BLAS are loaded by then: the callers import scipy.linalg)
    return ThreadpoolController()


@contextmanager
def limited_blas():
    """Run the block with BLAS limited to :func:`blas_limit` threads.

    Nested use costs nothing: inside a block already limited to the same number of threads the
    thread pools are left as they are (the estimator's fit runs inside identify, inside diagnose)."""
    limit = blas_limit()
    if limit is None or getattr(_state, "limit", None) == limit:
        yield
        return
    outer = getattr(_state, "limit", None)
    with _controller().limit(limits=limit, user_api="blas"):
        _state.limit = limit
        try:
            yield
        finally:
            _state.limit = outer


def limits_blas(func):
    """Decorator: run ``func`` under :func:`limited_blas`."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with limited_blas():
            return func(*args, **kwargs)
    return wrapper
