"""Identification from noisy closed-loop data (lpvff.identification.identify, lpvff.studies.noise_study; paper Remarks 7-8)."""
import json
import subprocess
import sys

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from lpvff.studies import noise_study as ns
from lpvff import signals
from lpvff.errors import DataError
from lpvff.identification.identify import identify, paper_regressors
from lpvff.gp.estimator import integrate_length_scale
from lpvff.gp.kernels import SquaredExponential
from lpvff.systems.plant import TwoMassSpringDamper

PLANT = TwoMassSpringDamper()
RHO = np.linspace(0.25, 0.75, 51)
THETA3 = PLANT.theta_snap(RHO)


@pytest.fixture(autouse=True)
def one_thread():
    # the fits are small: BLAS threads only add overhead on a shared machine
    with threadpool_limits(1):
        yield


def test_noise_std_from_fourth_differences():
    """k-th differences of white noise have variance C(2k,k) sigma^2; a smooth motion adds ~nothing."""
    rng = np.random.default_rng(0)
    t = 2e-3 * np.arange(20000)
    y = 0.3 * np.sin(2 * np.pi * 0.5 * t) + 0.01 * t**2
    for sigma in (1e-8, 1e-6):
        est = signals.noise_std(y + sigma * rng.standard_normal(t.size))
        assert est == pytest.approx(sigma, rel=0.05)


def test_lowpass_commutes_with_the_model():
    """L(a int y + b y + c y'') = a int Ly + b Ly + c (Ly)'' for constant a, b, c (L is LTI)."""
    t = 2e-3 * np.arange(3000)
    y = 0.2 + 0.3 * (1 + np.tanh((t - 3.0) / 0.1)) / 2      # a smooth move, at rest at both ends
    dev = y - y[0]
    a, b, c = 1e-4, 1.5, 5e-5
    w = a * signals.integral(t, dev) + b * dev + c * signals.second_derivative(t, dev)
    # the identifier's recipe: the same zero-phase low-pass on w and on y, regressors of the filtered y
    wf = signals.lowpass(t, w, 10.0)
    reg = paper_regressors(t, signals.lowpass(t, y - y[0], 10.0) + y[0])
    model = a * reg["velocity"] + b * reg["acceleration"] + c * reg["snap"]
    snap_size = np.max(np.abs(c * reg["snap"]))
    # exact up to the filter's edge transient on the ramp int(y) (last 0.5 s left out)
    assert np.max(np.abs(wf - model)[2:-250]) < 1e-6 * snap_size


def test_cutoff_falls_with_noise_level():
    fcs = []
    for k, sigma in enumerate((1e-8, 1e-7, 1e-6)):
        d = ns.simulate_noisy(sigma, 1, seed=k)
        fcs.append(signals.choose_cutoff(d.t, d.y[0]))
        # and the noise level is read off the record itself
        assert signals.noise_std(d.y[0]) == pytest.approx(sigma, rel=0.15)
    assert fcs[0] > fcs[1] > fcs[2]


def test_averaging_periods_divides_noise_by_sqrt_R():
    d = ns.simulate_noisy(1e-6, 16, seed=5)
    y = ns.average_periods(d.y)
    assert signals.noise_std(y) == pytest.approx(1e-6 / 4, rel=0.15)


def test_naive_fails_lowpass_recovers_at_1e_6():
    d = ns.simulate_noisy(1e-6, 2, seed=11)
    for r in range(2):
        naive = identify(d.t, d.u[r], d.y[r], d.rho, method="raw", n_restarts=0)
        assert np.max(np.abs(naive.theta("snap", RHO) / THETA3 - 1)) > 0.3
        m = identify(d.t, d.u[r], d.y[r], d.rho, n_restarts=0)
        assert np.max(np.abs(m.theta("snap", RHO) / THETA3 - 1)) < 0.10
        assert abs(m.theta_acceleration / (PLANT.m1 + PLANT.m2) - 1) < 0.01


