"""Reader for the measured six-axis industrial-robot recordings (data layer).

Three 10-s recordings of a six-axis industrial robot (a KUKA KR 300 class arm) with all axes
moving at once, from the GitHub repository ``JonasWeigand/Robot_Identification``
(J. Weigand, J. Ulmen, A. Janot, M. Ruskowski; MIT licence, folder
``data/recorded_trajectories/``).  Keep that attribution wherever the data or figures made
from them are shown (:data:`ATTRIBUTION`).

A recording is a MATLAB ``.mat`` file.  :func:`load_run` reads it into a :class:`RobotRun`
in SI units on the link side:

* angles in rad (the ``rec`` fields are in degrees; the position and velocity from the motor
  encoders are already converted to the link side by the source);
* torques in N m on the link side: the recorded motor-side torque times the gear ratio
  ``para.u`` (motor over link);
* the motor angle of an axis is its link angle times its gear ratio.

The source also stores quantities of its own robot model along the reference trajectory.
Two of them are read here, checked against the source repository's scripts and against the
data (book chapter 7): ``tau_ff_all`` (+ ``tau_ff_init``) is the source's model-based
feed-forward torque on the motor side, ``u_inv * (M(q) q'' + C(q, q') q' + G(q) + friction)``
along the reference minus its initial value (the recorded ``tau_ff_init`` adds it back), and
``m_all`` holds, per axis, the diagonal entry ``M_kk(q)`` of the model's inertia matrix along
the reference [kg m^2, link side].  The other model fields (``tau_a_all``, ``tau_c_all``, ...)
are not read: they do not match ``M q''`` of these trajectories in our checks.

:func:`contract_columns` and :func:`write_contract_csv` turn runs into data files in the
command line's format (``t, r, rho_1, rho_2, u, y``) for one axis.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import scipy.io

from lpvff.data.io import save_record
from lpvff.errors import DataError

__all__ = ["ATTRIBUTION", "GEAR_RATIOS", "RobotRun", "load_run", "motion_interval",
           "contract_columns", "write_contract_csv"]

ATTRIBUTION = ("Robot data: J. Weigand, J. Ulmen, A. Janot, M. Ruskowski, "
               "github.com/JonasWeigand/Robot_Identification (MIT licence)")

#: Gear ratios (motor over link) of axes 1-6 as stored in ``para.u`` of the recordings.
AXES = 6
"""Joints of the robot: the rows of every recorded quantity."""
SAME_TS = 1e-6
"""Runs joined in one data file must agree in sample time to this fraction of it."""
GEAR_RATIOS = (1798 / 7, 1872 / 7, 757 / 3, 221.0, 5032 / 21, 206793 / 1340)

_REC_FIELDS = ("time_cont", "act_pos_mot_deg", "act_vel_mot_deg_per_s", "act_pos_se_deg",
               "act_torque_abs_nm", "ref_pos_deg", "ref_vel_simple_deg_per_s")


@dataclass(frozen=True, eq=False)
class RobotRun:
    """One recording, link side, SI units.  Arrays of six axes are ``(6, N)``, axis k in row k-1."""

    name: str
    source: str
    t: np.ndarray                # (N,) s
    q: np.ndarray                # (6, N) link angle from the motor encoders [rad]
    qd: np.ndarray               # (6, N) link velocity from the motor encoders [rad/s]
    q_link_encoder: np.ndarray   # (3, N) link angle from the link-side encoders of axes 1-3 [rad]
    tau: np.ndarray              # (6, N) link-side torque = motor torque * gear ratio [N m]
    tau_motor: np.ndarray        # (6, N) motor-side torque as recorded [N m]
    q_ref: np.ndarray            # (6, N) reference angle [rad]
    qd_ref: np.ndarray           # (6, N) reference velocity [rad/s]
    gear: np.ndarray             # (6,) gear ratios, motor over link
    tau_model: np.ndarray | None = None      # (6, N) source's model feed-forward torque, link side [N m]
    inertia_model: np.ndarray | None = None  # (6, N) source's model M_kk(q) along the reference [kg m^2]

    @property
    def n(self) -> int:
        return int(self.t.size)

    @property
    def Ts(self) -> float:
        return float((self.t[-1] - self.t[0]) / (self.n - 1))

    def motor_angle(self, axis: int = 1) -> np.ndarray:
        """Motor angle of ``axis`` (1-6) [rad]: link angle times gear ratio."""
        return self.q[axis - 1] * self.gear[axis - 1]


def _field(struct, name: str, path: str, where: str):
    if not hasattr(struct, name):
        raise DataError(f"{path}: field '{where}.{name}' is missing")
    return np.asarray(getattr(struct, name), dtype=float)


def _rows(a: np.ndarray, rows: int, n: int, path: str, what: str) -> np.ndarray:
    if a.shape != (rows, n):
        raise DataError(f"{path}: field '{what}' has shape {a.shape}, expected ({rows}, {n})")
    if not np.all(np.isfinite(a)):
        k = int(np.argmax(~np.isfinite(a).all(axis=0)))
        raise DataError(f"{path}: field '{what}' has a non-finite value at sample {k}")
    return a


def load_run(path, name: str | None = None) -> RobotRun:
    """Read one recording (``.mat``); every problem is a one-line :class:`DataError`."""
    spath = os.fspath(path)
    if not os.path.isfile(spath):
        raise DataError(f"{spath}: no such file")
    try:
        mat = scipy.io.loadmat(spath, squeeze_me=True, struct_as_record=False)
    except Exception as exc:          # scipy raises several types for a file that is not a .mat
        raise DataError(f"{spath}: not a readable MATLAB file ({type(exc).__name__})") from None
    if "rec" not in mat:
        raise DataError(f"{spath}: struct 'rec' (the measurements) is missing")
    rec = mat["rec"]
    t = _field(rec, "time_cont", spath, "rec").ravel()
    n = t.size
    if n < 2 or not np.all(np.diff(t) > 0):
        raise DataError(f"{spath}: field 'rec.time_cont' is not a strictly increasing time vector")
    deg = np.pi / 180
    arrays = {}
    for f in _REC_FIELDS[1:]:
        arrays[f] = _rows(_field(rec, f, spath, "rec"), AXES, n, spath, f"rec.{f}")
    if "para" in mat and hasattr(mat["para"], "u"):
        gear = np.asarray(mat["para"].u, dtype=float).ravel()
        if gear.shape != (AXES,) or not np.all(gear > 0):
            raise DataError(f"{spath}: field 'para.u' (gear ratios) must be {AXES} positive numbers")
    else:
        gear = np.asarray(GEAR_RATIOS)
    tau_model = inertia_model = None
    if "tau_ff_all" in mat:
        ff = _rows(np.asarray(mat["tau_ff_all"], dtype=float), AXES, n, spath, "tau_ff_all")
        init = np.asarray(mat.get("tau_ff_init", np.zeros(AXES)), dtype=float).ravel()
        if init.shape != (AXES,):
            raise DataError(f"{spath}: field 'tau_ff_init' must hold 6 numbers")
        tau_model = (ff + init[:, None]) * gear[:, None]
    if "m_all" in mat:
        inertia_model = _rows(np.asarray(mat["m_all"], dtype=float), AXES, n, spath, "m_all")
    tau_motor = arrays["act_torque_abs_nm"]
    return RobotRun(
        name=name or os.path.splitext(os.path.basename(spath))[0],
        source=spath,
        t=t - t[0],
        q=arrays["act_pos_mot_deg"] * deg,
        qd=arrays["act_vel_mot_deg_per_s"] * deg,
        q_link_encoder=arrays["act_pos_se_deg"][:3] * deg,
        tau=tau_motor * gear[:, None],
        tau_motor=tau_motor,
        q_ref=arrays["ref_pos_deg"] * deg,
        qd_ref=arrays["ref_vel_simple_deg_per_s"] * deg,
        gear=gear,
        tau_model=tau_model,
        inertia_model=inertia_model,
    )


def motion_interval(run: RobotRun, axis: int = 1, threshold: float = np.deg2rad(0.5)) -> slice:
    """Samples from the first to the last one at which ``|qd| > threshold`` [rad/s] on ``axis``."""
    moving = np.abs(run.qd[axis - 1]) > threshold
    if not moving.any():
        raise DataError(f"{run.source}: axis {axis} never moves faster than {threshold:g} rad/s")
    i0 = int(np.argmax(moving))
    i1 = run.n - int(np.argmax(moving[::-1]))
    return slice(i0, i1)


def contract_columns(run: RobotRun, axis: int = 1, scheduling=(2, 3), margin: float | None = None) -> dict:
    """Columns of the command line's data format for one axis of one run.

    ``t`` [s] (``k * Ts`` from 0), ``r`` the reference angle of ``axis`` [rad], ``rho_1``,
    ``rho_2``, ... the measured link angles of the ``scheduling`` axes [rad], ``u`` the link-side
    torque of ``axis`` [N m], ``y`` its measured link angle (motor encoder) [rad].  With
    ``margin`` (s) only the motion interval of ``axis`` widened by ``margin`` on each side is
    kept (the runs rest about 1.5 s at either end, holding a stiction torque of about 500 N m
    on axis 1 that a model of the motion does not describe).
    """
    if not 1 <= axis <= AXES or any(not 1 <= a <= AXES for a in scheduling):
        raise DataError(f"axes are numbered 1 to {AXES}, got axis {axis} and scheduling {tuple(scheduling)}")
    sl = slice(0, run.n)
    if margin is not None:
        m = motion_interval(run, axis)
        k = int(round(margin / run.Ts))
        sl = slice(max(m.start - k, 0), min(m.stop + k, run.n))
    n = sl.stop - sl.start
    cols = {"t": np.arange(n) * run.Ts, "r": run.q_ref[axis - 1, sl]}
    for i, a in enumerate(scheduling, start=1):
        cols[f"rho_{i}"] = run.q[a - 1, sl]
    cols["u"] = run.tau[axis - 1, sl]
    cols["y"] = run.q[axis - 1, sl]
    return cols


def write_contract_csv(path, runs, axis: int = 1, scheduling=(2, 3), margin: float | None = None) -> None:
    """Write one or several runs as a data file in the command line's format (``.csv`` or ``.npz``).

    Several runs become consecutive experiments: an integer ``experiment`` column (0, 1, ...)
    and a time axis that continues uniformly across them.
    """
    runs = [runs] if isinstance(runs, RobotRun) else list(runs)
    if not runs:
        raise DataError("write_contract_csv: no runs given")
    parts = [contract_columns(r, axis, scheduling, margin) for r in runs]
    Ts = runs[0].Ts
    if any(abs(r.Ts - Ts) > SAME_TS * Ts for r in runs):
        raise DataError("write_contract_csv: the runs have different sample times")
    out = {c: [] for c in parts[0]}
    exp, t0 = [], 0.0
    for k, p in enumerate(parts):
        for c in p:
            out[c].append(p[c] + (t0 if c == "t" else 0.0))
        exp.append(np.full(p["t"].size, k))
        t0 += p["t"].size * Ts
    table = {c: np.concatenate(v) for c, v in out.items()}
    if len(parts) > 1:
        table["experiment"] = np.concatenate(exp).astype(float)
    save_record(path, table)
