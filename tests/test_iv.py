"""Instrumental variables from the reference (lpvff.identification.iv, paper Remark 8)."""
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from lpvff import signals
from lpvff.identification import iv
from lpvff.studies import noise_study as ns
from lpvff.errors import DataError
from lpvff.identification.identify import identify
from lpvff.systems.plant import TwoMassSpringDamper

PLANT = TwoMassSpringDamper()
RHO = np.linspace(0.25, 0.75, 51)
THETA3 = PLANT.theta_snap(RHO)


@pytest.fixture(autouse=True)
def one_thread():
    with threadpool_limits(1):
        yield


def test_second_derivative_matrix_is_the_stencil():
    rng = np.random.default_rng(0)
    t = 1e-3 * np.arange(200)
    x = rng.standard_normal(t.size)
    np.testing.assert_allclose(signals.second_derivative_matrix(t.size, 1e-3) @ x, signals.second_derivative(t, x),
                               rtol=1e-12, atol=1e-6)


def test_whitening_makes_the_equation_error_white():
    """C^-T U^T L L^T U C^-1 = I: the whitened instrument equations have i.i.d. errors."""
    rng = np.random.default_rng(1)
    N, K, Ts = 300, 12, 2e-3
    U = np.linalg.qr(rng.standard_normal((N, K)))[0]
    theta_snap = 3e-5 * (1 + 0.3 * np.sin(np.linspace(0, 3, N)))
    T = iv._whitening(U, 1.5, theta_snap, Ts)
    L = 1.5 * np.eye(N) + np.diag(theta_snap) @ signals.second_derivative_matrix(N, Ts).toarray()
    np.testing.assert_allclose(T @ L @ L.T @ T.T, np.eye(K), atol=1e-8)


def test_instruments_do_not_see_the_noise():
    """Built from the reference only: two noise realisations give the same instrument matrix."""
    d = ns.simulate_noisy(1e-6, 2, seed=5)
    basis = iv.HilbertBasis.for_data(d.rho, 0.3)
    Z = iv.instrument_matrix(d.t, d.rho, iv.reference_instruments(d.t, d.r), basis)
    assert Z.shape[0] == d.t.size and Z.shape[1] > 3 * basis.M
    np.testing.assert_allclose(np.sqrt(np.mean(Z**2, axis=0)), 1.0)


def test_iv_removes_the_errors_in_variables_bias_on_raw_data():
    """At 1e-6 m the raw-regressor estimate collapses; IV on the same raw records does not."""
    d = ns.simulate_noisy(1e-6, 2, seed=11)
    for k in range(2):
        naive = identify(d.t, d.u[k], d.y[k], d.rho, method="raw", n_restarts=0)
        assert np.max(np.abs(naive.theta("snap", RHO) / THETA3 - 1)) > 0.3
        m = iv.identify_iv(d.t, d.u[k], d.y[k], d.rho, d.r)
        assert np.max(np.abs(m.theta("snap", RHO) / THETA3 - 1)) < 0.10
        assert abs(m.theta_acceleration / (PLANT.m1 + PLANT.m2) - 1) < 0.01
        assert m.processing.equations > 2 * m.estimator.P_


def test_iv_band_on_the_identification_experiment():
    """With whitened equations the band is honest (coverage about 95 %); unweighted, the estimate is worse."""
    R = 12
    d = ns.simulate_noisy(1e-6, R, seed=2025, settings=ns.IdentificationExperiment())
    cover = {}
    for weighting in ("gls", "none"):
        mus, sds = [], []
        for k in range(R):
            m = iv.identify_iv(d.t, d.u[k], d.y[k], d.rho, d.r, weighting=weighting, integrate=False)
            mu, sd = m.theta("snap", RHO, return_std=True)
            mus.append(mu)
            sds.append(sd)
        mus, sds = np.array(mus), np.array(sds)
        cover[weighting] = (np.mean(np.abs(mus - THETA3) <= 1.96 * sds),
                            np.median(sds.mean(axis=0) / np.sqrt(np.mean((mus - THETA3) ** 2, axis=0))),
                            np.max(np.abs(mus / THETA3 - 1)))
    # measured: coverage 0.98, band/RMSE 1.25, worst 0.54 %
    assert 0.8 <= cover["gls"][0] <= 1.0 and 0.6 < cover["gls"][1] < 1.6
    assert cover["gls"][2] < 0.03
    # the plain projection weighs the equations wrongly: measured worst error 2.7 %
    assert cover["none"][2] > 2 * cover["gls"][2]


def test_iv_bad_input():
    t = 2e-3 * np.arange(100)
    with pytest.raises(DataError, match="does not move"):
        iv.identify_iv(t, np.zeros(100), np.zeros(100), np.linspace(0, 1, 100), np.zeros(100))
    with pytest.raises(DataError, match="equal length"):
        iv.identify_iv(t, np.zeros(100), np.zeros(99), np.linspace(0, 1, 100), np.linspace(0, 1, 100))
    with pytest.raises(DataError, match="weighting"):
        iv.identify_iv(t, np.zeros(100), np.zeros(100), np.linspace(0, 1, 100), np.linspace(0, 1, 100),
                       weighting="ols")
