"""identify on clean closed-loop records recovers the plant's parameters (issue 2)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from lpvff.studies.benchmark import BenchmarkSettings
from lpvff.data.io import save_record
from lpvff.identification.identify import identify
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, multi_move

P = TwoMassSpringDamper()
S = BenchmarkSettings()


@pytest.fixture(scope="module")
def there_and_back():
    """A record unlike the benchmark's: 1 ms sampling, several moves, different bounds."""
    traj = multi_move([0.3, 0.75, 0.25, 0.6], Bounds(0.4, 1.5, 10, 100), Ts=1e-3, dwell=0.1)
    return simulate(traj, None, controller=S.controller, Ts=1e-3, substeps=4)


@pytest.fixture(scope="module")
def short_record():
    """A shorter record (~1000 samples at 2 ms) for the O(N^3) exact solver."""
    traj = multi_move([0.25, 0.75, 0.3], Bounds(0.5, 2, 10, 100), Ts=2e-3, dwell=0.05)
    return simulate(traj, None, controller=S.controller, Ts=2e-3, substeps=4)


def theta3_error(rho, snap):
    return float(np.max(np.abs(np.asarray(snap) - P.theta_snap(rho)) / P.theta_snap(rho)))


@pytest.mark.parametrize("solver", ["scalable", "exact"])
def test_identify_recovers_theta3_and_mass(there_and_back, short_record, solver):
    d = there_and_back if solver == "scalable" else short_record
    model = identify(d.t, d.u, d.y, d.rho, solver=solver)
    rho = model.grid(101)
    assert theta3_error(rho, model.theta("snap", rho)) < 0.05
    assert abs(model.theta_acceleration - 1.5) < 0.01 * 1.5
    # the posterior band is not absurdly wide
    _, sd = model.theta("snap", rho, return_std=True)
    assert np.all(sd < 0.5 * P.theta_snap(rho))


