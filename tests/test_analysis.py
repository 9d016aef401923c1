"""Physics and mathematics behind chapters 1-2 (lpvff.studies.analysis)."""
import numpy as np
import pytest
import sympy as sp

from lpvff.studies import analysis as A
from lpvff.studies.benchmark import BenchmarkSettings
from lpvff.errors import LpvffError
from lpvff.model.paper import polynomial_model
from lpvff.gp.functions import Analytic, constant
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate

P = TwoMassSpringDamper()
S = BenchmarkSettings()
TRAJ = S.trajectory()


@pytest.fixture(scope="module")
def record():
    """Feedback-only benchmark record (the identification experiment)."""
    return simulate(TRAJ, None, plant=P, controller=S.controller, Ts=S.Ts, substeps=S.substeps)


# ------------------------------------------------------------------ chapter 1
def test_frozen_peak_is_the_two_mass_resonance():
    rhos = np.array([0.2, 0.35, 0.5, 0.8])
    fr = A.frozen_response(P, rhos)
    expected = np.sqrt(P.k(rhos) * (P.m1 + P.m2) / (P.m1 * P.m2)) / (2 * np.pi)
    assert np.allclose(fr["resonance_hz"], expected, rtol=1e-12)
    # light damping: the measured peak lies within 0.1 % of the undamped frequency
    assert np.allclose(fr["peak_hz"], expected, rtol=1e-3)
    # range stated in the book: 27 Hz in the middle, 34 Hz at the ends
    assert 26.9 < expected[2] < 27.1 and 33.6 < expected[0] < 33.9
    # the complex pole pair of the frozen state-space model has that modulus
    for rho, f in zip(rhos, expected):
        poles = np.linalg.eigvals(P.matrices(rho)[0])
        osc = poles[np.abs(poles.imag) > 1]
        assert np.allclose(np.abs(osc), 2 * np.pi * f, rtol=1e-4)


def test_low_frequency_gain_is_rigid_body_mass_plus_compliance():
    rho = 0.3
    fr = A.frozen_response(P, [rho], freqs_hz=[0.25, 0.5, 1.0])
    w = 2 * np.pi * fr["freqs_hz"]
    # |G| (m1+m2) w^2 = 1 / (1 - theta_snap w^2 / (m1+m2)): mass line plus the snap (compliance) term
    compliance = 1 / (1 - P.theta_snap(rho) * w**2 / (P.m1 + P.m2))
    assert np.allclose(fr["magnitude"][0] * w**2 * (P.m1 + P.m2), compliance, rtol=2e-5)
    assert not np.allclose(fr["magnitude"][0] * w**2 * (P.m1 + P.m2), 1.0, rtol=5e-4)


def test_frozen_inverse_series_keeps_a_tiny_jerk_term():
    ser = A.frozen_inverse_series(4)
    m1, m2, c, c2, k = (ser["symbols"][n] for n in ("m1", "m2", "c", "c2", "k"))
    assert sp.simplify(ser[1] - c2) == 0
    assert sp.simplify(ser[2] - (m1 + m2)) == 0
    assert sp.simplify(ser[3] - c2 * m1 / k) == 0
    # dropping the zero (Definition 4) gives eq. (4)'s jerk coefficient
    assert sp.simplify(ser["definition4"][3] - (c * (m1 + m2) + c2 * m1) / k) == 0
    # with c2 = 0 the inverse has no jerk term at all
    assert sp.simplify(ser[3].subs(c2, 0)) == 0
    jc = A.jerk_coefficients(P, [0.2, 0.5, 0.8])
    assert np.allclose(jc["exact"], jc["theta_jerk"], rtol=1e-12)
    assert np.all(jc["exact"] / jc["eq4"] < 1e-4)


def test_true_snap_force_is_second_derivative_of_theta_times_acceleration():
    comp = A.snap_force_comparison(P, TRAJ, S.Ts)
    # independent finite-difference check of d2/dt2 (theta(r) r'')
    assert comp["fd_error"] < 1e-6 * comp["fd_scale"]
    assert np.allclose(comp["true"], comp["static"] + comp["u_dyn"], rtol=0, atol=1e-15)
    # u_dyn vanishes at rest and is not small while moving
    rest = np.abs(TRAJ.sample(S.Ts)[1][1]) == 0
    assert np.all(comp["u_dyn"][rest] == 0)
    assert np.max(np.abs(comp["u_dyn"])) > 0.2 * np.max(np.abs(comp["static"]))


def test_margins_table_rows_follow_the_input():
    from lpvff.systems.controller import loop_margins

    rows = loop_margins(S.controller, P, [0.2, 0.5])
    text = A.margins_table(rows)
    assert len(text.splitlines()) == 4 and "0.50" in text
    # mirror symmetry of k(rho) = k(L - rho) shows up in the margins
    a, b = loop_margins(S.controller, P, [0.3, 0.7])
    assert a["phase_margin_deg"] == pytest.approx(b["phase_margin_deg"], rel=1e-9)


