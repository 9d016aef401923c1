"""Closed-loop simulation of Fig. 1: feedforward F, feedback C and the LPV plant G.

Everything runs in continuous time: the reference ``r(t)`` and the feedforward
``u_ff(t)`` are evaluated exactly from the piecewise-polynomial trajectory (no
zero-order hold), the lead controller is continuous, and the LPV plant uses
``k(rho(t))``.  The loop is integrated with the classical fourth-order Runge-Kutta
method on a fixed grid of ``substeps`` steps per sample.  Every break of the
trajectory lies on the sample grid, so each RK4 step sees a smooth input: stage
inputs at the start of a step are right limits and at the end left limits, which
keeps the method's fourth order across the jumps of the snap.

The double integral ``w = iint u dt^2`` of the recorded force is integrated
along with the plant, so the simulator returns it exactly (to RK4 accuracy);
:func:`lpvff.signals.double_integral` is what a user's sampled record gets.

Measurement noise is added to the sampled output, held over the sample interval
(the controller sees it), and returned in ``y``; ``y_true`` is the noise-free
position.  Several noise realisations can be simulated at once (``noise`` of shape
``(R, N)``); the loop is then integrated for all of them together.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from lpvff.systems.controller import LeadController
from lpvff.systems.plant import TwoMassSpringDamper


@dataclass(frozen=True)
class ClosedLoopData:
    """Sampled closed-loop record (arrays of length N, or (R, N) for R noise realisations)."""

    t: np.ndarray
    r: np.ndarray          # reference position
    rho: np.ndarray        # scheduling variable
    u: np.ndarray          # recorded actuator force command u_ff + u_fb
    u_ff: np.ndarray       # feedforward force
    y: np.ndarray          # measured position (with noise)
    y_true: np.ndarray     # true position of mass 2
    w: np.ndarray          # exact double integral of u, w(0) = w'(0) = 0
    R: np.ndarray = field(repr=False, default=None)   # (5, N) reference derivatives r..r''''

    @property
    def e(self) -> np.ndarray:
        """Tracking error ``r - y`` of the true position [m]."""
        return self.r - self.y_true

    @property
    def Ts(self) -> float:
        return float(self.t[1] - self.t[0])

    def rms_error(self) -> float:
        return float(np.sqrt(np.mean(self.e**2)))

    def as_columns(self, realisation: int | None = None) -> dict:
        """The contract's data-file columns ``t, r, rho, u, y``."""
        pick = (lambda a: a) if realisation is None else (lambda a: a[realisation])
        return {"t": self.t, "r": self.r, "rho": self.rho, "u": pick(self.u), "y": pick(self.y)}


