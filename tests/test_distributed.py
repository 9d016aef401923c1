"""identify --workers: the block reduction on a dask.distributed LocalCluster of 2 processes equals
the in-process reduction (bit for bit: the parts merge in the in-process order)."""
import os

import numpy as np
import pytest

from lpvff.gp.basis import HilbertBasis
from lpvff.gp.estimator import KernelEstimator, WeightStatistics
from lpvff.gp.kernels import ConstantKernel, SquaredExponential

try:
    import distributed  # noqa: F401
    HAVE_DASK = True
except ImportError:
    HAVE_DASK = False

needs_dask = pytest.mark.skipif(not HAVE_DASK and not os.environ.get("CI"),
                                reason="dask.distributed is not installed (pip install dask distributed)")


def _data(n=200_000, seed=0):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.2, 0.8, n)
    reg = {"a": rng.standard_normal(n), "s": rng.standard_normal(n)}
    w = 1.5 * reg["a"] + (1 + 0.5 * np.sin(6 * rho)) * reg["s"] + 1e-2 * rng.standard_normal(n)
    return rho, reg, w


@pytest.fixture(scope="module")
def cluster():
    from lpvff.gp.distributed import reduction_on

    with reduction_on(workers=2) as client:
        yield client


@needs_dask
def test_statistics_on_two_worker_processes_equal_the_in_process_ones(cluster):
    from lpvff.gp.distributed import reduce_on

    rho, reg, w = _data()
    bases = {"a": None, "s": HilbertBasis(0.5, 0.4, 24)}
    here = WeightStatistics.from_samples(rho, reg, w, bases)
    there = reduce_on(cluster, rho, reg, w, bases, parts=7)
    assert len(cluster.scheduler_info()["workers"]) == 2
    assert there.n == here.n == w.size and there.rho_range == here.rho_range
    # the same factors, merged in the same order: equal bit for bit
    np.testing.assert_array_equal(there._Ra, here._Ra)
    assert there.sum_squares == here.sum_squares
    for k in here.sum_squares:
        assert there.sum_squares[k] == pytest.approx(here.sum_squares[k], rel=1e-12)
    # R is unique up to the signs of its rows: compare R^T R, R^T z and the residual
    g0, g1 = here.R.T @ here.R, there.R.T @ there.R
    np.testing.assert_allclose(g1, g0, rtol=0, atol=1e-10 * np.max(np.abs(g0)))
    np.testing.assert_allclose(there.R.T @ there.z, here.R.T @ here.z, rtol=0,
                               atol=1e-10 * np.max(np.abs(here.R.T @ here.z)))
    assert there.r0 == pytest.approx(here.r0, rel=1e-8)
    # and against the normal equations formed directly (an independent computation)
    H = np.column_stack([reg["a"], bases["s"](rho) * reg["s"][:, None]])
    np.testing.assert_allclose(g1, H.T @ H, rtol=0, atol=1e-10 * np.max(np.abs(g0)))


@needs_dask
def test_a_fit_through_the_cluster_equals_the_fit_in_process(cluster):
    from lpvff.gp import estimator

    rho, reg, w = _data(60_000, seed=1)
    kernels = {"a": ConstantKernel(1.0), "s": SquaredExponential(1.0, 0.3)}
    there = KernelEstimator(dict(kernels), solver="scalable").fit(rho, reg, w)
    reducer, estimator.REDUCER = estimator.REDUCER, None
    try:
        here = KernelEstimator(dict(kernels), solver="scalable").fit(rho, reg, w)
    finally:
        estimator.REDUCER = reducer
    assert reducer is not None                            # the fit above ran on the cluster
    grid = np.linspace(0.2, 0.8, 31)
    np.testing.assert_array_equal(there.predict("s", grid), here.predict("s", grid))
    assert there.log_marginal_likelihood_value_ == here.log_marginal_likelihood_value_
