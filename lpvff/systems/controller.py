"""Feedback controller C of Fig. 1: a lead filter with a second-order low-pass roll-off.

The paper only says "a lead filter".  We design it for the rigid-body part of the
plant, ``P_rb(s) = 1 / ((m1 + m2) s^2)``, so that the open loop crosses 0 dB at the
bandwidth ``f_bw`` with the lead's phase maximum there:

    C(s) = k_p (1 + s/w_z) / (1 + s/w_p) * w_lp^2 / (s^2 + 2 z_lp w_lp s + w_lp^2)

with ``w_z = w_bw / a`` and ``w_p = a w_bw``.  The low-pass keeps the controller's
gain down at the lightly damped, non-collocated resonance (27-34 Hz over rho in
[0.2, 0.8]).  All LTI work (loop shapes, margins, Bode plots) is python-control's.
"""
from __future__ import annotations

from dataclasses import dataclass, asdict

import numpy as np
import control as ct


@dataclass(frozen=True)
class LeadController:
    """Settings of the lead controller (bandwidth in Hz, lead ratio, low-pass)."""

    bandwidth: float = 5.0        # open-loop crossover [Hz]
    lead_ratio: float = 4.0       # w_p / w_bw = w_bw / w_z
    lowpass: float = 30.0         # low-pass corner [Hz]
    lowpass_damping: float = 0.7
    mass: float = 1.5             # rigid-body mass the gain is designed for [kg]

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not value > 0:
                raise ValueError(f"controller setting {name} must be positive, got {value!r}")

    def tf(self) -> ct.TransferFunction:
        """The controller ``C(s)`` (input e, output u) as a python-control transfer function."""
        wb = 2 * np.pi * self.bandwidth
        a = self.lead_ratio
        wz, wp = wb / a, wb * a
        wl = 2 * np.pi * self.lowpass
        lead = ct.tf([1 / wz, 1], [1 / wp, 1])
        lp = ct.tf([wl**2], [1, 2 * self.lowpass_damping * wl, wl**2])
        shape = lead * lp
        # gain so that |C P_rb| = 1 at the bandwidth
        gain = self.mass * wb**2 / abs(shape(1j * wb))
        C = gain * shape
        C.input_labels, C.output_labels = ["e"], ["u_fb"]
        return C

    def ss(self) -> ct.StateSpace:
        """Minimal state-space realisation of ``C(s)`` (used by the simulator)."""
        return ct.ss(self.tf(), inputs="e", outputs="u_fb", name="C")


def loop_margins(controller: LeadController, plant, rhos) -> list[dict]:
    """Gain margin, phase margin, crossover and closed-loop stability at frozen rho values."""
    C = controller.tf()
    rows = []
    for rho in np.atleast_1d(rhos):
        L = C * plant.transfer_function(float(rho))
        gm, pm, sm, wg, wp, ws = ct.stability_margins(L, returnall=False)
        cl = ct.feedback(L, 1)
        stable = bool(np.all(np.real(ct.poles(cl)) < 0))
        rows.append({
            "rho": float(rho),
            "gain_margin_db": float(20 * np.log10(gm)) if np.isfinite(gm) else float("inf"),
            "phase_margin_deg": float(pm),
            "crossover_hz": float(wp / (2 * np.pi)),
            "modulus_margin": float(sm),
            "stable": stable,
        })
    return rows
