"""The benchmark plant: stiffness, true parameters, frozen-rho models."""
import numpy as np
import pytest

from lpvff.systems.plant import TwoMassSpringDamper

P = TwoMassSpringDamper()
RHO = np.linspace(0.2, 0.8, 13)


def test_stiffness_derivatives_match_finite_differences():
    h = 1e-6
    assert np.allclose(P.dk(RHO), (P.k(RHO + h) - P.k(RHO - h)) / (2 * h), rtol=1e-6)
    assert np.allclose(P.d2k(RHO), (P.dk(RHO + h) - P.dk(RHO - h)) / (2 * h), rtol=1e-6)


def test_theta_snap_is_m1_m2_over_k_with_exact_derivatives():
    assert np.allclose(P.theta_snap(RHO), P.m1 * P.m2 / P.k(RHO), rtol=1e-14)
    h = 1e-5
    num1 = (P.theta_snap(RHO + h) - P.theta_snap(RHO - h)) / (2 * h)
    num2 = (P.theta_snap(RHO + h, 1) - P.theta_snap(RHO - h, 1)) / (2 * h)
    assert np.allclose(P.theta_snap(RHO, 1), num1, rtol=1e-8)
    assert np.allclose(P.theta_snap(RHO, 2), num2, rtol=1e-8)


def test_frozen_state_space_equals_transfer_function_of_eq3():
    w = np.logspace(0, 3, 40)
    for rho in (0.2, 0.5, 0.8):
        G = P.frozen(rho)(1j * w).ravel()
        T = P.transfer_function(rho)(1j * w).ravel()
        assert np.allclose(G, T, rtol=1e-9)


def test_resonance_is_the_lightly_damped_pole_pair():
    import control as ct
    for rho in (0.2, 0.5):
        poles = ct.poles(P.frozen(rho))
        flex = poles[np.argmax(np.abs(poles.imag))]
        assert abs(abs(flex) - P.resonance(rho)) / P.resonance(rho) < 1e-3


def test_low_frequency_gain_is_rigid_body_mass():
    w = 1e-2
    G = P.transfer_function(0.5)(1j * w)
    # well below the c2 / (m1 + m2) corner the plant is 1 / (c2 s) ... above it 1/((m1+m2) s^2)
    w = 1.0
    G = complex(np.squeeze(P.transfer_function(0.5)(1j * w)))
    assert abs(abs(G) * (P.m1 + P.m2) * w**2 - 1) < 1e-3


def test_rho_outside_the_spring_is_refused():
    with pytest.raises(ValueError, match="rho must lie"):
        P.k(1.2)
    with pytest.raises(ValueError, match="positive"):
        TwoMassSpringDamper(m1=-1)
