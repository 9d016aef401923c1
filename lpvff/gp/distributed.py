"""The block reduction of the scalable solver on ``dask.distributed``: ``identify --workers N`` and
``identify --scheduler ADDRESS``.

A weight-space fit needs of the data only their :class:`~lpvff.gp.estimator.WeightStatistics` (the
triangular factor of ``[H | w]``, the sums of squares and the rho range). Disjoint rows reduce
independently, and :meth:`~lpvff.gp.estimator.WeightStatistics.merge` combines two reductions in any
order. :func:`reduction_on` installs a reducer that cuts the rows into parts, reduces each part on a
worker (:meth:`~lpvff.gp.estimator.WeightStatistics.from_samples`), and merges the parts on the
workers in the order of the in-process reduction's binary counter; the estimator's hyperparameter
search then runs in this process on the merged statistics, which are a few hundred numbers
squared. The statistics equal the in-process ones bit for bit (:func:`reduce_on`).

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

from lpvff.gp import estimator
from lpvff.errors import LpvffError
from lpvff.gp.estimator import WeightStatistics

__all__ = ["reduction_on", "reduce_on", "MIN_PART_ROWS"]

MIN_PART_ROWS = 1 << 15
"""Fewest rows of one part (fewer parts than this would cost more in transport than they save)."""


def _merge(a: WeightStatistics, b: WeightStatistics) -> WeightStatistics:
    return a.merge(b)


def _part(rho, regressors, w, bases, chunk):
    return WeightStatistics.from_samples(rho, regressors, w, bases, chunk)


def reduce_on(client, rho, regressors: dict, w, bases: dict, chunk: int = 4096,
              parts: int | None = None) -> WeightStatistics:
    """:meth:`WeightStatistics.from_samples` of the rows, part by part on the workers of ``client``.

    The parts are ``2^k`` chunks each (the last one may be shorter), and they merge on the workers
    in the order of :meth:`WeightStatistics.update`'s binary counter: every triangular factor is
    then the one the in-process reduction forms, and the sums of squares are summed here in its
    order, so the statistics equal the in-process ones bit for bit (given the same BLAS on the
    workers, which dask starts single-threaded)."""
    n = len(w)
    workers = max(1, len(client.scheduler_info().get("workers", {})))
    chunks = max(1, math.ceil(n / chunk))
    want = parts or max(1, min(4 * workers, n // MIN_PART_ROWS))
    per = 1 << max(0, math.ceil(math.log2(max(1.0, chunks / want))))
    size = per * chunk
    edges = list(range(0, n, size)) + [n]
    futures, held = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        # hash=False: a key of its own (the same rows scattered again, as the length-scale grid does,
        # would share the key of an earlier scatter whose release then drops them under this task)
        data = client.scatter([np.ascontiguousarray(rho[a:b]),
                               {k: np.ascontiguousarray(v[a:b]) for k, v in regressors.items()},
                               np.ascontiguousarray(w[a:b])], hash=False)
        held.append(data)                   # held until the result is in
        futures.append((b - a == size, client.submit(_part, *data, bases, chunk, pure=False)))
    levels: list = []
    for whole, f in futures:
        if not whole:
            continue
        carry, i = f, 0
        while True:
            if i == len(levels):
                levels.append(carry)
                break
            if levels[i] is None:
                levels[i] = carry
                break
            carry = client.submit(_merge, levels[i], carry, pure=False)
            levels[i] = None
            i += 1
    tail = [f for whole, f in futures if not whole]
    fold = tail + [lv for lv in levels if lv is not None]       # from the latest rows to the earliest
    out = fold[0]
    for r in fold[1:]:
        out = client.submit(_merge, r, out, pure=False)
    st = out.result()
    # the sums of squares in the in-process order (sums of partial sums would round differently)
    sums: dict[str, float] = {}
    for i in range(0, n, chunk):
        for name in bases:
            phi = np.asarray(regressors[name][i:i + chunk], dtype=float)
            sums[name] = sums.get(name, 0.0) + float(phi @ phi)
        wb = np.asarray(w[i:i + chunk], dtype=float)
        sums["w"] = sums.get("w", 0.0) + float(wb @ wb)
    st.sum_squares = sums
    return st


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
