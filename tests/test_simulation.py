"""Closed-loop simulation: the w-domain model equals the simulated plant; accuracy; noise."""
import numpy as np
import pytest

from lpvff import signals
from lpvff.studies.benchmark import BenchmarkSettings
from lpvff.model.paper import true_feedforwards
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate

S = BenchmarkSettings()
P = TwoMassSpringDamper()
TRAJ = S.trajectory()
KW = dict(controller=S.controller, Ts=S.Ts)


@pytest.fixture(scope="module")
def feedback_only():
    return simulate(TRAJ, None, substeps=S.substeps, **KW)


@pytest.fixture(scope="module")
def true_runs():
    ffs = true_feedforwards(P)
    return {sub: {k: simulate(TRAJ, ff, substeps=sub, **KW).rms_error() for k, ff in ffs.items()}
            for sub in (4, 8)}


def test_w_domain_relation_of_eq3_holds_on_simulated_data(feedback_only):
    """w = c2 int(y - y0) + (m1 + m2)(y - y0) + m1 m2/k(rho) y'' up to the neglected (c/k) terms."""
    d = feedback_only
    dev = d.y - d.y[0]
    model = (P.c2 * signals.integral(d.t, dev) + (P.m1 + P.m2) * dev
             + P.theta_snap(d.rho) * signals.second_derivative(d.t, d.y))
    rel = np.max(np.abs(d.w - model)) / np.max(np.abs(d.w))
    assert rel < 1e-6
    # and the relation is informative: dropping the snap term breaks it by orders of magnitude
    rel_no_snap = np.max(np.abs(d.w - model + P.theta_snap(d.rho) * signals.second_derivative(d.t, d.y)))
    assert rel_no_snap / np.max(np.abs(d.w)) > 100 * rel


def test_simulated_w_is_the_double_integral_of_the_recorded_force(feedback_only):
    d = feedback_only
    w = signals.double_integral(d.t, d.u)
    assert np.max(np.abs(w - d.w)) < 1e-7 * np.max(np.abs(d.w))


def test_record_starts_at_rest_and_tracks(feedback_only):
    d = feedback_only
    assert d.t.size == S.n_samples
    assert abs(d.y[0] - 0.2) < 1e-15 and abs(d.u[0]) < 1e-12
    assert abs(d.y[-1] - 0.8) < 1e-3


def test_true_parameters_give_the_floor_and_the_paper_ordering(true_runs):
    rms = true_runs[8]
    assert rms["lti"] > rms["static_lpv"] > 10 * rms["dynamic_lpv"]


def test_halving_the_step_changes_rms_by_less_than_one_percent(true_runs):
    for k in true_runs[8]:
        assert abs(true_runs[4][k] - true_runs[8][k]) < 0.01 * true_runs[8][k]


def test_noise_realisations_are_simulated_together_and_enter_the_loop():
    rng = np.random.default_rng(0)
    noise = 1e-6 * rng.standard_normal((2, S.n_samples))
    both = simulate(TRAJ, None, substeps=2, noise=noise, **KW)
    one = simulate(TRAJ, None, substeps=2, noise=noise[1], **KW)
    clean = simulate(TRAJ, None, substeps=2, **KW)
    assert np.allclose(both.y[1], one.y, atol=1e-15)
    assert np.allclose(both.y[0] - noise[0], both.y_true[0])
    # the loop is linear: the response to noise superposes on the clean response
    assert np.max(np.abs(both.y_true[1] - clean.y_true)) > 0
    assert np.max(np.abs(both.u[1] - clean.u)) > 1e-4


def test_disturbance_and_delay_change_the_response():
    base = simulate(TRAJ, None, substeps=2, **KW)
    fric = simulate(TRAJ, None, substeps=2, disturbance=lambda t, x: -5.0 * np.tanh(x[2] / 1e-3), **KW)
    late = simulate(TRAJ, None, substeps=2, input_delay=4e-3, **KW)
    assert np.max(np.abs(fric.y - base.y)) > 1e-4
    assert np.max(np.abs(late.y - base.y)) > 1e-6
    with pytest.raises(ValueError, match="input_delay"):
        simulate(TRAJ, None, substeps=2, input_delay=1e-5, **KW)


def test_delayed_force_is_what_the_plant_obeys():
    """With an input delay of two samples, the w-relation holds for the force shifted by two samples."""
    d = simulate(TRAJ, None, substeps=4, input_delay=2 * S.Ts, **KW)
    applied = np.concatenate([[0.0, 0.0], d.u[:-2]])
    dev = d.y - d.y[0]
    model = (P.c2 * signals.integral(d.t, dev) + (P.m1 + P.m2) * dev
             + P.theta_snap(d.rho) * signals.second_derivative(d.t, d.y))
    w_applied = signals.double_integral(d.t, applied)
    w_recorded = signals.double_integral(d.t, d.u)
    scale = np.max(np.abs(w_applied))
    assert np.max(np.abs(w_applied - model)) < 1e-5 * scale
    assert np.max(np.abs(w_recorded - model)) > 10 * np.max(np.abs(w_applied - model))
