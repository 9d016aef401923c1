"""The paper's benchmark plant: a two-mass-spring-damper with a position-dependent spring.

Force ``u`` acts on mass 1; the measured output ``y`` is the position of mass 2
(Fig. 2 of the paper).  Mass 1 and mass 2 are joined by the spring ``k(rho)`` and
the damper ``c``; mass 2 has the damper ``c2`` to the fixed world.  The spring
stiffness depends statically on the scheduling variable ``rho``,

    k(rho) = E A / (rho (L - rho)),                                  (paper eq. 20)

and in the benchmark ``rho`` is the reference position itself.

State vector used throughout: ``x = [x1, x2, v1, v2]`` (positions and velocities
of mass 1 and mass 2), with ``y = x2``.

In the double-integrated input ``w = iint u dt^2`` the plant obeys exactly, also
when ``rho`` varies in time (paper eq. 3, divided by ``k``):

    w + (c/k) w' = c2 int y + (m1 + m2 + c c2/k) y + ((c (m1+m2) + c2 m1)/k) y'
                   + (m1 m2/k) y''

The paper's feedforward keeps ``theta_velocity = c2``, ``theta_acceleration =
m1 + m2`` and ``theta_snap(rho) = m1 m2 / k(rho)`` (its eq. 23); see
:meth:`TwoMassSpringDamper.theta`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TwoMassSpringDamper:
    """Physical parameters of the two-mass-spring-damper (SI units, paper Section 5.1).

    Attributes
    ----------
    m1, m2 : masses [kg] of the actuated and the measured body.
    c : damper between the masses [N s/m].
    c2 : damper from mass 2 to the fixed world [N s/m].
    L, E, A : length [m], Young's modulus [Pa] and cross-section [m^2] of the
        position-dependent spring ``k(rho) = E A / (rho (L - rho))``.
    """

    m1: float = 1.0
    m2: float = 0.5
    c: float = 1.0
    c2: float = 1e-4
    L: float = 1.0
    E: float = 0.24e9
    A: float = 1e-5

    def __post_init__(self):
        for name in ("m1", "m2", "c", "L", "E", "A"):
            if not getattr(self, name) > 0:
                raise ValueError(f"plant parameter {name} must be positive, got {getattr(self, name)!r}")
        if self.c2 < 0:
            raise ValueError(f"plant parameter c2 must be non-negative, got {self.c2!r}")

    # ------------------------------------------------------------------ stiffness
    @property
    def EA(self) -> float:
        return self.E * self.A

    def _check_rho(self, rho):
        rho = np.asarray(rho, dtype=float)
        if np.any((rho <= 0) | (rho >= self.L)):
            raise ValueError(f"rho must lie strictly inside (0, L={self.L}); got range "
                             f"[{rho.min():.4g}, {rho.max():.4g}]")
        return rho

    def k(self, rho):
        """Spring stiffness k(rho) [N/m]."""
        rho = self._check_rho(rho)
        return self.EA / (rho * (self.L - rho))

    def dk(self, rho):
        """First derivative k'(rho) [N/m^2]."""
        rho = self._check_rho(rho)
        q = rho * (self.L - rho)
        return -self.EA * (self.L - 2 * rho) / q**2

    def d2k(self, rho):
        """Second derivative k''(rho) [N/m^3]."""
        rho = self._check_rho(rho)
        q = rho * (self.L - rho)
        dq = self.L - 2 * rho
        return self.EA * (2 * dq**2 / q**3 + 2 / q**2)

    # ---------------------------------------------------------- true parameters
    def theta_snap(self, rho, derivative: int = 0):
        """True ``theta_snap(rho) = m1 m2 / k(rho)`` or its derivative in rho.

        ``1/k`` is the quadratic ``rho (L - rho) / (E A)``, so all derivatives are exact.
        """
        rho = self._check_rho(rho)
        g = self.m1 * self.m2 / self.EA
        if derivative == 0:
            return g * rho * (self.L - rho)
        if derivative == 1:
            return g * (self.L - 2 * rho)
        if derivative == 2:
            return np.full_like(rho, -2 * g)
        if derivative >= 3:
            return np.zeros_like(rho)
        raise ValueError("derivative must be a non-negative integer")

    def theta(self, rho) -> dict:
        """True w-domain feedforward parameters at ``rho`` (arrays of rho's shape).

        ``velocity`` multiplies ``int r`` (so ``dr/dt`` in force), ``acceleration``
        multiplies ``r``, ``jerk`` multiplies ``dr/dt`` and ``snap`` multiplies
        ``d2r/dt2`` in ``w_ff``.  ``jerk`` is what remains of the ``y'`` term after
        the neglected zero ``(c/k) w'`` is moved to the right-hand side; it is the
        ``c2 m1 / k`` term, negligible for this plant.
        """
        rho = self._check_rho(rho)
        k = self.k(rho)
        return {
            "velocity": np.full_like(rho, self.c2),
            "acceleration": self.m1 + self.m2 + self.c * self.c2 / k,
            "jerk": self.c2 * self.m1 / k,
            "snap": self.theta_snap(rho),
        }

    # ------------------------------------------------------------- state space
    def matrices(self, rho: float):
        """(A, B, C, D) of the frozen-rho state-space model, state ``[x1, x2, v1, v2]``."""
        k = float(self.k(rho))
        m1, m2, c, c2 = self.m1, self.m2, self.c, self.c2
        A = np.array([
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [-k / m1, k / m1, -c / m1, c / m1],
            [k / m2, -k / m2, c / m2, -(c + c2) / m2],
        ])
        B = np.array([[0.0], [0.0], [1.0 / m1], [0.0]])
        C = np.array([[0.0, 1.0, 0.0, 0.0]])
        D = np.zeros((1, 1))
        return A, B, C, D

    def stiffness_split(self):
        """``(A0, A1)`` with ``A(rho) = A0 + k(rho) A1``: the system matrix is affine in k."""
        m1, m2, c, c2 = self.m1, self.m2, self.c, self.c2
        A0 = np.array([
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, -c / m1, c / m1],
            [0.0, 0.0, c / m2, -(c + c2) / m2],
        ])
        A1 = np.array([
            [0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
            [-1 / m1, 1 / m1, 0.0, 0.0],
            [1 / m2, -1 / m2, 0.0, 0.0],
        ])
        return A0, A1

    def frozen(self, rho: float):
        """Frozen-rho LTI model ``u -> y`` as a python-control state-space system."""
        import control as ct

        return ct.ss(*self.matrices(rho), inputs="u", outputs="y", name="G")

    def transfer_function(self, rho: float):
        """Frozen-rho transfer function ``(c s + k) / (s (m1 m2 s^3 + ... ))``, eq. (3)."""
        import control as ct

        k = float(self.k(rho))
        m1, m2, c, c2 = self.m1, self.m2, self.c, self.c2
        num = [c, k]
        den = [m1 * m2, c * (m1 + m2) + c2 * m1, k * (m1 + m2) + c * c2, k * c2, 0.0]
        return ct.tf(num, den, inputs="u", outputs="y")

    def resonance(self, rho):
        """Undamped resonance frequency [rad/s] of the flexible mode at frozen rho."""
        return np.sqrt(self.k(rho) * (self.m1 + self.m2) / (self.m1 * self.m2))
