"""Feedforward controllers of Section 5.2: LTI (21), static LPV (22) and dynamic LPV (23)-(24).

A feedforward is parameterised in the double-integrated input (paper eq. 8a),

    w_ff = sum_i theta_i(rho) (psi_i r),     psi_i r = d^{n_i} r / dt^{n_i}  (n_i = -1 is int r),

and the applied force is its exact second time derivative (eq. 8b).  With
``s_i = psi_i r`` the product and chain rules give, for every term,

    d2/dt2 [theta(rho) s] = theta s'' + 2 theta' rho' s' + (theta' rho'' + theta'' rho'^2) s,

so the force needs ``theta``, ``theta'`` and ``theta''`` in rho (given analytically
by a :class:`ParameterFunction`) and the reference derivatives up to order
``n_i + 2``; nothing is differentiated numerically.  The *static* LPV feedforward
keeps only the first term ``theta s''`` (it ignores the derivatives of theta), the
LTI feedforward also freezes rho.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

ORDER_NAMES = {-1: "velocity", 0: "acceleration", 1: "jerk", 2: "snap"}
"""Name of each w-domain term by the force-domain derivative it produces (n + 2)."""


@dataclass(frozen=True)
class ParameterFunction:
    """A scheduling-dependent parameter ``theta(rho)`` with its first two derivatives.

    ``fn(rho, derivative)`` must return the value (derivative 0) or the first /
    second derivative in rho.  Use :meth:`constant` for a fixed parameter.
    """

    fn: Callable[[np.ndarray, int], np.ndarray]
    is_constant: bool = False

    def __call__(self, rho, derivative: int = 0):
        return np.asarray(self.fn(np.asarray(rho, dtype=float), derivative), dtype=float)

    @classmethod
    def constant(cls, value: float) -> "ParameterFunction":
        value = float(value)

        def fn(rho, derivative):
            return np.full_like(rho, value if derivative == 0 else 0.0, dtype=float)

        return cls(fn, is_constant=True)

    def frozen(self, rho_bar: float) -> "ParameterFunction":
        """The constant parameter ``theta(rho_bar)`` (LTI approximation)."""
        return ParameterFunction.constant(float(self(np.array([rho_bar]))[0]))


@dataclass(frozen=True)
class Term:
    """One basis function of (8a): ``theta(rho) * d^order r / dt^order`` (order -1 is int r)."""

    theta: ParameterFunction
    order: int

    def __post_init__(self):
        if self.order < -1 or self.order > 2:
            raise ValueError("term order must be -1 (int r), 0, 1 or 2 (d2r/dt2)")


@dataclass(frozen=True)
class PolynomialFeedforward:
    """``w_ff = sum theta_i(rho) psi_i r``; ``u_ff = d2/dt2 w_ff`` (dynamic) or its static part.

    Parameters
    ----------
    terms : the basis functions and their parameters.
    dynamic : True applies eq. (8b) exactly (dynamic LPV, eq. 23-24); False keeps only
        ``theta_i(rho) psi_i'' r`` (static LPV, eq. 22; LTI when every theta is constant).
    """

    terms: Sequence[Term]
    dynamic: bool = True
    name: str = ""

    def force(self, R: np.ndarray, P: np.ndarray) -> np.ndarray:
        """Feedforward force from reference derivatives ``R = [r, r', ..., r'''']`` (5, n) and
        scheduling derivatives ``P = [rho, rho', rho'']`` (3, n)."""
        R = np.asarray(R, dtype=float)
        rho, drho, ddrho = np.asarray(P, dtype=float)
        u = np.zeros(R.shape[1])
        for term in self.terms:
            n = term.order
            th = term.theta(rho)
            u = u + th * R[n + 2]
            if self.dynamic and not term.theta.is_constant:
                if n < 0:
                    raise ValueError("a rho-dependent parameter on int r needs int r itself; "
                                     "only constant parameters are supported on that term")
                d1 = term.theta(rho, 1)
                d2 = term.theta(rho, 2)
                u = u + 2 * d1 * drho * R[n + 1] + (d1 * ddrho + d2 * drho**2) * R[n]
        return u

    def dynamic_part(self, R, P) -> np.ndarray:
        """``u_dyn``: what the chain and product rules add to the static feedforward (eq. 24)."""
        static = PolynomialFeedforward(self.terms, dynamic=False)
        return self.force(R, P) - static.force(R, P)


def paper_feedforwards(theta_velocity: float, theta_acceleration: float,
                       theta_snap: ParameterFunction, rho_bar: float = 0.5) -> dict:
    """The three feedforwards compared in Section 5.2, from one set of parameters.

    ``lti`` freezes ``theta_snap`` at ``rho_bar`` (eq. 21), ``static_lpv`` uses
    ``theta_snap(rho) d4r/dt4`` (eq. 22) and ``dynamic_lpv`` applies (23)-(24).
    """
    tv = ParameterFunction.constant(theta_velocity)
    ta = ParameterFunction.constant(theta_acceleration)
    lpv_terms = [Term(tv, -1), Term(ta, 0), Term(theta_snap, 2)]
    lti_terms = [Term(tv, -1), Term(ta, 0), Term(theta_snap.frozen(rho_bar), 2)]
    return {
        "lti": PolynomialFeedforward(lti_terms, dynamic=False, name="LTI"),
        "static_lpv": PolynomialFeedforward(lpv_terms, dynamic=False, name="static LPV"),
        "dynamic_lpv": PolynomialFeedforward(lpv_terms, dynamic=True, name="dynamic LPV"),
    }


def true_feedforwards(plant, rho_bar: float = 0.5) -> dict:
    """The three feedforwards with the plant's true parameters."""
    snap = ParameterFunction(lambda rho, d: plant.theta_snap(rho, d))
    return paper_feedforwards(plant.c2, plant.m1 + plant.m2, snap, rho_bar)
