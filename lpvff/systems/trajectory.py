"""Fourth-order (snap-limited) point-to-point reference trajectories.

The references used in the paper's experiments are smooth point-to-point moves
whose snap (fourth derivative of position) is piecewise constant.  This module
plans them with the method of Lambrechts, Boerlage & Steinbuch (2005),
"Trajectory planning and feedforward design for electromechanical motion
systems", *Control Engineering Practice* 13(2), 145-157.

Profile
-------
One move of distance ``p > 0`` consists of 15 segments of constant snap with
only four distinct durations: ``t1`` (snap ``+-d``), ``t2`` (constant jerk),
``t3`` (constant acceleration) and ``t4`` (constant velocity).  The snap
sequence is::

    +d 0 -d 0 -d 0 +d 0 -d 0 +d 0 +d 0 -d
    t1 t2 t1 t3 t1 t2 t1 t4 t1 t2 t1 t3 t1 t2 t1

so the move takes ``T = 8 t1 + 4 t2 + 2 t3 + t4``.  Writing the cumulative
durations

    s1 = t1,  s2 = t1 + t2,  s3 = s1 + s2 + t3,  s4 = s1 + s2 + s3 + t4,

the peak jerk, acceleration and velocity are ``d s1``, ``d s1 s2`` and
``d s1 s2 s3``, the distance is ``p = d s1 s2 s3 s4`` and ``T = s1+s2+s3+s4``.
Each of jerk, acceleration and velocity rises and falls monotonically, so these
peaks are the maxima of the absolute values.

Planning
--------
The durations are found one level at a time, ``t1`` first.  At each level the
duration is the largest one for which no bound, and not the distance, would be
exceeded if all later durations were zero; the first bound that is hit decides.
If every bound is reached this gives

    t1 = j/d,  t2 = a/j - t1,  t3 = v/a - 2 t1 - t2,  t4 = p/v - (4 t1 + 2 t2 + t3),

and ``T = p/v + v/a + a/j + j/d``.  When a bound is not reached (short move) the
corresponding durations are zero and the distance fixes the last non-zero one.

With a sample time ``Ts`` every duration is rounded up to a whole number of
samples before the next level is computed, and the next level uses the bounds
that the rounded durations leave: after rounding ``t1`` the jerk that may still
be reached is ``min(j, d s1)``, after rounding ``t2`` the acceleration is
``min(a, J s2)`` and so on.  Finally the snap is lowered to
``d = p / (s1 s2 s3 s4)`` so that the end point is hit exactly.  Because each
level respects the bounds left by the rounded earlier levels, the lowered snap
keeps all four bounds (see :func:`phase_durations`).  In continuous time this
greedy choice is the minimum-time member of the profile family (checked
numerically against a constrained optimiser while writing the tests).

Trajectories are represented by :class:`Trajectory`, a piecewise quartic
polynomial stored as break times, the constant snap on each segment and the
initial state.  The states at the breaks are accumulated from the exact Taylor
increments with error-free summation, so mirror-symmetric pulses cancel exactly
and every planned move ends exactly at rest (no drift over long sequences);
evaluation is a Taylor expansion from the state at the start of the segment.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

__all__ = ["Bounds", "phase_durations", "Trajectory", "point_to_point", "multi_move"]

#: Tolerance used when rounding durations up to whole samples, so that e.g.
#: 0.027 / 0.001 = 27.000000000000004 is not pushed to 28 samples by round-off:
#: ``_SAMPLE_TOL`` samples, or the relative ``_SAMPLE_RTOL`` for very long
#: phases (far above the round-off of ``t / Ts``, far below the 1e-9 accuracy
#: to which the bounds are kept).
_SAMPLE_TOL = 1e-9
_SAMPLE_RTOL = 1e-12

#: A phase shorter than this fraction of the preceding ones is round-off of a
#: phase that is zero in exact arithmetic (e.g. ``a/J - t1`` when ``J t1 = a``).
_NOISE = 1e-12

#: Snap pattern of one positive move: (phase index 0..3 = t1..t4, snap sign).
_PATTERN = (
    (0, +1), (1, 0), (0, -1), (2, 0), (0, -1), (1, 0), (0, +1), (3, 0),
    (0, -1), (1, 0), (0, +1), (2, 0), (0, +1), (1, 0), (0, -1),
)


# ----------------------------------------------------------------------------- input
def _number(what: str, value, positive: bool) -> float:
    """``value`` as a float, or ValueError naming ``what`` and the requirement."""
    kind = "a positive finite number" if positive else "a finite number"
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {kind}, got {value!r}") from None
    if not (math.isfinite(x) and (x > 0 or not positive)):
        raise ValueError(f"{what} must be {kind}, got {value!r}")
    return x


def _check_positive(name: str, value) -> float:
    return _number(name, value, positive=True)


def _check_finite(name: str, value) -> float:
    return _number(name, value, positive=False)


def _check_Ts(Ts) -> float | None:
    return None if Ts is None else _number("sample time Ts", Ts, positive=True)


@dataclass(frozen=True)
class Bounds:
    """Bounds on the magnitude of the reference derivatives.

    Attributes
    ----------
    v, a, j, d : float
        Maximum absolute velocity, acceleration, jerk and snap (all positive and
        finite, in consistent units, e.g. m/s, m/s^2, m/s^3, m/s^4).
    """

    v: float
    a: float
    j: float
    d: float

    def __post_init__(self):
        names = {"v": "velocity", "a": "acceleration", "j": "jerk", "d": "snap"}
        for attr, word in names.items():
            value = _check_positive(f"{word} bound Bounds.{attr}", getattr(self, attr))
            object.__setattr__(self, attr, value)


# ---------------------------------------------------------------------- planning
def _samples_up(duration: float, Ts: float) -> int:
    """Number of samples of length ``Ts`` needed to cover ``duration`` (rounded up)."""
    n = duration / Ts
    return max(0, int(math.ceil(n - max(_SAMPLE_TOL, _SAMPLE_RTOL * n))))


def _root_u2_u_minus_c(s: float, c: float) -> float:
    """The root ``u > s`` of ``u^2 (u - s) = c`` for ``s >= 0``, ``c > 0``.

    The left side is increasing and convex for ``u >= s``; Newton's method from
    the upper bound ``u = s + c**(1/3)`` decreases monotonically to the root.
    """
    u = s + c ** (1.0 / 3.0)
    for _ in range(200):
        f = u * u * (u - s) - c
        fp = u * (3.0 * u - 2.0 * s)
        step = f / fp
        u_new = u - step
        if not u_new < u:           # monotone decrease stopped: converged
            break
        u = u_new
    return u


def _first_level(p: float, b: Bounds) -> float:
    """Continuous ``t1``: pure snap pulses (t2 = t3 = t4 = 0) up to the first bound hit."""
    return min(
        b.j / b.d,                      # jerk  d t1          = j
        math.sqrt(b.a / b.d),           # acc   d t1^2        = a
        (b.v / (2.0 * b.d)) ** (1 / 3),  # vel   2 d t1^3      = v
        (p / (8.0 * b.d)) ** 0.25,      # dist  8 d t1^4      = p
    )


def _second_level(p: float, b: Bounds, s1: float, J: float) -> float:
    """Continuous ``t2`` for given ``s1 = t1`` and reachable jerk ``J`` (t3 = t4 = 0)."""
    t2_acc = b.a / J - s1                                   # J s2 = a
    t2_vel = 0.5 * (math.sqrt(s1 * s1 + 4.0 * b.v / J) - s1) - s1   # J s2 (s1 + s2) = v
    # distance: J s2 s3 s4 = p with s3 = s1 + s2, s4 = 2 (s1 + s2); u = s1 + s2
    t2_dist = _root_u2_u_minus_c(s1, p / (2.0 * J)) - 2.0 * s1
    return max(0.0, min(t2_acc, t2_vel, t2_dist))


def _third_level(p: float, b: Bounds, s1: float, s2: float, A: float) -> float:
    """Continuous ``t3`` for given ``s1, s2`` and reachable acceleration ``A`` (t4 = 0)."""
    sig = s1 + s2
    t3_vel = b.v / A - sig                                   # A s3 = v
    # distance: A s3 s4 = p with s4 = sig + s3
    t3_dist = 0.5 * (math.sqrt(sig * sig + 4.0 * p / A) - sig) - sig
    return max(0.0, min(t3_vel, t3_dist))


def _drop_noise(t: float, ref: float) -> float:
    """Zero a duration that is only round-off compared with the earlier ones (``ref``)."""
    return 0.0 if t <= _NOISE * ref else t


def _plan(distance: float, bounds: Bounds, Ts: float | None):
    """Durations ``[t1..t4]``, their sample counts (or None) and the snap used."""
    p = distance
    counts = []

    def rounded(t: float) -> float:
        if Ts is None:
            return t
        n = _samples_up(t, Ts)
        counts.append(n)
        return n * Ts

    t1 = rounded(_first_level(p, bounds))
    s1 = t1
    J = min(bounds.j, bounds.d * s1)         # jerk still reachable with this t1

    t2 = rounded(_drop_noise(_second_level(p, bounds, s1, J), s1))
    s2 = s1 + t2
    A = min(bounds.a, J * s2)                # acceleration still reachable

    t3 = rounded(_drop_noise(_third_level(p, bounds, s1, s2, A), s1 + s2))
    s3 = s1 + s2 + t3
    V = min(bounds.v, A * s3)                # velocity still reachable

    t4 = rounded(_drop_noise(max(0.0, p / V - (s1 + s2 + s3)), s1 + s2 + s3))
    s4 = s1 + s2 + s3 + t4

    snap = p / (s1 * s2 * s3 * s4)
    if Ts is None:
        # in exact arithmetic snap == d; remove round-off above the bound
        snap = min(snap, bounds.d)
    durations = np.array([t1, t2, t3, t4], dtype=float)
    return durations, (None if Ts is None else counts), snap


def phase_durations(distance: float, bounds: Bounds, Ts: float | None = None) -> tuple[np.ndarray, float]:
    """Phase durations and snap of one snap-limited move (Lambrechts et al., 2005).

    Parameters
    ----------
    distance : float
        Length of the move, ``> 0``.
    bounds : Bounds
        Velocity, acceleration, jerk and snap bounds.
    Ts : float or None
        Sample time.  If given, every duration is a whole number of samples
        (rounded up level by level) and the snap is lowered to hit ``distance``.

    Returns
    -------
    durations : ndarray, shape (4,)
        ``[t1, t2, t3, t4]``: durations of the constant-snap, constant-jerk,
        constant-acceleration and constant-velocity phases (all ``>= 0``).
    snap : float
        Snap magnitude actually used, ``<= bounds.d``.

    Notes
    -----
    With ``s1 = t1``, ``s2 = t1 + t2``, ``s3 = s1 + s2 + t3`` and
    ``s4 = s1 + s2 + s3 + t4`` the lowered snap is ``snap = p / (s1 s2 s3 s4)``.
    The rounding keeps ``s4 >= p / V``, ``s3 >= V / A``, ``s2 >= A / J`` and
    ``s1 >= J / d`` with ``V <= v``, ``A <= a``, ``J <= j``, hence the peaks
    ``p / s4``, ``p / (s3 s4)``, ``p / (s2 s3 s4)`` and ``snap`` of velocity,
    acceleration, jerk and snap stay within the bounds.
    """
    p = _check_positive("distance", distance)
    if not isinstance(bounds, Bounds):
        raise ValueError(f"bounds must be a Bounds instance, got {type(bounds).__name__}")
    Ts = _check_Ts(Ts)
    durations, _, snap = _plan(p, bounds, Ts)
    return durations, snap


# -------------------------------------------------------------------- trajectory
class _ExactSum:
    """Running floating-point sum without rounding error accumulation.

    The exact value of the sum is kept as a short list of non-overlapping
    partial sums (error-free "two-sum" transformations); :meth:`value` rounds it
    once.  Increments that cancel exactly in real arithmetic therefore give an
    exact zero, e.g. the jerk after ``+d t1`` and ``-d t1``.
    """

    def __init__(self, start: float = 0.0):
        self._parts: list[float] = []
        self.add(start)

    def add(self, x: float) -> None:
        kept = []
        for y in self._parts:
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)           # exact: x + y == hi + lo
            if lo != 0.0:
                kept.append(lo)
            x = hi
        kept.append(x)
        self._parts = kept

    def value(self) -> float:
        return math.fsum(self._parts)


def _segment_increments(state, snap: float, h: float):
    """Increments of ``(r, v, a, j)`` over a segment of length ``h`` and constant ``snap``.

    Exact Taylor polynomials from the start state; written so that negating the
    state and the snap negates every increment exactly (mirror-symmetric pulses
    cancel in floating point).
    """
    _, v, a, j = state
    return (
        h * (v + h * (a / 2 + h * (j / 6 + h * snap / 24))),
        h * (a + h * (j / 2 + h * snap / 6)),
        h * (j + h * snap / 2),
        h * snap,
    )


def _break_states(initial, snap: np.ndarray, h: np.ndarray) -> np.ndarray:
    """States ``(r, v, a, j)`` at all breaks, accumulated with exact sums."""
    sums = [_ExactSum(x) for x in initial]
    states = np.empty((snap.size + 1, 4))
    states[0] = initial
    for i in range(snap.size):
        for acc, inc in zip(sums, _segment_increments(states[i], snap[i], h[i])):
            acc.add(inc)
        states[i + 1] = [acc.value() for acc in sums]
    return states


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Piecewise-quartic reference with piecewise-constant snap.

    Attributes
    ----------
    breaks : ndarray, shape (n+1,)
        Non-decreasing times at which the snap may change; ``breaks[0]`` is the
        start time.  Zero-length segments are allowed and harmless.
    snap : ndarray, shape (n,)
        Snap on ``[breaks[i], breaks[i+1])``.
    initial : tuple
        ``(r, dr, d2r, d3r)`` at ``breaks[0]``.
    durations : ndarray, shape (n,), optional
        Exact segment lengths used to compute the states (default
        ``np.diff(breaks)``, which carries the round-off of the break times).
        The planners pass the planned durations so that, e.g., a jerk pulse
        ``+d t1, -d t1`` returns exactly to zero and moves end exactly at rest.
        Must agree with ``np.diff(breaks)`` up to round-off.
    states : ndarray, shape (n+1, 4)
        Derived: ``(r, dr, d2r, d3r)`` at every break, computed exactly from the
        polynomial pieces.
    """

    breaks: np.ndarray
    snap: np.ndarray
    initial: tuple = (0.0, 0.0, 0.0, 0.0)
    durations: np.ndarray | None = field(default=None, repr=False)
    states: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        breaks = np.array(self.breaks, dtype=float).reshape(-1)
        snap = np.array(self.snap, dtype=float).reshape(-1)
        if breaks.size < 1:
            raise ValueError("Trajectory needs at least one break time")
        if snap.size != breaks.size - 1:
            raise ValueError(f"Trajectory needs len(snap) == len(breaks) - 1, got {snap.size} and {breaks.size}")
        if not (np.all(np.isfinite(breaks)) and np.all(np.isfinite(snap))):
            raise ValueError("Trajectory breaks and snap must be finite")
        if np.any(np.diff(breaks) < 0):
            raise ValueError("Trajectory breaks must be non-decreasing")
        initial = tuple(float(x) for x in self.initial)
        if len(initial) != 4 or not all(math.isfinite(x) for x in initial):
            raise ValueError("Trajectory initial state must be 4 finite numbers (r, dr, d2r, d3r)")
        gaps = np.diff(breaks)
        if self.durations is None:
            h = gaps
        else:
            h = np.array(self.durations, dtype=float).reshape(-1)
            scale = max(1.0, float(np.max(np.abs(breaks))))
            if h.shape != gaps.shape or not np.allclose(h, gaps, rtol=1e-9, atol=1e-12 * scale):
                raise ValueError("Trajectory durations must equal np.diff(breaks) up to round-off")
        states = _break_states(initial, snap, h)
        for arr in (breaks, snap, h, states):
            arr.flags.writeable = False
        object.__setattr__(self, "breaks", breaks)
        object.__setattr__(self, "snap", snap)
        object.__setattr__(self, "initial", initial)
        object.__setattr__(self, "durations", h)
        object.__setattr__(self, "states", states)

    @property
    def duration(self) -> float:
        """``breaks[-1] - breaks[0]``."""
        return float(self.breaks[-1] - self.breaks[0])

    def __call__(self, t, nderiv: int = 4, side: str = "right") -> np.ndarray:
        """Evaluate the reference and its derivatives.

        Parameters
        ----------
        t : float or array_like
            Evaluation times.
        nderiv : int
            Highest derivative returned, ``0 <= nderiv <= 4``.
        side : {'right', 'left'}
            At a break, ``'right'`` uses the segment starting there (right
            limit of the snap), ``'left'`` the segment ending there.

        Returns
        -------
        ndarray, shape (nderiv+1, len(t)) or (nderiv+1,) for scalar ``t``
            Rows ``r, r', r'', r''', r''''``.  Outside ``[breaks[0],
            breaks[-1]]`` the position is held at the boundary value and all
            derivatives are zero (rest).
        """
        if side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {side!r}")
        if isinstance(nderiv, bool) or int(nderiv) != nderiv or not 0 <= nderiv <= 4:
            raise ValueError(f"nderiv must be an integer in 0..4, got {nderiv!r}")
        nderiv = int(nderiv)
        tt = np.asarray(t, dtype=float)
        scalar = tt.ndim == 0
        tt = tt.reshape(-1)
        n = self.snap.size
        idx = np.searchsorted(self.breaks, tt, side=side) - 1
        before = idx < 0
        after = idx >= n
        k = np.clip(idx, 0, max(n - 1, 0))
        out = np.zeros((5, tt.size))
        if n > 0:
            tau = tt - self.breaks[k]
            r0, v0, a0, j0 = self.states[k].T
            s = self.snap[k]
            out[0] = r0 + tau * (v0 + tau * (a0 / 2 + tau * (j0 / 6 + tau * s / 24)))
            out[1] = v0 + tau * (a0 + tau * (j0 / 2 + tau * s / 6))
            out[2] = a0 + tau * (j0 + tau * s / 2)
            out[3] = j0 + tau * s
            out[4] = s
        out[:, before] = 0.0
        out[0, before] = self.states[0, 0]
        out[:, after] = 0.0
        out[0, after] = self.states[-1, 0]
        out = out[: nderiv + 1]
        return out[:, 0] if scalar else out

    def sample(self, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """Sample on ``t = breaks[0] + Ts * arange(N)``, ``N = round(duration / Ts) + 1``.

        Returns
        -------
        t : ndarray, shape (N,)
        R : ndarray, shape (5, N)
            ``self(t)``: rows ``r, r', r'', r''', r''''``.
        """
        Ts = _check_positive("sample time Ts", Ts)
        N = int(round(self.duration / Ts)) + 1
        t = self.breaks[0] + Ts * np.arange(N)
        return t, self(t)


# ------------------------------------------------------------------------- moves
def _build(pieces, Ts: float | None, t0: float, r0: float) -> Trajectory:
    """Trajectory from a list of (duration or sample count, snap) pieces; skips empty ones."""
    pieces = [(h, s) for h, s in pieces if h > 0]
    snaps = np.array([s for _, s in pieces], dtype=float)
    if Ts is None:
        h = np.array([h for h, _ in pieces], dtype=float)
        total = _ExactSum()
        offsets = np.empty(h.size + 1)
        offsets[0] = 0.0
        for i, hi in enumerate(h):
            total.add(hi)
            offsets[i + 1] = total.value()
    else:
        counts = np.array([int(h) for h, _ in pieces], dtype=np.int64)
        h = counts * Ts
        offsets = np.concatenate([[0], np.cumsum(counts)]) * Ts
    return Trajectory(breaks=t0 + offsets, snap=snaps, initial=(r0, 0.0, 0.0, 0.0), durations=h)


def _move_list(distance: float, bounds: Bounds, Ts: float | None):
    """(duration-or-count, snap) pieces of one move of signed ``distance``."""
    durations, counts, snap = _plan(abs(distance), bounds, Ts)
    sign = 1.0 if distance > 0 else -1.0
    units = durations if Ts is None else np.array(counts)
    return [(units[ph], sign * s * snap) for ph, s in _PATTERN]


def point_to_point(distance: float, bounds: Bounds, Ts: float | None = None,
                   start: float = 0.0, t0: float = 0.0) -> Trajectory:
    """One snap-limited move from ``start`` to ``start + distance``.

    Parameters
    ----------
    distance : float
        Signed, non-zero length of the move (negative: mirrored profile).
    bounds : Bounds
        Velocity, acceleration, jerk and snap bounds.
    Ts : float or None
        Sample time; if given, all breaks lie on ``t0 + k Ts``.
    start : float
        Start position (at rest).
    t0 : float
        Start time.

    Returns
    -------
    Trajectory
        Zero-length phases are left out.
    """
    distance = _check_finite("distance", distance)
    if distance == 0:
        raise ValueError("distance must be non-zero")
    if not isinstance(bounds, Bounds):
        raise ValueError(f"bounds must be a Bounds instance, got {type(bounds).__name__}")
    Ts = _check_Ts(Ts)
    start = _check_finite("start position", start)
    t0 = _check_finite("start time t0", t0)
    return _build(_move_list(distance, bounds, Ts), Ts, t0, start)


def multi_move(waypoints: Sequence[float], bounds: Bounds, Ts: float | None = None,
               dwell: float = 0.0, t0: float = 0.0) -> Trajectory:
    """Successive snap-limited moves through ``waypoints``, with rests between them.

    Parameters
    ----------
    waypoints : sequence of float
        Positions; the reference starts at rest at ``waypoints[0]`` and visits
        the others in turn (at least two).  A repeated waypoint gives a move of
        zero duration (only the rests around it remain).
    bounds : Bounds
        Bounds used for every move (each planned by :func:`point_to_point`).
    Ts : float or None
        Sample time; if given, every break lies on ``t0 + k Ts`` (integer
        sample counts are accumulated, so there is no drift).
    dwell : float
        Rest before the first move, between moves and after the last move
        (rounded up to whole samples if ``Ts`` is given), ``>= 0``.
    t0 : float
        Start time.

    Returns
    -------
    Trajectory
    """
    try:
        w = np.array(waypoints, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError("waypoints must be a sequence of numbers") from None
    if w.size < 2:
        raise ValueError(f"waypoints must contain at least two positions, got {w.size}")
    if not np.all(np.isfinite(w)):
        raise ValueError("waypoints must be finite")
    if not isinstance(bounds, Bounds):
        raise ValueError(f"bounds must be a Bounds instance, got {type(bounds).__name__}")
    Ts = _check_Ts(Ts)
    dwell = _check_finite("dwell", dwell)
    if dwell < 0:
        raise ValueError(f"dwell must be non-negative, got {dwell!r}")
    t0 = _check_finite("start time t0", t0)
    rest = (dwell if Ts is None else _samples_up(dwell, Ts), 0.0)
    pieces = [rest]
    for p in np.diff(w):
        if p != 0:
            pieces.extend(_move_list(float(p), bounds, Ts))
        pieces.append(rest)
    return _build(pieces, Ts, t0, float(w[0]))