def _fits(d, realisations, **kw):
    mus, sds, acc, pb = [], [], [], []
    for r in range(realisations):
        m = identify(d.t, d.u[r], d.y[r], d.rho, n_restarts=0, **kw)
        mu, sd = m.theta("snap", RHO, return_std=True)
        mus.append(mu)
        sds.append(sd)
        acc.append(m.theta_acceleration)
        pb.append(ns.prior_bias(m, RHO, PLANT))
    return np.array(mus), np.array(sds), np.array(acc), np.array(pb)


@pytest.mark.parametrize("experiment, sigma, R, seed", [
    ("identification", 1e-7, 40, 2024), ("identification", 1e-6, 40, 2024), ("single move", 1e-7, 30, 77)])
def test_coverage_of_the_95_percent_band(experiment, sigma, R, seed):
    """The truth lies inside the reported 95 % band about 95 % of the time.

    On the identification experiment at both levels, and on the calibrated benchmark's single
    move at 1e-7 m (at 1e-6 m it is too narrow there: the next test).
    """
    settings = ns.IdentificationExperiment() if experiment == "identification" else None
    d = ns.simulate_noisy(sigma, R, seed=seed, settings=settings)
    mus, sds, acc, _ = _fits(d, R)
    inside = np.abs(mus - THETA3) <= 1.96 * sds
    # measured with these realisations: identification 0.975 and 0.966 (band/RMSE 1.13, 1.12),
    # single move 0.91 (band/RMSE 0.93); chapter 6 shows other realisations
    assert 0.85 <= inside.mean() <= 0.99
    # the band's width matches the actual error (not over- or under-confident)
    ratio = np.mean(sds, axis=0) / np.sqrt(np.mean((mus - THETA3) ** 2, axis=0))
    assert 0.7 < np.median(ratio) < 1.3
    assert np.max(np.abs(mus / THETA3 - 1)) < (0.03 if sigma < 5e-7 else 0.10)
    assert np.max(np.abs(acc / (PLANT.m1 + PLANT.m2) - 1)) < 0.01
    if experiment == "single move":
        # with the length scale plugged in instead of integrated out the band is overconfident
        # (measured 0.85 against 0.91 on these records)
        plug = _plugin(d, R)
        assert np.mean(np.abs(plug[:, 0] - THETA3) <= 1.96 * plug[:, 1]) < inside.mean() - 0.04


def _plugin(d, R):
    return np.array([identify(d.t, d.u[r], d.y[r], d.rho, n_restarts=0, integrate=False)
                     .theta("snap", RHO, return_std=True) for r in range(R)])


def test_single_move_at_1e_6_the_default_band_is_too_narrow():
    """What chapter 6 reports on the calibrated (gentle) benchmark move at 1e-6 m.

    The cutoff rule picks 4 Hz and decimation leaves about 40 samples: the default's band is
    too narrow (coverage well below 0.95) though its errors meet the 10 % target, the plugged-in
    length scale is worse still, and filtering the output only (every sample, white equation
    error theta_a n) keeps an honest band.  If the default becomes honest here, chapter 6's text
    must change with this test.
    """
    R = 30
    d = ns.simulate_noisy(1e-6, R, seed=77)
    mus, sds, acc, _ = _fits(d, R)
    cover = np.mean(np.abs(mus - THETA3) <= 1.96 * sds)
    ratio = np.median(np.mean(sds, axis=0) / np.sqrt(np.mean((mus - THETA3) ** 2, axis=0)))
    # measured: coverage 0.79, band/RMSE 0.75, worst error 4.3 %, theta_a within 1e-6
    assert 0.70 <= cover <= 0.90 and 0.6 < ratio < 0.9
    assert np.max(np.abs(mus / THETA3 - 1)) < 0.10
    assert np.max(np.abs(acc / (PLANT.m1 + PLANT.m2) - 1)) < 0.01
    plug = _plugin(d, R)
    assert np.mean(np.abs(plug[:, 0] - THETA3) <= 1.96 * plug[:, 1]) < cover - 0.04     # measured 0.70
    fo = np.array([identify(d.t, d.u[r], d.y[r], d.rho, method="filtered_output", n_restarts=0)
                   .theta("snap", RHO, return_std=True) for r in range(R)])
    fo_cover = np.mean(np.abs(fo[:, 0] - THETA3) <= 1.96 * fo[:, 1])
    fo_ratio = np.median(fo[:, 1].mean(axis=0) / np.sqrt(np.mean((fo[:, 0] - THETA3) ** 2, axis=0)))
    # measured: coverage 0.97, band/RMSE 1.03, worst error 3.7 %
    assert 0.85 <= fo_cover <= 0.99 and 0.7 < fo_ratio < 1.3
    assert np.max(np.abs(fo[:, 0] / THETA3 - 1)) < 0.10


