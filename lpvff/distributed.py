"""The block reduction of the scalable solver on ``dask.distributed``: ``identify --workers N`` and
``identify --scheduler ADDRESS``.

A weight-space fit needs of the data only their :class:`~lpvff.estimator.WeightStatistics` (the
triangular factor of ``[H | w]``, the sums of squares and the rho range). Disjoint rows reduce
independently, and :meth:`~lpvff.estimator.WeightStatistics.merge` combines two reductions in any
order. :func:`reduction_on` installs a reducer that cuts the rows into parts, reduces each part on a
worker (:meth:`~lpvff.estimator.WeightStatistics.from_samples`), and merges the parts pairwise as a
binary tree on the workers; the estimator's hyperparameter search then runs in this process on the
merged statistics, which are a few hundred numbers squared. The result equals the in-process one to
round-off (the QR factors merge in another order).

dask is imported only here, and only when a cluster is asked for; it is an optional dependency.
What a real cluster needs: the same Python, numpy, scipy and lpvff on every worker (the tasks are
pickled functions of lpvff), a scheduler address the workers and this process reach, and, for
records larger than this process's memory, the data on storage the workers share, so that each
reads its own rows (here the parts are sent from this process, which holds the fitted samples).
"""
from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np

from . import estimator
from .errors import LpvffError
from .estimator import WeightStatistics

__all__ = ["reduction_on", "reduce_on", "MIN_PART_ROWS"]

MIN_PART_ROWS = 1 << 15
"""Fewest rows of one part (fewer parts than this would cost more in transport than they save)."""


def _merge(a: WeightStatistics, b: WeightStatistics) -> WeightStatistics:
    return a.merge(b)


def _part(rho, regressors, w, bases, chunk):
    return WeightStatistics.from_samples(rho, regressors, w, bases, chunk)


def reduce_on(client, rho, regressors: dict, w, bases: dict, chunk: int = 4096,
              parts: int | None = None) -> WeightStatistics:
    """:meth:`WeightStatistics.from_samples` of the rows, part by part on the workers of ``client``,
    merged as a binary tree on the workers."""
    n = len(w)
    workers = max(1, len(client.scheduler_info().get("workers", {})))
    parts = parts or max(1, min(4 * workers, n // MIN_PART_ROWS))
    # part boundaries on multiples of the chunk, so that every part reduces whole chunks
    size = max(chunk, int(math.ceil(n / parts / chunk)) * chunk)
    edges = list(range(0, n, size)) + [n]
    futures = []
    for a, b in zip(edges[:-1], edges[1:]):
        data = client.scatter([np.ascontiguousarray(rho[a:b]),
                               {k: np.ascontiguousarray(v[a:b]) for k, v in regressors.items()},
                               np.ascontiguousarray(w[a:b])])
        futures.append(client.submit(_part, *data, bases, chunk, pure=False))
    while len(futures) > 1:
        nxt = [client.submit(_merge, futures[i], futures[i + 1], pure=False)
               for i in range(0, len(futures) - 1, 2)]
        if len(futures) % 2:
            nxt.append(futures[-1])
        futures = nxt
    return futures[0].result()


@contextmanager
def reduction_on(workers: int | None = None, scheduler: str | None = None):
    """Run every :meth:`WeightStatistics.reduce` in the block on a dask cluster: a local one of
    ``workers`` processes, or the running scheduler at ``scheduler``. Yields the client."""
    if (workers is None) == (scheduler is None):
        raise LpvffError("give either a number of workers or a scheduler address")
    if workers is not None and workers < 1:
        raise LpvffError(f"--workers must be at least 1, got {workers}")
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise LpvffError("--workers and --scheduler need dask.distributed (pip install dask distributed)") from None
    cluster = None
    try:
        if workers is not None:
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise LpvffError(f"cannot reach the dask scheduler {scheduler or '(local cluster)'}: {exc}") from None
    previous = estimator.REDUCER
    estimator.REDUCER = lambda rho, reg, w, bases, chunk=4096: reduce_on(client, rho, reg, w, bases, chunk)
    try:
        yield client
    finally:
        estimator.REDUCER = previous
        client.close()
        if cluster is not None:
            cluster.close()
