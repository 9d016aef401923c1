"""Robustness sweep of :func:`lpvff.diagnosis.search.diagnose`: a simulated plant with one undeclared effect
(or none) under settings the diagnosis is not told (sample time, reference, noise, how the effect
is implemented). Book chapter 5 shows its table."""
from __future__ import annotations

import numpy as np

from lpvff.data.io import Record
from lpvff.diagnosis.search import diagnose
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, multi_move

__all__ = ["robustness_sweep", "sweep_cases"]


def sweep_cases():
    """(name, Ts, waypoints, bounds (v, a, j, d), noise std, effect spec, expected first effect)."""
    B0, B1 = (0.5, 1, 4, 16), (0.3, 2, 10, 100)
    two, one, five = [0.2, 0.8, 0.3], [0.2, 0.8], [0.1, 0.9, 0.4, 0.6, 0.2]
    return [
        ("clean, noise 0", 2e-3, two, B0, 0, {}, "none"),
        ("clean, noise 1e-8", 2e-3, two, B0, 1e-8, {}, "none"),
        ("clean, noise 1e-7", 2e-3, two, B0, 1e-7, {}, "none"),
        ("clean, noise 1e-6", 2e-3, two, B0, 1e-6, {}, "none"),
        ("clean, noise 0, Ts 1 ms", 1e-3, two, B0, 0, {}, "none"),
        ("clean, noise 1e-7, Ts 1 ms", 1e-3, two, B0, 1e-7, {}, "none"),
        ("clean, noise 1e-7, Ts 0.5 ms, 1 move", 5e-4, one, B0, 1e-7, {}, "none"),
        ("clean, noise 1e-7, 1 move", 2e-3, one, B0, 1e-7, {}, "none"),
        ("clean, noise 1e-7, Ts 1 ms, 4 moves", 1e-3, five, B1, 1e-7, {}, "none"),
        ("clean, noise 1e-6, Ts 1 ms, 4 moves", 1e-3, five, B1, 1e-6, {}, "none"),
        ("clean, noise 1e-8, Ts 0.5 ms, 1 move", 5e-4, one, B0, 1e-8, {}, "none"),
        ("Coulomb 0.05 N", 2e-3, two, B0, 1e-7, {"coulomb": 0.05}, "coulomb_friction"),
        ("Coulomb 0.05 N, noise 1e-6", 2e-3, two, B0, 1e-6, {"coulomb": 0.05}, "coulomb_friction"),
        ("Coulomb 2 N, Ts 1 ms", 1e-3, two, B0, 1e-7, {"coulomb": 2.0}, "coulomb_friction"),
        ("Coulomb 0.3 N, Ts 1 ms, 4 moves, noise 1e-6", 1e-3, five, B1, 1e-6, {"coulomb": 0.3}, "coulomb_friction"),
        ("Coulomb 0.5 N, Ts 1 ms, 1 move", 1e-3, one, B0, 1e-7, {"coulomb": 0.5}, "coulomb_friction"),
        ("Coulomb 0.3 N, sign (stick)", 2e-3, two, B0, 1e-7, {"coulomb_sign": 0.3}, "coulomb_friction"),
        ("Coulomb 1 N, Ts 0.5 ms, noise 1e-8", 5e-4, two, B0, 1e-8, {"coulomb": 1.0}, "coulomb_friction"),
        ("offset 0.05 N", 2e-3, two, B0, 1e-7, {"offset": 0.05}, "force_offset"),
        ("offset 0.05 N, noise 1e-6", 2e-3, two, B0, 1e-6, {"offset": 0.05}, "force_offset"),
        ("offset 1 N, Ts 1 ms, 1 move", 1e-3, one, B0, 1e-7, {"offset": 1.0}, "force_offset"),
        ("offset 0.3 N, Ts 1 ms, 4 moves, noise 0", 1e-3, five, B1, 0, {"offset": 0.3}, "force_offset"),
        ("cogging 0.05 N / 5 mm, Ts 1 ms", 1e-3, two, B0, 1e-7, {"cogging": (0.05, 0.005)}, "cogging"),
        ("cogging 0.5 N / 100 mm", 2e-3, two, B0, 1e-7, {"cogging": (0.5, 0.1)}, "cogging"),
        ("cogging 0.2 N / 20 mm, Ts 1 ms, 4 moves, noise 1e-8", 1e-3, five, B1, 1e-8,
         {"cogging": (0.2, 0.02)}, "cogging"),
        ("cogging 0.05 N / 100 mm, noise 1e-6", 2e-3, two, B0, 1e-6, {"cogging": (0.05, 0.1)}, "cogging"),
        ("cogging 0.1 N / 10 mm on the load, 1 move", 2e-3, one, B0, 1e-7, {"cogging_load": (0.1, 0.01)}, "cogging"),
        ("cogging 0.3 N / 50 mm, Ts 0.5 ms", 5e-4, two, B0, 1e-7, {"cogging": (0.3, 0.05)}, "cogging"),
        ("delay 1 ms, Ts 1 ms", 1e-3, two, B0, 1e-7, {"delay": 1e-3}, "delay"),
        ("delay 1 ms, Ts 2 ms", 2e-3, two, B0, 1e-7, {"delay": 1e-3}, "delay"),
        ("delay 4 ms", 2e-3, two, B0, 1e-7, {"delay": 4e-3}, "delay"),
        ("delay 2 ms, 4 moves, noise 1e-6", 2e-3, five, B1, 1e-6, {"delay": 2e-3}, "delay"),
        ("delay 6 ms, Ts 0.5 ms, 1 move, noise 1e-8", 5e-4, one, B0, 1e-8, {"delay": 6e-3}, "delay"),
        ("delay 10 ms, Ts 1 ms, 1 move", 1e-3, one, B0, 1e-7, {"delay": 10e-3}, "delay"),
        ("spring 0.5 N/m to 0.5 m", 2e-3, two, B0, 1e-7, {"spring": 0.5}, "pose_force"),
        ("spring 5 N/m, Ts 1 ms, 4 moves, noise 1e-6", 1e-3, five, B1, 1e-6, {"spring": 5.0}, "pose_force"),
        ("bump 0.1 N, width 50 mm, 4 moves", 2e-3, five, B0, 1e-7, {"bump": (0.1, 0.05)}, "pose_force"),
        ("disturbance 0.05 N at 0.3 Hz", 2e-3, two, B0, 1e-7, {"disturbance": (0.05, 0.3)}, "disturbance"),
        ("disturbance 0.2 N at 2 Hz, Ts 1 ms, 4 moves", 1e-3, five, B1, 1e-7, {"disturbance": (0.2, 2.0)},
         "disturbance"),
    ]