def test_single_move_bias_is_the_priors():
    """On the benchmark's single move the estimates share a bias, and the prior alone explains most of it.

    The move accelerates near its ends only: in the cruise phase theta_snap is carried by
    the prior, whose smoothing bias (the fitted smoother applied to a noise-free target)
    is of the size of the band.  That is why the coverage there is below 95 % (chapter 6).
    """
    R = 20
    d = ns.simulate_noisy(1e-6, R, seed=2024)
    mus, sds, _, pb = _fits(d, R)
    bias = (mus / THETA3 - 1).mean(axis=0)
    prior = pb.mean(axis=0)
    # measured on the calibrated move: bias 0.92 % against 2 sd / sqrt(R) = 0.40 %; not the prior's 0.42 %
    assert np.max(np.abs(bias)) > 2 * np.median(sds / THETA3) / np.sqrt(R)   # a real, shared bias
    assert np.max(np.abs(bias - prior)) < 0.5 * np.max(np.abs(bias))        # mostly the prior's


def test_edge_trimming_removes_the_filters_model_error():
    """Filtering commutes with the integral and the derivative of the regressors except at the edges.

    With the noise-free position as regressor, the residual of the filtered fit is the plant's
    own model error (about 1e-8, the terms eq. 23a omits) once the filter's edge transients are
    dropped; keeping them (``edge=0``) adds a systematic error several times larger.
    """
    d = ns.simulate_noisy(1e-7, 1, seed=3, settings=ns.IdentificationExperiment())
    sd = {}
    for edge in (0.0, 1.0):
        m = identify(d.t, d.u[0], d.y_true[0], d.rho, cutoff=10.0, edge=edge, n_restarts=0)
        sd[edge] = np.sqrt(m.estimator.hyperparameters()["noise_variance"])
    assert sd[1.0] < 2e-8
    assert sd[0.0] > 2 * sd[1.0]          # measured: 4.7e-8 against 1.5e-8


def test_predict_for_is_the_fitted_smoother():
    """The posterior mean is linear in w: applied to the fitted w it gives the fit itself."""
    d = ns.simulate_noisy(1e-7, 1, seed=3)
    m = identify(d.t, d.u[0], d.y[0], d.rho, n_restarts=0)
    est = m.estimator
    np.testing.assert_allclose(est.predict_for(m.w, "snap", RHO), est.predict("snap", RHO), rtol=1e-6)
    np.testing.assert_allclose(est.predict_for(2 * m.w, "snap", RHO), 2 * est.predict("snap", RHO), rtol=1e-6)
    # and so is the length-scale mixture's
    np.testing.assert_allclose(m.mixture.predict_for(m.w, "snap", RHO), m.theta("snap", RHO), rtol=1e-6)
    with pytest.raises(ValueError, match="samples of the fit"):
        est.predict_for(m.w[:-1], "snap", RHO)


