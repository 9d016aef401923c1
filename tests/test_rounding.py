"""A coarse DAC's rounding noise in the posterior band (lpvff.identification.rounding)."""
import numpy as np
import pytest

from lpvff import signals
from lpvff.errors import LpvffError
from lpvff.identification.identify import identify
from lpvff.identification.rounding import chain_adjoint, integral_adjoint, with_rounding_noise
from lpvff.model.spec import force_integral
from lpvff.studies.benchmark import BenchmarkSettings
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, multi_move

PLANT = TwoMassSpringDamper()


@pytest.mark.parametrize("n", [1, 2])
def test_integral_adjoint_is_the_transpose_of_the_integral(n):
    """<M u, z> = <u, M^T z>: the integral's dense matrix (the identity integrated column by column)."""
    t = 2e-3 * np.arange(300)
    M = force_integral(t, np.eye(t.size), n)
    Z = np.random.default_rng(n).standard_normal((t.size, 3))
    np.testing.assert_allclose(integral_adjoint(t, Z, n), M.T @ Z, rtol=0, atol=1e-13 * np.abs(M.T @ Z).max())


def test_chain_adjoint_matches_the_dense_chain_away_from_the_filters_ends():
    """The low-pass is applied for its own transpose: exact in the interior, off only within the
    filter's reach of the ends, which identify trims (one cutoff period)."""
    t = 2e-3 * np.arange(600)
    cutoff = 20.0
    M = signals.lowpass(t, force_integral(t, np.eye(t.size), 2), cutoff)
    trim = int(np.ceil(1 / (cutoff * 2e-3)))
    keep = np.arange(trim, t.size - trim)[::7]
    V = np.random.default_rng(0).standard_normal((keep.size, 4))
    Z = np.zeros((t.size, 4))
    Z[keep] = V
    exact = M[keep].T @ V
    err = np.linalg.norm(chain_adjoint(t, Z, cutoff, 2) - exact) / np.linalg.norm(exact)
    assert err < 1e-2


@pytest.fixture(scope="module")
def records():
    """Two closed-loop records of the 0.2 -> 0.8 -> 0.2 m move at 1e-7 m (tests/test_faults.py's)."""
    s = BenchmarkSettings()
    tr = multi_move((0.2, 0.8, 0.2), Bounds(0.5, 1.0, 4.0, 16.0), Ts=s.Ts, dwell=0.5)
    n = int(round(tr.duration / s.Ts)) + 1
    noise = 1e-7 * np.random.default_rng(3).standard_normal((2, n))
    return simulate(tr, None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, noise=noise)


def test_band_of_white_rounding_noise_is_its_monte_carlo_spread(records):
    """The added variance of theta_snap equals the spread of the estimate when white uniform noise of
    the step's variance is added to u, the data pushed through identify's own chain (forward: the
    integral, the filter, the rows) and the fitted smoother (hyperparameters kept)."""
    d, q = records, 1e-3
    ident = identify(d.t, d.u[0], d.y[0], d.r, integrate=False)
    g = np.linspace(0.25, 0.75, 11)
    _, sd0 = ident.theta("snap", g, return_std=True)
    _, sd1 = with_rounding_noise(ident, d.t, d.y[0], None, q).theta("snap", g, return_std=True)
    predicted = np.sqrt(sd1**2 - sd0**2)
    rows = ident.processing.sample_index
    rng = np.random.default_rng(5)
    draws = []
    for _ in range(400):
        e = rng.uniform(-q / 2, q / 2, d.t.size)
        dw = signals.lowpass(d.t, force_integral(d.t, e, 2), ident.cutoff)[rows]
        draws.append(ident.estimator.predict_for(dw, "snap", g))
    spread = np.std(draws, axis=0)
    np.testing.assert_allclose(predicted, spread, rtol=0.15)     # 400 draws: about 4 % sampling error


def test_the_two_ways_of_the_gram_agree(records):
    """H^T (M M^T) H on the fitted rows' unit vectors equals (M^T H)^T (M^T H) on the columns."""
    from lpvff.identification import rounding
    from lpvff.identification.identify import fitted_parts

    d = records
    ident = identify(d.t, d.u[0], d.y[0], d.r)
    parts, _ = fitted_parts(d.t, d.y[0], None)
    ests = rounding._carrying(ident)
    args = (ests, rounding._rows(ident, parts), d.t, parts, ident.cutoff, 2, 4)
    by_rows, by_columns = rounding._grams(*args, path="rows"), rounding._grams(*args, path="columns")
    assert len(ests) >= 2                     # the estimator and the mixture's components
    for a, b in zip(by_rows, by_columns):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())


def test_rounding_noise_leaves_the_mean_and_widens_the_band(records):
    d = records
    ident = identify(d.t, d.u[0], d.y[0], d.r)
    wide = with_rounding_noise(ident, d.t, d.y[0], None, 1e-3)
    g = ident.grid()
    m0, sd0 = ident.theta("snap", g, return_std=True)
    m1, sd1 = wide.theta("snap", g, return_std=True)
    np.testing.assert_array_equal(m0, m1)
    assert np.all(sd1 > sd0) and wide.rounding_step == 1e-3 and ident.rounding_step is None
    assert "rounding noise of a DAC step of 0.001 N" in wide.summary()


def test_the_band_with_rounding_noise_covers_theta_snap_under_a_10_mN_dac(records):
    """With u on a 10 mN grid the posterior band misses the truth on most of the grid; with the rounding
    noise in it, it covers the truth (as an honest 95 % band would, here on both records)."""
    d, q = records, 1e-2
    plain, wide = [], []
    for k in range(2):
        u = np.round(d.u[k] / q) * q
        ident = identify(d.t, u, d.y[k], d.r)
        widened = with_rounding_noise(ident, d.t, d.y[k], None, q)
        g = ident.grid()
        for out, it in ((plain, ident), (wide, widened)):
            m, sd = it.theta("snap", g, return_std=True)
            out.append(np.mean(np.abs(m - PLANT.theta_snap(g)) <= 1.96 * sd))
    assert np.mean(plain) < 0.5
    assert np.mean(wide) >= 0.9


def test_rounding_noise_is_refused_where_the_chain_does_not_apply(records):
    d = records
    inc = identify(d.t, d.u[0], d.y[0], d.r, noise_model="increments")
    with pytest.raises(LpvffError, match="noise model 'w'"):
        with_rounding_noise(inc, d.t, d.y[0], None, 1e-3)
    ident = identify(d.t, d.u[0], d.y[0], d.r)
    with pytest.raises(LpvffError, match="positive"):
        with_rounding_noise(ident, d.t, d.y[0], None, 0.0)
    with pytest.raises(LpvffError, match="does not match"):
        with_rounding_noise(ident, d.t[:2000], d.y[0][:2000], None, 1e-3)