def _sweep_disturbance(spec):
    """Force on mass 1 ``f(t, x)`` (x = [x1, x2, v1, v2]) and the input delay of an effect spec."""
    kw = {}
    for key, val in spec.items():
        if key == "coulomb":
            kw["disturbance"] = lambda t, x, F=val: -F * np.tanh(x[2] / 1e-3)
        elif key == "coulomb_sign":
            kw["disturbance"] = lambda t, x, F=val: -F * np.sign(x[2])
        elif key == "offset":
            kw["disturbance"] = lambda t, x, F=val: F * np.ones(x.shape[1])
        elif key == "cogging":
            kw["disturbance"] = lambda t, x, A=val[0], P=val[1]: A * np.sin(2 * np.pi * x[0] / P)
        elif key == "cogging_load":
            kw["disturbance"] = lambda t, x, A=val[0], P=val[1]: A * np.sin(2 * np.pi * x[1] / P)
        elif key == "spring":
            kw["disturbance"] = lambda t, x, K=val: -K * (x[0] - 0.5)
        elif key == "bump":
            kw["disturbance"] = lambda t, x, A=val[0], W=val[1]: A * np.exp(-0.5 * ((x[0] - 0.45) / W) ** 2)
        elif key == "disturbance":
            kw["disturbance"] = lambda t, x, A=val[0], f=val[1]: A * np.sin(2 * np.pi * f * t) * np.ones(x.shape[1])
        elif key == "delay":
            kw["input_delay"] = val
    return kw


def robustness_sweep(names=None, seed: int = 11, closed_loop: bool = True):
    """Simulate each case of the robustness sweep (feedback only; RK4 with 2-4 substeps),
    diagnose it, and return rows ``{case, expected, effects, parameter, rel_before, rel_after}``;
    with ``closed_loop`` also the RMS tracking error of the same plant (same noise) with the
    baseline and with the diagnosed feedforward (``tracking_before``, ``tracking_after``)."""
    rows = []
    for name, Ts, wp, b, sigma, spec, expected in sweep_cases():
        if names is not None and name not in names:
            continue
        traj = multi_move(wp, Bounds(*b), Ts=Ts, dwell=0.2)
        n = int(round(traj.duration / Ts)) + 1
        noise = sigma * np.random.default_rng(seed).standard_normal(n)
        kw = dict(Ts=Ts, substeps=2 if Ts < 2e-3 else 4, noise=noise, **_sweep_disturbance(spec))
        data = simulate(traj, **kw)
        result = diagnose(Record(**data.as_columns()))
        out = result.to_dict()
        par = out["steps"][0]["parameters"] if out["steps"] else {}
        text = {"coulomb_friction": lambda: f"Fc = {par['coulomb']:.3g} N",
                "force_offset": lambda: f"offset = {par['offset']:.3g} N",
                "cogging": lambda: f"P = {1e3 * par['period']:.4g} mm, A = {par['cogging_amplitude']:.3g} N",
                "delay": lambda: f"tau = {1e3 * par['delay']:.4g} ms",
                "asymmetric_friction": lambda: (f"Fv+ - Fv- = {par['velocity_positive']:.3g} N s/m, "
                                                f"Fc+ - Fc- = {par['coulomb_positive']:.3g} N"),
                "pose_force": lambda: f"over {par.get('over', 'y')}",
                "disturbance": lambda: (f"f = {par['frequency']:.4g} Hz, "
                                        f"A = {par['disturbance_amplitude']:.3g} N")}.get(out["effect"], lambda: "")()
        rows.append({"case": name, "expected": expected, "effects": out["effects"], "parameter": text,
                     "rel_before": out["relative_error_before"], "rel_after": out["relative_error_after"]})
        if closed_loop:
            before, after = result.simulation_feedforwards()
            rows[-1]["tracking_before"] = simulate(traj, before, **kw).rms_error()
            rows[-1]["tracking_after"] = simulate(traj, after, **kw).rms_error()
    return rows