# ------------------------------------------------------------------ chapter 2
def test_symbolic_chain_rule_equals_package_feedforward():
    rng = np.random.default_rng(1)
    R = rng.normal(size=(5, 8))
    Pm = np.vstack([rng.uniform(0.2, 0.8, 8), rng.normal(size=(2, 8))])
    thetas = [constant(0.3),
              Analytic(lambda r, d: [r**2, 2 * r, 2 + 0 * r][d]),
              Analytic(lambda r, d: [np.sin(r), np.cos(r), -np.sin(r)][d]),
              Analytic(lambda r, d: P.theta_snap(r, d))]
    u_sym = A.symbolic_force_numeric(thetas, R, Pm)
    # the symbolic derivation measures the position term from zero (absolute r)
    ff = polynomial_model(thetas).for_simulation("dynamic", origin=0.0)
    assert np.allclose(u_sym, ff.force(R, Pm), rtol=1e-13, atol=1e-13)


def test_symbolic_force_is_linear_in_theta_and_has_eq24_terms():
    u, _, s = A.symbolic_force()
    th4 = s["theta"][3]
    r, p = s["r"], s["rho"]
    # the snap parameter contributes exactly eq. (24) plus the static snap term
    part = sp.expand(sum(u.coeff(x) * x for x in th4))
    expected = th4[0] * r[4] + 2 * p[1] * th4[1] * r[3] + (p[2] * th4[1] + p[1]**2 * th4[2]) * r[2]
    assert sp.simplify(part - expected) == 0
    # with frozen scheduling (rho' = rho'' = 0) only theta_i psi_i'' r remains: eq. (2)
    frozen = u.subs({p[1]: 0, p[2]: 0})
    assert sp.simplify(frozen - sum(s["theta"][i][0] * r[i + 1] for i in range(4))) == 0


def test_symbolic_force_rejects_bad_input():
    with pytest.raises(LpvffError):
        A.symbolic_force_numeric([constant(1.0)] * 3, np.zeros((5, 2)), np.ones((3, 2)))


def test_simulated_w_satisfies_w_domain_relation(record):
    chk = A.w_domain_check(record, P)
    assert chk["paper_rel"] < 1e-6
    # eq. (3) divided by k holds with time-varying k, up to the numerical derivatives
    assert chk["exact_rel"] < 1e-8
    assert chk["exact_rel"] < 0.1 * chk["paper_rel"]
    # what is left of the three-term model is the predicted (c/k)-terms
    assert np.max(np.abs(chk["paper"] - chk["predicted"])) < 0.05 * np.max(np.abs(chk["paper"]))


def test_start_away_from_zero_shifts_w_by_theta_a_y0_and_theta_v_y0_t(record):
    ic = A.initial_condition_mismatch(record, P)
    assert ic["y0"] == pytest.approx(S.rho_start)
    assert ic["residual"][0] == pytest.approx(-(P.m1 + P.m2) * ic["y0"], abs=1e-12)
    assert ic["max_deviation"] < 1e-6


def test_force_offset_makes_w_drift_like_t_squared_over_two():
    drift = A.force_offset_drift(TRAJ, P, S.controller, S.Ts, offset=0.02)
    assert drift["fitted_offset"] == pytest.approx(0.02, rel=1e-4)
    assert np.max(np.abs(drift["residual"] - drift["expected"])) < 1e-3 * np.max(np.abs(drift["expected"]))


def test_bad_arguments_raise_lpvff_error():
    with pytest.raises(LpvffError):
        A.frozen_response(P, [])
    with pytest.raises(LpvffError):
        A.frozen_response(P, [0.5], freqs_hz=[-1.0, 2.0])
    with pytest.raises(LpvffError):
        A.snap_force_comparison(P, TRAJ, S.Ts, fd_step=S.Ts)


def test_example6_parameters_are_eq9_with_exact_derivatives():
    rho = np.linspace(0.2, 0.8, 9)
    th = A.example6_parameters(P)
    k = P.k(rho)
    # each parameter is a0 + a1 / k(rho), and 1/k = rho (L - rho) / (E A)
    coeffs = [(P.c2, 0.0), (P.m1 + P.m2, P.c * P.c2), (0.0, P.c * (P.m1 + P.m2) + P.c2 * P.m1),
              (0.0, P.m1 * P.m2)]
    inv_k = [1 / k, (P.L - 2 * rho) / P.EA, np.full_like(rho, -2 / P.EA)]
    for f, (a0, a1) in zip(th, coeffs):
        assert np.allclose(f(rho), a0 + a1 / k, rtol=1e-13)
        for d in (1, 2):
            assert np.allclose(f(rho, d), a1 * inv_k[d], rtol=1e-12, atol=1e-300)
    # the finite-difference derivative of 1/k confirms the closed form used above
    h = 1e-5
    assert np.allclose((1 / P.k(rho + h) - 1 / P.k(rho - h)) / (2 * h), inv_k[1], rtol=1e-6)
    assert np.allclose(th[1](rho), P.theta(rho)["acceleration"], rtol=1e-14)