def test_length_scale_mixture():
    """Integrating the length scale out: a proper mixture, wider than its components where they disagree."""
    d = ns.simulate_noisy(1e-6, 1, seed=3)
    m = identify(d.t, d.u[0], d.y[0], d.rho, n_restarts=0)
    mix = m.mixture
    assert mix.weights.sum() == pytest.approx(1.0) and np.all(mix.weights >= 0)
    lo, hi = m.estimator.kernels_["snap"].length_scale_bounds
    assert mix.length_scales[0] == pytest.approx(lo) and mix.length_scales[-1] == pytest.approx(hi)
    # the most likely grid point sits next to the marginal-likelihood optimum
    best = mix.length_scales[np.argmax(mix.weights)]
    assert abs(np.log(best / m.estimator.kernels_["snap"].length_scale)) < np.log(hi / lo) / (mix.weights.size - 1)
    # law of total variance: the mixture's variance is at least the weighted variance of its parts
    mu, sd = m.theta("snap", RHO, return_std=True)
    parts = [c.predict("snap", RHO, return_std=True) for c in mix.components]
    within = sum(wk * s**2 for wk, (_, s) in zip(mix.weights, parts))
    assert np.all(sd**2 >= within * (1 - 1e-9))
    # a length scale fixed by its bounds: every component is the plug-in fit, so the mixture is too
    ks = {b.name: b.kernel for b in m.estimator.blocks}
    ell = ks["snap"].length_scale
    ks["snap"] = SquaredExponential(ks["snap"].variance, ell, ks["snap"].variance_bounds, (ell, ell))
    fixed = identify(d.t, d.u[0], d.y[0], d.rho, n_restarts=0, kernels=ks)
    np.testing.assert_allclose(fixed.theta("snap", RHO), fixed.estimator.predict("snap", RHO), rtol=1e-6)
    with pytest.raises(ValueError, match="squared-exponential"):
        integrate_length_scale(m.estimator, m.rho, m.regressors, m.w, "acceleration")


def test_bad_input():
    t = np.arange(100) * 1e-3
    with pytest.raises(DataError):
        identify(t, np.zeros(100), np.zeros(99), np.ones(100))
    with pytest.raises(DataError):
        identify(t, np.zeros(100), np.zeros(100), np.ones(100), cutoff=900.0)
    with pytest.raises(DataError):
        ns.average_periods(np.zeros(10))
    with pytest.raises(DataError):
        signals.noise_std(np.zeros(5))


def test_identify_default_is_the_robust_method():
    """The package's default (what `python -m lpvff identify` runs) meets the 1e-7 m target."""
    d = ns.simulate_noisy(1e-7, 1, seed=21)
    m = identify(d.t, d.u[0], d.y[0], d.rho, n_restarts=0)
    assert np.max(np.abs(m.theta("snap", RHO) / THETA3 - 1)) < 0.03
    assert abs(m.theta_acceleration / (PLANT.m1 + PLANT.m2) - 1) < 0.01


@pytest.mark.parametrize("experiment, weak", [(None, True), (ns.IdentificationExperiment(), False)])
def test_identify_reports_band_and_where_the_prior_carries_theta_snap(tmp_path, experiment, weak):
    """The identify command's JSON carries the band and the snap excitation; the CLI flags the cruise gap."""
    d = ns.simulate_noisy(1e-7, 1, seed=4, settings=experiment)
    path = tmp_path / "rec.npz"
    np.savez(path, t=d.t, r=d.r, rho=d.rho, u=d.u[0], y=d.y[0])
    proc = subprocess.run([sys.executable, "-m", "lpvff", "identify", str(path), "--json", str(tmp_path / "o.json")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads((tmp_path / "o.json").read_text())
    rho, exc = np.array(out["rho"]), np.array(out["snap_excitation"])
    sd = np.array(out["theta_std"]["snap"])
    assert sd.shape == rho.shape and np.all(sd > 0)
    assert np.all(np.array(out["theta_std"]["acceleration"]) < 1e-5 * 1.5)
    assert out["method"]["name"] == "lowpass" and out["method"]["noise_std"] == pytest.approx(1e-7, rel=0.2)
    # the single move accelerates near its ends only: its cruise (around 0.5) is flagged
    mid = np.abs(rho - 0.5) < 0.1
    assert np.all(exc[mid] < 0.1) == weak
    assert ("weakly excited" in proc.stdout) == weak
    assert np.max(exc) == pytest.approx(1.0)
    post = out["snap_length_scale_posterior"]
    assert len(post["length_scale"]) == len(post["weight"]) and sum(post["weight"]) == pytest.approx(1.0)