def test_identify_command_on_a_csv_record(there_and_back, tmp_path):
    path = tmp_path / "record.csv"
    save_record(path, there_and_back.as_columns())
    out = tmp_path / "id.json"
    proc = subprocess.run([sys.executable, "-m", "lpvff", "identify", str(path), "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    rho = np.array(res["rho"])
    assert len(rho) >= 50 and res["solver"] == "scalable" and res["n"] == there_and_back.t.size
    assert abs(rho.min() - there_and_back.rho.min()) < 1e-12
    assert theta3_error(rho, res["theta"]["snap"]) < 0.05
    assert abs(res["theta"]["acceleration"][0] - 1.5) < 0.015
    assert np.isfinite(res["log_marginal_likelihood"])


def test_record_that_does_not_start_at_zero_needs_the_initial_conditions(there_and_back):
    """Using y instead of y - y0 (w(0) = w'(0) = 0 ignored) ruins the velocity parameter."""
    from lpvff import signals
    from lpvff.gp.estimator import KernelEstimator
    from lpvff.identification.identify import default_kernels
    d = there_and_back
    reg = {"velocity": signals.integral(d.t, d.y), "acceleration": d.y,
           "snap": signals.second_derivative(d.t, d.y)}
    est = KernelEstimator(default_kernels(d.rho), solver="scalable").fit(d.rho, reg, signals.double_integral(d.t, d.u))
    wrong = est.predict("velocity", [0.5])[0]
    right = identify(d.t, d.u, d.y, d.rho).theta_velocity
    assert abs(right - P.c2) < 0.05 * P.c2
    assert abs(wrong - P.c2) > 10 * abs(right - P.c2)


def test_positions_are_measured_from_the_mean_of_the_leading_rest():
    """rest_origin: the mean of the leading rest, within sigma / sqrt(samples) of the true start, where
    the first sample alone is off by sigma; a record that does not start at rest keeps its first sample."""
    from lpvff.identification.identify import rest_origin

    t = 2e-3 * np.arange(2000)
    y = 0.2 + 0.3 * (1 + np.tanh((t - 2.0) / 0.1)) / 2          # rests for about 1.5 s, then moves
    sigma = 1e-6
    errors_mean, errors_first = [], []
    for seed in range(20):
        noisy = y + sigma * np.random.default_rng(seed).standard_normal(t.size)
        errors_mean.append(rest_origin(t, noisy) - 0.2)
        errors_first.append(noisy[0] - 0.2)
    # at most 0.1 s of rest (50 samples) is averaged: sigma / sqrt(50) = 1.4e-7
    assert np.sqrt(np.mean(np.square(errors_mean))) < 0.3 * sigma
    assert np.sqrt(np.mean(np.square(errors_first))) > 0.6 * sigma
    moving = 0.2 + 0.1 * t
    assert rest_origin(t, moving) == moving[0]


def test_summary_renders_what_was_fitted(short_record):
    """summary() is the result printing itself: the evidence, every hyperparameter and each
    parameter as the estimator holds them (read back from the text), the processing as fitted."""
    d = short_record
    ident = identify(d.t, d.u, d.y, d.rho)
    text = ident.summary()
    lines = {line.split()[0]: line for line in text.splitlines()[1:] if line.startswith("    ")}
    for name, value in ident.estimator.hyperparameters().items():
        assert float(lines[name].split()[1]) == pytest.approx(value, rel=1e-5)
    mean, sd = ident.theta("velocity", ident.rho[:1], return_std=True)
    assert lines["velocity"].split()[1:4] == [f"{mean[0]:.6g}", "+-", f"{sd[0]:.2g}"]
    snap = ident.theta("snap", ident.rho)
    assert lines["snap"].split()[1:4] == [f"{snap.min():.6g}", "..", f"{snap.max():.6g}"]
    lml = ident.estimator.log_marginal_likelihood_physical()
    assert f"log marginal likelihood {lml:.8g} nats" in text
    assert f"{ident.processing.sample_index.size} fitted" in text


def test_options_object_equals_the_settings_by_name_and_holding_the_optimum_gives_its_evidence(
        short_record):
    """identify's settings are an IdentifyOptions (also by name, an unknown one a one-line error);
    optimize=False with the tuned kernels and noise variance of a fit reproduces that fit's evidence
    and estimate (the optimum is a fixed point)."""
    from lpvff.errors import LpvffError
    from lpvff.identification.identify import IdentifyOptions

    d = short_record
    by_name = identify(d.t, d.u, d.y, d.rho, method="raw", n_restarts=0)
    by_options = identify(d.t, d.u, d.y, d.rho, options=IdentifyOptions(method="raw", n_restarts=0))
    rho = np.linspace(0.3, 0.7, 9)
    assert np.array_equal(by_name.theta("snap", rho), by_options.theta("snap", rho))
    est = by_name.estimator
    held = identify(d.t, d.u, d.y, d.rho, method="raw", kernels=est.kernels_,
                    noise_variance=est.noise_variance_, optimize=False)
    assert held.estimator.log_marginal_likelihood_value_ == pytest.approx(
        est.log_marginal_likelihood_value_, rel=1e-10, abs=1e-8)
    # a noise-free record: the noise variance sits at its floor and the solve carries ~1e-9 round-off
    np.testing.assert_allclose(held.theta("snap", rho), by_name.theta("snap", rho), rtol=1e-7)
    with pytest.raises(LpvffError, match="unknown setting.*lengthscale"):
        identify(d.t, d.u, d.y, d.rho, lengthscale=0.1)


@pytest.mark.parametrize("method", ["lowpass", "raw"])
def test_progress_is_called_once_per_experiment_and_once_for_the_fit(there_and_back, method):
    """The command line's progress line moves during identify: progress_steps(k) calls for k
    experiments, whichever processing."""
    from lpvff.identification.identify import progress_steps

    d = there_and_back
    half = d.t.size // 2
    experiment = (np.arange(d.t.size) >= half).astype(int)
    t = np.r_[d.t[:half], d.t[half:] - d.t[half]]
    calls = []
    identify(t, d.u, d.y, d.rho, experiment=experiment, method=method, n_restarts=0,
             progress=lambda: calls.append(1))
    assert len(calls) == progress_steps(2) == 3


# ------------------------------------------------------------------ long experiments split at rests
@pytest.fixture(scope="module")
def pushed_moves():
    """Six moves with 0.3 s rests (a static-LPV feedforward: the axis settles in them), and a constant
    1 mN push on mass 1 that no model term has."""
    from lpvff.model.paper import true_feedforwards

    traj = multi_move([0.2, 0.6, 0.3, 0.7, 0.25, 0.65, 0.2], Bounds(0.5, 2, 10, 100), Ts=2e-3, dwell=0.3)
    return simulate(traj, true_feedforwards(P)["static_lpv"], controller=S.controller, Ts=2e-3, substeps=4,
                    disturbance=lambda t, x: 1e-3 + 0 * t)


def test_a_long_experiment_is_split_at_the_middle_of_its_rests(pushed_moves):
    from lpvff.identification.identify import _still, fitted_parts

    d = pushed_moves
    parts, splits = fitted_parts(d.t, d.y, None, longest=1000)
    assert splits == 5 and len(parts) == 6                    # the five rests between the six moves
    assert parts[0].start == 0 and parts[-1].stop == d.t.size
    assert all(a.stop == b.start for a, b in zip(parts, parts[1:]))
    still = _still(d.t, d.y)
    assert all(still[s.start - 20:s.start + 20].all() for s in parts[1:])   # inside a rest
    assert fitted_parts(d.t, d.y, None, longest=d.t.size) == ([slice(0, d.t.size)], 0)


def test_w_restarted_at_each_rest_keeps_a_missing_force_in_its_own_move(pushed_moves):
    """The push (a force the model lacks) makes the true model's w residual grow as t^2 over the
    record; integrated from each rest, where the momentum is zero, it stays within one move."""
    from lpvff.identification.identify import fitted_parts
    from lpvff.model.spec import ModelSpec, force_integral, regressors

    d, spec = pushed_moves, ModelSpec.paper()
    th = P.theta(d.y_true)

    def residual(parts):
        out = []
        for s in parts:
            reg = regressors(spec, d.t[s], d.y_true[s])
            out.append(force_integral(d.t[s], d.u[s], 2) - sum(np.asarray(th[c])[s] * reg[c] for c in spec.columns))
        return np.concatenate(out)

    whole = residual([slice(0, d.t.size)])
    split = residual(fitted_parts(d.t, d.y, None, longest=1000)[0])
    assert np.max(np.abs(split)) < 0.1 * np.max(np.abs(whole))


def test_identify_says_it_split_a_long_experiment(pushed_moves, monkeypatch):
    from lpvff.identification import identify as ident_module

    monkeypatch.setattr(ident_module, "SPLIT_SAMPLES", 1000)
    monkeypatch.setattr(ident_module.fitted_parts, "__defaults__", (None, 1000))
    d = pushed_moves
    calls = []
    res = identify(d.t, d.u, d.y, d.rho, progress=lambda: calls.append(1))
    assert res.processing.rest_splits == 5 and res.processing.experiments == 1
    assert "split at 5 rests" in res.summary()
    assert len(calls) == ident_module.progress_steps(6)       # one per piece integrated, and the fit


def test_held_steps_change_nothing_where_the_force_has_no_step(there_and_back):
    """``held_steps=True`` integrates each step of u with its left limit; a feedback-only record has none
    (lpvff.signals.held_steps finds nothing), and the identification is the default's, bit for bit."""
    from lpvff import signals

    d = there_and_back
    assert signals.held_steps(d.u).size == 0
    a = identify(d.t, d.u, d.y, d.rho, integrate=False)
    b = identify(d.t, d.u, d.y, d.rho, integrate=False, held_steps=True)
    np.testing.assert_array_equal(a.w, b.w)
    g = a.grid()
    np.testing.assert_array_equal(a.theta("snap", g), b.theta("snap", g))
