"""Feedforward: u_ff = d2/dt2 w_ff exactly (eq. 8b), static and LTI as its limits."""
import numpy as np

from lpvff.benchmark import BenchmarkSettings
from lpvff.feedforward import ParameterFunction, PolynomialFeedforward, Term, true_feedforwards
from lpvff.plant import TwoMassSpringDamper

P = TwoMassSpringDamper()
TRAJ = BenchmarkSettings().trajectory()


def test_dynamic_force_is_the_second_derivative_of_w_ff():
    """Differentiate w_ff = theta(rho) r'' + ... numerically on a fine grid: equals force()."""
    snap = ParameterFunction(lambda rho, d: P.theta_snap(rho, d))
    ff = PolynomialFeedforward([Term(ParameterFunction.constant(1.5), 0), Term(snap, 2)])
    h = 1e-4
    t = np.linspace(1.0, 2.5, 301)
    def w_ff(tt):
        R = TRAJ(tt, 4)
        return 1.5 * R[0] + P.theta_snap(R[0]) * R[2]
    num = (w_ff(t + h) - 2 * w_ff(t) + w_ff(t - h)) / h**2
    R = TRAJ(t, 4)
    assert np.max(np.abs(ff.force(R, R[:3]) - num)) < 1e-6 * np.max(np.abs(num))


def test_static_and_dynamic_differ_exactly_by_u_dyn_of_eq24():
    ffs = true_feedforwards(P)
    t, R = TRAJ.sample(2e-3)
    rho, drho, ddrho = R[:3]
    u_dyn = (ddrho * P.theta_snap(rho, 1) * R[2] + drho**2 * P.theta_snap(rho, 2) * R[2]
             + 2 * drho * P.theta_snap(rho, 1) * R[3])
    diff = ffs["dynamic_lpv"].force(R, R[:3]) - ffs["static_lpv"].force(R, R[:3])
    assert np.allclose(diff, u_dyn, atol=1e-15)
    assert np.allclose(ffs["dynamic_lpv"].dynamic_part(R, R[:3]), u_dyn, atol=1e-15)
    assert np.max(np.abs(u_dyn)) > 0


def test_constant_parameters_make_dynamic_equal_static():
    terms = [Term(ParameterFunction.constant(2.0), 0), Term(ParameterFunction.constant(3e-5), 2)]
    t, R = TRAJ.sample(2e-3)
    a = PolynomialFeedforward(terms, dynamic=True).force(R, R[:3])
    b = PolynomialFeedforward(terms, dynamic=False).force(R, R[:3])
    assert np.array_equal(a, b)
    assert np.allclose(a, 2.0 * R[2] + 3e-5 * R[4])


def test_lti_freezes_theta_snap_at_rho_bar():
    ffs = true_feedforwards(P, rho_bar=0.5)
    t, R = TRAJ.sample(2e-3)
    expect = P.c2 * R[1] + (P.m1 + P.m2) * R[2] + P.theta_snap(np.array([0.5]))[0] * R[4]
    assert np.allclose(ffs["lti"].force(R, R[:3]), expect)