Disturbance = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``f(t, x) -> force on mass 1``: an effect the feedforward model does not declare.
``t`` is a scalar time, ``x`` the plant state of shape (4, R)."""


def simulate(trajectory, feedforward=None, *, plant: TwoMassSpringDamper | None = None,
             controller: LeadController | None = None, Ts: float = 1e-3, substeps: int = 16,
             noise: np.ndarray | None = None, disturbance: Disturbance | None = None,
             input_delay: float = 0.0, rho_is_reference: bool = True) -> ClosedLoopData:
    """Simulate the closed loop of Fig. 1 for ``trajectory`` with ``feedforward``.

    Parameters
    ----------
    trajectory : :class:`lpvff.systems.trajectory.Trajectory`; breaks must lie on the sample grid.
    feedforward : object with ``force(R, P)`` (see :mod:`lpvff.model.paper`) or None.
    plant, controller : defaults are the paper's plant and the book's lead controller.
    Ts : sample time of the record [s].
    substeps : RK4 steps per sample.
    noise : measurement noise added to the sampled output, shape (N,) or (R, N).
    disturbance : an extra force on mass 1 ``f(t, x)`` the model does not know.
    input_delay : the plant receives the force command ``input_delay`` seconds late [s].
    rho_is_reference : the benchmark's choice ``rho = r`` (the only one implemented).
    """
    if not rho_is_reference:
        raise NotImplementedError("only rho = r is implemented")
    plant = plant or TwoMassSpringDamper()
    controller = controller or LeadController()
    if Ts <= 0 or substeps < 1:
        raise ValueError("Ts must be positive and substeps at least 1")
    if input_delay < 0:
        raise ValueError("input_delay must be non-negative")

    t0 = float(trajectory.breaks[0])
    N = int(round(trajectory.duration / Ts)) + 1
    off_grid = np.abs((trajectory.breaks - t0) / Ts - np.round((trajectory.breaks - t0) / Ts))
    if np.any(off_grid > 1e-6):
        raise ValueError("trajectory breaks must lie on the sample grid (plan it with the same Ts)")
    t = t0 + Ts * np.arange(N)

    if noise is None:
        noise = np.zeros((1, N))
        squeeze = True
    else:
        noise = np.asarray(noise, dtype=float)
        squeeze = noise.ndim == 1
        noise = np.atleast_2d(noise)
        if noise.shape[1] != N:
            raise ValueError(f"noise must have {N} samples per realisation, got {noise.shape[1]}")
    n_real = noise.shape[0]

    h = Ts / substeps
    n_steps = (N - 1) * substeps
    ts = t0 + h * np.arange(n_steps)
    # exogenous signals at the RK4 stage times: start (right limit), middle, end (left limit)
    # nudged by 1e-7 h inside the step so that rounding in ts can never pick the
    # neighbouring polynomial piece at a break (the shift itself is negligible)
    eps = 1e-7 * h
    stage_t = (ts + eps, ts + h / 2, ts + h - eps)
    stage_side = ("right", "right", "left")
    ref = [trajectory(tt, 4, side=s) for tt, s in zip(stage_t, stage_side)]
    kk = [plant.k(Rs[0]) for Rs in ref]
    uff = [feedforward.force(Rs, Rs[:3]) if feedforward is not None else np.zeros(n_steps) for Rs in ref]

    # delayed force command via a history buffer on the half-step grid
    delay_half_steps = input_delay / (h / 2)
    if input_delay > 0 and delay_half_steps < 2 - 1e-9:
        raise ValueError(f"input_delay must be at least one integration step ({h:g} s) or zero")
    history = np.zeros((2 * n_steps + 3, n_real)) if input_delay > 0 else None

    def delayed(index_half: float) -> np.ndarray:
        """Command at (half-step index - delay) by linear interpolation; zero before the start (causal:
        why this is not lpvff.signals.advance, see there)."""
        pos = index_half - delay_half_steps
        if pos <= 0:
            return np.zeros(n_real)
        i = int(np.floor(pos))
        f = pos - i
        return (1 - f) * history[i] + f * history[min(i + 1, history.shape[0] - 1)]

    # one linear time-varying system in z = [x (4), xc (nc), w, w']:
    #   z' = (M0 + k(rho(t)) M1) z + b(t) + E force_extra
    A0, A1 = plant.stiffness_split()
    _, B, Cp, _ = plant.matrices(0.5)
    Bp, Cy = B[:, 0], Cp[0]
    Cs = controller.ss()
    Ac, Bc, Cc, Dc = (np.asarray(M, dtype=float) for M in (Cs.A, Cs.B, Cs.C, Cs.D))
    nc = Ac.shape[0]
    Bc, Cc, Dc = Bc[:, 0], Cc[0], float(Dc[0, 0])
    nz = 4 + nc + 2
    iw = 4 + nc
    Cu = np.zeros(nz)                 # u_cmd = Cu z + u_ff + Dc (r - n)
    Cu[:4] = -Dc * Cy
    Cu[4:iw] = Cc
    M0 = np.zeros((nz, nz))
    M0[:4, :4] = A0
    M0[:4] += np.outer(Bp, Cu)
    M0[4:iw, :4] = -np.outer(Bc, Cy)
    M0[4:iw, 4:iw] = Ac
    M0[iw, iw + 1] = 1.0
    M0[iw + 1] = Cu
    M1 = np.zeros((nz, nz))
    M1[:4, :4] = A1
    ex_in = np.concatenate([Bp, Bc * 0, [0.0, 0.0]])   # how an extra force on mass 1 enters
    b_cmd = np.zeros(nz)                               # how u_ff + Dc (r - n) enters
    b_cmd[:4] = Bp
    b_cmd[iw + 1] = 1.0
    b_ref = np.zeros(nz)
    b_ref[4:iw] = Bc
    # exogenous part per stage: b = b_cmd (u_ff + Dc r) + b_ref r;   noise part: -(b_cmd Dc + b_ref) n
    bexo = [np.outer(b_cmd, uff[s] + Dc * ref[s][0]) + np.outer(b_ref, ref[s][0]) for s in range(3)]
    bnoise = -(b_cmd * Dc + b_ref)
    nonlinear = disturbance is not None or input_delay > 0

    y0 = float(trajectory(t0, 0)[0])
    z = np.zeros((nz, n_real))
    z[0] = z[1] = y0

    out_y = np.empty((N, n_real))
    out_u = np.empty((N, n_real))
    out_w = np.empty((N, n_real))
    out_uff = np.empty(N)

    def command(stage, i, z, nk):
        return Cu @ z + uff[stage][i] + Dc * (ref[stage][0, i] - nk)

    def rates(stage, i, z, nk, bn, time, half_index):
        dz = M0 @ z + kk[stage][i] * (M1 @ z) + (bexo[stage][:, i])[:, None] + bn
        if nonlinear:
            extra = np.zeros(n_real)
            if history is not None:
                u_cmd = command(stage, i, z, nk)
                history[half_index] = u_cmd      # mid-step: k3 overwrites k2's value
                extra = extra + delayed(half_index) - u_cmd
            if disturbance is not None:
                extra = extra + disturbance(time, z[:4])
            dz = dz + np.outer(ex_in, extra)
        return dz

    for i in range(n_steps):
        k = i // substeps
        nk = noise[:, k]
        bn = np.outer(bnoise, nk)
        if i % substeps == 0:
            out_y[k] = Cy @ z[:4] + nk
            out_u[k] = command(0, i, z, nk)
            out_w[k] = z[iw]
            out_uff[k] = uff[0][i]
        k1 = rates(0, i, z, nk, bn, ts[i], 2 * i)
        k2 = rates(1, i, z + (h / 2) * k1, nk, bn, ts[i] + h / 2, 2 * i + 1)
        k3 = rates(1, i, z + (h / 2) * k2, nk, bn, ts[i] + h / 2, 2 * i + 1)
        k4 = rates(2, i, z + h * k3, nk, bn, ts[i] + h, 2 * i + 2)
        z = z + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)

    # last sample: the command at the end point (left limit)
    Rend = trajectory(t[-1], 4, side="left")
    uff_end = float(feedforward.force(Rend[:, None], Rend[:3, None])[0]) if feedforward is not None else 0.0
    nk = noise[:, N - 1]
    out_y[-1] = Cy @ z[:4] + nk
    out_u[-1] = Cu @ z + uff_end + Dc * (Rend[0] - nk)
    out_w[-1] = z[iw]
    out_uff[-1] = uff_end

    Rs = trajectory(t, 4, side="right")
    y_meas = out_y.T
    y_true = y_meas - noise
    pick = (lambda a: a[0]) if squeeze else (lambda a: a)
    return ClosedLoopData(t=t, r=Rs[0], rho=Rs[0].copy(), u=pick(out_u.T), u_ff=out_uff,
                          y=pick(y_meas), y_true=pick(y_true), w=pick(out_w.T), R=Rs)
