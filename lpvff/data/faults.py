"""Faults that real test rigs put into records: found, named, and repaired, split or refused.

:func:`screen` looks at a loaded :class:`~lpvff.data.io.Record` (which already
passed the file checks of :mod:`lpvff.data.io`) and decides per fault class what
a careful engineer would do:

``time_unit`` (refused)
    a sample time of :data:`SLOW_TS` or more is not a motion record's: the
    likely cause, t written in milliseconds (or microseconds, or as a sample
    index), is named.
``constant`` (refused / warned)
    a constant ``y`` (no motion: encoder not connected) or ``u`` is refused, and
    so is a ``rho`` dimension that is constant or takes too few values (for
    identify and diagnose; warned about in a reference); a constant ``r`` is
    warned about. One judgement of constancy: :func:`lpvff.data.io.constant_value`.
``glitch`` (repaired / refused)
    an isolated outlier of 1 to :data:`MAX_GLITCH_WIDTH` samples in ``y`` or
    ``u``. Detection: the leave-one-out residual of a local cubic,
    ``e_k = (x_{k-2} - 4x_{k-1} + 6x_k - 4x_{k+1} + x_{k+2}) / 6`` (equal to the
    outlier's size at the outlier), against :data:`CANDIDATE_THRESHOLD` times a
    local robust scale (mean ``|e|`` over +-:data:`HALF_WINDOW` samples without
    the centre, at least the block's MAD, the column's quantisation step and
    :data:`REL_FLOOR` times its range). A flagged place is then judged by local
    least squares over +-:data:`FIT_MARGIN` samples (degree :data:`FIT_DEGREE`):
    one polynomial through it plus free values at the outlier's samples, or two
    independent polynomials left and right of a cut, each against the
    alternatives without a fault (one polynomial, or one with a kink of the
    velocity and a step of the acceleration at a knot: a sharp change of the
    force), by chi^2 + p log n with the noise taken as the larger of the local
    noise and the fault model's own residual (an F-test, so that a transient
    no model here describes is not called a fault). An outlier is replaced by
    the polynomial through its neighbours; more than
    ``max(MIN_GLITCHES, GLITCH_FRACTION N)`` in one column are refused, with the rows.
    A force with a snap feedforward steps at every snap switch (on the order of one switch per
    hundred samples): the local scale leaves the places that stand out (and the two samples on each
    side) out of its mean (:data:`EXCLUDE_PASSES`), and a window ends before the flagged places
    beside it, so that a glitch between two steps is judged against the smooth force there. The
    cost is O(N) and vectorised over every experiment at once: candidates block-wise, and the
    flagged places judged in batches that share a window shape (each alternative model is a
    projection of the window, :class:`_Geometry`); no cap counts the legitimate steps.
``join`` (split / refused)
    a jump of ``y`` where two experiments were joined in one file without an
    ``experiment`` column: the position itself jumps, by more than
    THRESHOLD / 2 noise levels and more than :data:`JUMP_MOTION_FACTOR` times the
    largest change of the velocity from one sample to the next beside it. The
    contract says every experiment starts at rest, so a jump after which ``y``
    is at rest is split there (the returned record gets an ``experiment``
    column; rows reported); a jump while the axis moves (lost encoder counts, a
    cut in the record) and any jump inside an experiment the file declares are
    refused. Steps of ``u`` are not faults (a feedforward with a snap term
    steps at every snap jump).
``quantisation`` (noted / warned)
    ``u`` or ``y`` on a grid of step q (a DAC, an encoder's resolution), with its
    rounding noise q / sqrt(12); a force quantised more coarsely than
    :data:`COARSE_DAC` of its range is warned about (its rounding noise can hide
    small force terms such as the snap term's). (:mod:`lpvff.data.io` no longer mistakes the flat top of
    a quantised smooth peak for saturation.)
``drift`` (warned)
    ``y`` moving linearly while the reference rests at the start of an
    experiment (where the contract has the record at rest), or moving away from
    the resting reference at its end (a settling loop moves towards it).

Refusals raise :class:`~lpvff.errors.DataError` with one line naming the file,
column and rows. Rows in messages and findings are file rows (0-based).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from lpvff.data.io import (BLOCK, EXPERIMENT, Record, check_rho_spread, column_range, constant_value,
                           quantisation_step, refuse_constant)
from lpvff.errors import DataError

__all__ = ["Finding", "FaultReport", "screen", "find_glitches_and_joins", "FAULTS", "ACTIONS",
           "PURPOSES", "SLOW_TS", "THRESHOLD"]

FAULTS = ("time_unit", "constant", "units", "start_in_motion", "freeze", "glitch", "join", "quantisation",
          "drift")
ACTIONS = ("repaired", "split", "warned", "noted")
PURPOSES = ("identify", "diagnose", "reference")

#: Sample times at or above this [s] are refused as a wrong unit of t.
SLOW_TS = 0.05
#: Rows whose |e| exceeds this many local standard deviations are examined.
CANDIDATE_THRESHOLD = 5.0
#: An outlier or cut is accepted when its local model lowers chi^2 + p log n by at
#: least THRESHOLD^2 against one smooth polynomial, and its size is at least
#: THRESHOLD / 2 local standard deviations (noise, or the misfit of the polynomial).
THRESHOLD = 10.0
#: Half width [samples] of the window of the local scale.
HALF_WINDOW = 64
#: Outliers no larger than this fraction of the column's range are ignored
#: (the detection floor of a noise-free record).
REL_FLOOR = 1e-9
#: Widest outlier that is repaired [samples].
MAX_GLITCH_WIDTH = 3
#: A column with more outliers than max(MIN_GLITCHES, GLITCH_FRACTION * N) is refused.
MIN_GLITCHES = 10
GLITCH_FRACTION = 1e-3
#: Samples on each side of a flagged cluster in the local fits.
FIT_MARGIN = 10
#: Polynomial degree of the local fits.
FIT_DEGREE = 4
#: A cut must jump by more than this many times the largest |second difference| of y
#: on either side of it (the change of the velocity from one sample to the next).
JUMP_MOTION_FACTOR = 2.0
#: A force quantised more coarsely than this fraction of its range is warned about: on the
#: closed-loop record of tests/test_faults.py theta_snap's error is 0.07 % unquantised,
#: 0.18 % at a step of 5.7e-6 of the range, 1.8 % at 3.2e-5, 16 % at 3.2e-4 and 100 % at
#: 5.7e-3 (``python benchmarks/faults_scaling.py theta``).
COARSE_DAC = 3e-5
#: Fewest samples of a local fit (a window cut short by the flagged places beside it).
MIN_WINDOW = 14
#: Fewest samples on each side of a cut in the local fits.
JOIN_SIDE = 6
#: Fewest samples of a local fit on each side of an outlier.
GLITCH_SIDE = 3
#: Passes that leave the places that stand out out of the local scale (steps beside a glitch).
EXCLUDE_PASSES = 2
#: Fewest samples left in a window for its scale to be used.
MIN_SCALE_SAMPLES = 32
#: The block's median |e| (a floor of the local scale) is taken over at most about this many rows.
MEDIAN_SAMPLES = 1 << 16
#: A column's quantisation step is judged on its first this many values (a sort of them).
QUANTUM_SAMPLES = 1 << 16
#: r and y whose ranges differ by more than this factor are refused as different units.
UNITS_FACTOR = 10.0
#: An experiment whose reference moves faster than this fraction of its peak speed at its first
#: sample starts in motion (warned: w = iint u assumes rest at the start). A slower start is left
#: alone: EMPS's records start at 11 % of their peak speed (where the benchmark's log was cut), a
#: missing momentum that the increments noise model absorbs.
MOTION_START = 0.25
#: y exactly constant for at least this many samples while the reference moves by more than
#: FREEZE_MOTION resolutions (the encoder's step, or 5 noise levels), and then jumping by more than
#: that (the encoder catching up), is an encoder freeze.
FREEZE_MIN = 10
FREEZE_MOTION = 5.0
#: Freezes up to this many samples are repaired (a polynomial through FREEZE_FIT samples on each
#: side); a longer one is refused, named.
MAX_FREEZE = 200
FREEZE_FIT = 20
#: Fewest resting samples at an experiment's start or end for the drift check.
MIN_REST = 20
#: A drift is reported when the line through the rest moves by more than this many
#: of its standard deviations.
DRIFT_THRESHOLD = 8.0
#: The reference rests where it stays within this fraction of its magnitude (at least 1) of one value.
REST_RTOL = 1e-12
#: Without an encoder step, y's resolution for the freeze check is this many noise levels.
FREEZE_NOISE = 5.0
#: Degree of the polynomial that repairs a freeze through FREEZE_FIT samples on each side.
FREEZE_DEGREE = 5
#: Samples at the ends of a glitch within this many local standard deviations of the polynomial
#: through its neighbours are not part of it.
GLITCH_EDGE = 5.0
#: After a jump of y, FIT_MARGIN + 1 samples spanning at most this many local standard deviations
#: are at rest: a join of experiments (split there), not lost counts.
JOIN_REST = 8.0
#: Fewest samples for a noise level from the MAD of 4th differences (ten differences).
MIN_NOISE_SAMPLES = 14
#: y moves smoothly from sample to sample (a densely sampled motion: the hint when t looks too slow)
#: when the RMS of its second differences is below this fraction of that of its first.
SMOOTH_MOTION = 0.1

_E_STD = math.sqrt(70.0) / 6.0   # std of e for white noise of unit std
_MEAN_ABS = math.sqrt(math.pi / 2)  # std / mean|.| of a Gaussian


@dataclass(frozen=True)
class Finding:
    """One fault: its class, the column, the file rows, what was done and a one-line message."""

    fault: str
    column: str
    rows: tuple[int, ...]
    action: str
    message: str
    size: float | None = None   # outlier / jump [column unit], drift [unit/s], step q

    def as_dict(self) -> dict:
        return {"fault": self.fault, "column": self.column, "rows": [int(r) for r in self.rows],
                "count": len(self.rows), "action": self.action, "message": self.message,
                "size": None if self.size is None else float(self.size)}


@dataclass(frozen=True)
class FaultReport:
    """What :func:`screen` found in a record."""

    source: str = ""
    n: int = 0
    findings: tuple[Finding, ...] = field(default_factory=tuple)

    def __bool__(self) -> bool:
        return bool(self.findings)

    def of(self, fault: str, column: str | None = None) -> list[Finding]:
        return [f for f in self.findings if f.fault == fault and (column is None or f.column == column)]

    def rows(self, fault: str, column: str | None = None) -> list[int]:
        return sorted(r for f in self.of(fault, column) for r in f.rows)

    @property
    def warnings(self) -> list[str]:
        """One line per finding that changed the record or needs the user's attention."""
        return [f.message for f in self.findings if f.action != "noted"]

    def as_dict(self) -> dict:
        return {"source": self.source, "n": self.n,
                "findings": [f.as_dict() for f in self.findings]}


# ----------------------------------------------------------------- helpers


def _src(record: Record) -> str:
    return f"{record.source}: " if record.source else ""


def _rows_text(rows: Sequence[int], limit: int = 8) -> str:
    rows = list(rows)
    shown = ", ".join(str(r) for r in rows[:limit])
    return shown + (f", ... ({len(rows)} in all)" if len(rows) > limit else "")


def _range(x: np.ndarray) -> float:
    lo, hi = column_range(x)
    return hi - lo


def _quantum(x: np.ndarray) -> float | None:
    """The quantisation step of a column, judged on its first :data:`QUANTUM_SAMPLES` values."""
    return quantisation_step(x, QUANTUM_SAMPLES)


def _noise(x: np.ndarray) -> float:
    """White-noise std of ``x`` from the MAD of its 4th differences (first block)."""
    s = np.asarray(x[:BLOCK], dtype=float)
    if s.size < MIN_NOISE_SAMPLES:
        return 0.0
    d = np.diff(s, 4)
    return float(1.482602218505602 * np.median(np.abs(d - np.median(d))) / math.sqrt(70.0))


# ------------------------------------------------------- glitches and joins


@dataclass(frozen=True)
class _Event:
    kind: str          # "glitch" or "join"
    start: int         # glitch: first sample; join: first sample after the cut (row of the column)
    width: int         # glitch width (0 for a join)
    size: float        # largest outlier deviation, or the jump in value at the cut
    slope_jump: float  # join only: jump of the slope [unit per sample]
    sigma: float
    fill: np.ndarray | None = None  # glitch: the neighbours' polynomial at its samples
    at_rest_after: bool = False


def _bounds_of(n: int, bounds) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, stops)`` of the experiments (one experiment of n rows when ``bounds`` is None)."""
    if bounds is None:
        return np.array([0]), np.array([n])
    b = np.asarray([(s, e) for _, s, e in bounds], dtype=np.int64).reshape(-1, 2)
    return b[:, 0], b[:, 1]


class _WindowSums:
    """Sums over +-HALF_WINDOW samples without the centre +-3, cut at a segment's ends and at the
    experiments' boundaries (local ``[s0, s1)`` ranges): ``wsum(v)`` for any per-row ``v``."""

    def __init__(self, L: int, s0: np.ndarray, s1: np.ndarray):
        H = HALF_WINDOW
        self.L = L
        r = np.arange(L)
        cnt = np.full(L, 2 * H + 1 - 7, dtype=float)
        for part in (r[:H + 4], r[max(0, L - H - 4):]):
            cnt[part] = ((np.minimum(part + H + 1, L) - np.maximum(part - H, 0))
                         - (np.minimum(part + 4, L) - np.maximum(part - 3, 0)))
        self.sel = None
        if s0.size > 1:                             # only rows near a boundary need the cut
            near = np.zeros(L + 1, dtype=np.int64)
            for edge in (s0[1:], s1[:-1]):
                np.add.at(near, np.clip(edge - H - 1, 0, L), 1)
                np.add.at(near, np.clip(edge + H + 1, 0, L), -1)
            sel = np.flatnonzero(np.cumsum(near[:L]) > 0)
            which = np.searchsorted(s0, sel, side="right") - 1
            e0, e1 = s0[which], s1[which]
            self.sel = sel
            self.wlo, self.whi = np.maximum(sel - H, e0), np.minimum(sel + H + 1, e1)
            self.ilo, self.ihi = np.maximum(sel - 3, e0), np.minimum(sel + 4, e1)
            cnt[sel] = (self.whi - self.wlo) - (self.ihi - self.ilo)
        self.count = cnt

    def __call__(self, v: np.ndarray) -> np.ndarray:
        H, L = HALF_WINDOW, self.L
        cp = np.zeros(L + 2 * H + 2)
        np.cumsum(v, out=cp[H + 1:L + H + 1])
        cp[L + H + 1:] = cp[L + H]
        total = (cp[2 * H + 1:2 * H + 1 + L] - cp[:L]) - (cp[H + 4:H + 4 + L] - cp[H - 3:H - 3 + L])
        if self.sel is not None:
            c = cp[H:L + H + 1]                     # c[i] = sum of v[:i]
            total[self.sel] = (c[self.whi] - c[self.wlo]) - (c[self.ihi] - c[self.ilo])
        return total


def _candidates(x: np.ndarray, floor: float, starts: np.ndarray, stops: np.ndarray):
    """Flagged rows of ``x`` (block-wise, vectorised over every experiment at once).

    Returns ``(rows, sigma, ratio)``: the rows whose |e| exceeds CANDIDATE_THRESHOLD local scales,
    the local noise there and |e| in local scales. Nothing is computed across an experiment's
    boundary: ``e`` needs two samples of the same experiment on each side, and the local scale's
    window is cut at the boundaries.
    """
    n = x.size
    pad = HALF_WINDOW + 4
    rows, sig, rat = [], [], []
    for lo in range(0, n, BLOCK):
        hi = min(n, lo + BLOCK)
        a, b = max(0, lo - pad), min(n, hi + pad)
        seg = np.asarray(x[a:b], dtype=float)
        L = seg.size
        if L < 5:
            continue
        e = np.zeros(L)
        e[2:-2] = (seg[:-4] - 4 * seg[1:-3] + 6 * seg[2:-2] - 4 * seg[3:-1] + seg[4:]) / 6
        ea = np.abs(e, out=e)
        # the experiments in this segment, as local [s0, s1) ranges
        i0 = int(np.searchsorted(starts, a, side="right")) - 1
        i1 = int(np.searchsorted(starts, b - 1, side="right")) - 1
        s0 = np.maximum(starts[i0:i1 + 1], a) - a
        s1 = np.minimum(stops[i0:i1 + 1], b) - a
        inside = np.ones(L, dtype=bool)
        # e needs two samples of the same experiment on each side
        for edge in (starts[i0:i1 + 1] - a, starts[i0:i1 + 1] - a + 1,
                     stops[i0:i1 + 1] - a - 1, stops[i0:i1 + 1] - a - 2):
            inside[edge[(edge >= 0) & (edge < L)]] = False
        ea[~inside] = 0.0
        wsum = _WindowSums(L, s0, s1)
        total, cnt = wsum(ea), wsum.count
        valid = ea[inside]
        if valid.size > MEDIAN_SAMPLES:                 # the floor's median on an even subsample
            valid = valid[::valid.size // MEDIAN_SAMPLES]
        mad = 1.482602218505602 * float(np.median(valid)) if valid.size else 0.0
        low = max(mad, floor)
        scale = np.maximum(_MEAN_ABS * total / np.maximum(cnt, 1), low)
        # the scale of the noise, not of the steps beside it: the places that stand out (and the
        # two samples on each side, which their pattern spans) are left out of it, twice
        for _ in range(EXCLUDE_PASSES):
            out = inside & (ea > CANDIDATE_THRESHOLD * scale)
            if not out.any():
                break
            ex = out.copy()
            for d in (1, 2):
                ex[d:] |= out[:-d]
                ex[:-d] |= out[d:]
            ex &= inside
            exf = ex.astype(float)
            left = cnt - wsum(exf)
            local = (total - wsum(ea * exf)) / np.maximum(left, 1)
            scale = np.where(left >= MIN_SCALE_SAMPLES, np.maximum(_MEAN_ABS * local, low), scale)
        core = slice(lo - a, hi - a)
        idx = np.flatnonzero(inside[core] & (ea[core] > CANDIDATE_THRESHOLD * scale[core]))
        rows.append(lo + idx)
        sig.append(scale[core][idx] / _E_STD)
        rat.append(ea[core][idx] / scale[core][idx])
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0)
    return np.concatenate(rows), np.concatenate(sig), np.concatenate(rat)


def _clusters(rows, sig, rat, starts):
    """``(first, last, sigma, peak)`` arrays: flagged rows at most 4 apart in one experiment."""
    if rows.size == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z, np.zeros(0), z
    exp = np.searchsorted(starts, rows, side="right") - 1
    new = np.concatenate([[True], (np.diff(rows) > 4) | (np.diff(exp) != 0)])
    first_i = np.flatnonzero(new)
    last_i = np.concatenate([first_i[1:], [rows.size]]) - 1
    sigma = np.minimum.reduceat(sig, first_i)
    # the peak: the first row of the largest ratio in each cluster
    label = np.cumsum(new) - 1
    best = np.maximum.reduceat(rat, first_i)
    is_best = rat == best[label]
    peak_i = first_i.copy()
    cand = np.flatnonzero(is_best)
    # first occurrence per cluster
    _, pos = np.unique(label[cand], return_index=True)
    peak_i[label[cand[pos]]] = cand[pos]
    return rows[first_i], rows[last_i], sigma, rows[peak_i]


def _orth(A: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the columns of A (m x p, full column rank expected)."""
    q, r = np.linalg.qr(A)
    keep = np.abs(np.diag(r)) > 1e-10 * max(1.0, float(np.max(np.abs(np.diag(r)))))
    return q[:, keep]


class _Geometry:
    """The local models of one window shape: every alternative as a projection of the window.

    Windows of ``m`` samples whose flagged cluster spans local rows ``f0..l0`` with its peak at
    ``p0`` share every design matrix: one polynomial of degree FIT_DEGREE (``V``), that polynomial
    plus a kink of the velocity and a step of the acceleration at a knot (smooth alternatives),
    plus free values at 1 to MAX_GLITCH_WIDTH samples (an outlier), or two polynomials left and
    right of a cut (a jump). Each alternative contains ``V``, so its residual sum of squares is
    that of ``V`` minus the squared projection of ``V``'s residual on the alternative's extra
    directions: all windows of the shape are judged with a few matrix products.
    """

    def __init__(self, m: int, f0: int, l0: int, p0: int):
        self.m = m
        i = np.arange(m, dtype=float)
        centre = (f0 + l0) / 2
        scale = max(1.0, (m - 1) / 2)
        xs = (i - centre) / scale
        V = np.vander(xs, FIT_DEGREE + 1)
        self.p0 = FIT_DEGREE + 1
        H = V @ np.linalg.pinv(V)
        self.H = H
        self.P0 = np.eye(m) - H                      # residual projector of one polynomial
        self.logn = math.log(m)
        # smooth alternatives: kinks at knots j - 0.5
        self.kinks = []
        for j in range(max(3, p0 - 2), min(m - 3, p0 + 3) + 1):
            knot = np.maximum(xs - (j - 0.5 - centre) / scale, 0.0)
            self.kinks.append(_orth(self.P0 @ np.column_stack([knot, knot**2])))
        # outliers at samples s0 .. s0 + w - 1
        self.glitches = []
        for s0 in range(max(2, p0 - 3), min(m - 3, p0 + 1) + 1):
            for w in range(1, MAX_GLITCH_WIDTH + 1):
                if s0 + w > m - 2:
                    break
                if min(s0, m - s0 - w) < GLITCH_SIDE:
                    continue                          # an outlier needs neighbours on both sides
                S = slice(s0, s0 + w)
                self.glitches.append((s0, w, np.linalg.inv(np.eye(w) - H[S, S])))
        # cuts before sample j: two polynomials; the jump and the slope jump as linear functionals
        self.joins = []
        side = min(FIT_MARGIN, JOIN_SIDE)
        for j in range(max(side, p0 - 1), min(m - side, p0 + 2) + 1):
            L = np.zeros((m, self.p0))
            xl = (i[:j] - (j - 0.5)) / max(1.0, (j - 1) / 2)
            L[:j] = np.vander(xl, self.p0)
            Q = _orth(self.P0 @ L)
            funcs = []
            for part, (sl, sc) in (("l", (slice(0, j), max(1.0, (j - 1) / 2))),
                                   ("r", (slice(j, m), max(1.0, (m - j - 1) / 2)))):
                Vp = np.vander((i[sl] - (j - 0.5)) / sc, self.p0)
                Pinv = np.linalg.pinv(Vp)
                at = lambda p: np.vander(np.array([(p - (j - 0.5)) / sc]), self.p0) @ Pinv  # noqa: E731
                g = np.zeros((3, m))
                g[0, sl], g[1, sl], g[2, sl] = at(j - 0.5)[0], at(j)[0], at(j - 1)[0]
                funcs.append(g)
            gl, gr = funcs
            jump = gr[0] - gl[0]
            slope = (gr[1] - gr[2]) - (gl[1] - gl[2])
            self.joins.append((j, Q, jump, slope))

    def classify(self, X: np.ndarray, sigma: np.ndarray, want_joins: bool):
        """Per window: kind (0 none, 1 glitch, 2 join), alternative index, fault rss, noise, gain."""
        K = X.shape[0]
        s2 = sigma**2
        logn = self.logn
        R0 = X @ self.P0                              # residual of one polynomial (P0 symmetric)
        rss0 = np.einsum("ij,ij->i", R0, R0)
        # the best smooth model
        crit_s = [rss0 / s2 + self.p0 * logn]
        rss_s = [rss0]
        for Q in self.kinks:
            rss = np.maximum(rss0 - np.sum((R0 @ Q) ** 2, axis=1), 0.0)
            rss_s.append(rss)
            crit_s.append(rss / s2 + (self.p0 + Q.shape[1]) * logn)
        p_s = np.array([self.p0] + [self.p0 + Q.shape[1] for Q in self.kinks])
        crit_s, rss_s = np.array(crit_s), np.array(rss_s)
        best_s = np.argmin(crit_s, axis=0)
        ar = np.arange(K)
        smooth_crit, smooth_rss, smooth_p = crit_s[best_s, ar], rss_s[best_s, ar], p_s[best_s]
        # the best fault model: outliers first, then cuts (the first of equal criteria wins)
        crit_f, rss_f, p_f = [], [], []
        for s0, w, M in self.glitches:
            r = R0[:, s0:s0 + w]
            d = r @ M.T
            rss = np.maximum(rss0 - np.einsum("ij,ij->i", r, d), 0.0)
            rss_f.append(rss)
            crit_f.append(rss / s2 + (self.p0 + w) * logn)
            p_f.append(self.p0 + w)
        for j, Q, _, _ in self.joins:
            rss = np.maximum(rss0 - np.sum((R0 @ Q) ** 2, axis=1), 0.0)
            rss_f.append(rss)
            crit_f.append(rss / s2 + 2 * self.p0 * logn)
            p_f.append(2 * self.p0)
        G = len(self.glitches)
        if not crit_f:
            return np.zeros(K, dtype=int), np.zeros(K, dtype=int), None, R0
        crit_f, rss_f, p_f = np.array(crit_f), np.array(rss_f), np.array(p_f)
        best_f = np.argmin(crit_f, axis=0)
        fcrit, frss, fp = crit_f[best_f, ar], rss_f[best_f, ar], p_f[best_f]
        sig = np.maximum(sigma, np.sqrt(frss / np.maximum(1, self.m - fp)))
        gain = (smooth_rss - frss) / sig**2 - (fp - smooth_p) * logn
        ok = (fcrit < smooth_crit) & (gain >= THRESHOLD**2)
        kind = np.where(ok, np.where(best_f < G, 1, 2), 0)
        if not want_joins:
            kind[kind == 2] = 0
        return kind, best_f, sig, R0


def _judge(x, first, last, sigma, peak, starts, stops, want_joins=True) -> list[_Event]:
    """The events of the flagged clusters, window shape by window shape."""
    exp = np.searchsorted(starts, first, side="right") - 1
    a = np.maximum(starts[exp], first - 2 - FIT_MARGIN)
    b = np.minimum(stops[exp], last + 3 + FIT_MARGIN)
    # a window ends before the places flagged beside it (the steps of a force that steps often)
    same = np.diff(exp) == 0
    a[1:] = np.where(same, np.maximum(a[1:], last[:-1] + 2), a[1:])
    b[:-1] = np.where(same, np.minimum(b[:-1], first[1:] - 1), b[:-1])
    m = b - a
    keep = (m >= MIN_WINDOW) & (a <= first - 2) & (b >= last + 3)
    a, b, m, first, last, sigma, peak, exp = (v[keep] for v in (a, b, m, first, last, sigma, peak, exp))
    key = np.stack([m, first - a, last - a, peak - a], axis=1)
    events: list[_Event] = []
    if key.shape[0] == 0:
        return events
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    splits = np.flatnonzero(np.diff(inverse[order])) + 1
    for g, members in zip(uniq, np.split(order, splits)):
        geo = _Geometry(*(int(v) for v in g))
        mm = int(g[0])
        for c0 in range(0, members.size, 1 << 15):        # bounded memory per batch
            sel = members[c0:c0 + (1 << 15)]
            idx = a[sel][:, None] + np.arange(mm)[None, :]
            X = np.asarray(x[idx.reshape(-1)], dtype=float).reshape(idx.shape)
            kind, best, sig, R0 = geo.classify(X, sigma[sel], want_joins)
            G = len(geo.glitches)
            for i in np.flatnonzero(kind):
                row0 = int(a[sel][i])
                val = X[i]
                if kind[i] == 1:
                    s0, w, M = geo.glitches[best[i]]
                    d = M @ R0[i, s0:s0 + w]              # y_S minus the neighbours' prediction
                    fill = val[s0:s0 + w] - d
                    dev = d.copy()
                    s = float(sig[i])
                    # samples at the ends of the glitch that the polynomial explains are not part of it
                    tol = GLITCH_EDGE * s
                    while w > 1 and abs(dev[0]) < tol:
                        s0, w, fill, dev = s0 + 1, w - 1, fill[1:], dev[1:]
                    while w > 1 and abs(dev[-1]) < tol:
                        w, fill, dev = w - 1, fill[:-1], dev[:-1]
                    if np.max(np.abs(dev)) < THRESHOLD / 2 * s:
                        continue
                    k = int(np.argmax(np.abs(dev)))
                    events.append(_Event("glitch", row0 + s0, w, float(dev[k]), 0.0, s, fill))
                else:
                    j, _, jf, sf = geo.joins[best[i] - G]
                    s = float(sig[i])
                    jump, slope_jump = float(jf @ val), float(sf @ val)
                    # a jump no larger than the change of the velocity from sample to sample
                    # cannot be told from a sharp change of the force at this sample rate
                    motion = max(float(np.max(np.abs(np.diff(val[:j], 2)))),
                                 float(np.max(np.abs(np.diff(val[j:], 2)))))
                    if abs(jump) < max(THRESHOLD / 2 * s, JUMP_MOTION_FACTOR * motion):
                        continue
                    after = val[j:min(mm, j + FIT_MARGIN + 1)]
                    at_rest = float(np.ptp(after)) <= JOIN_REST * s
                    events.append(_Event("join", row0 + j, 0, jump, slope_jump, s, None, at_rest))
    events.sort(key=lambda ev: ev.start)
    return events


def find_glitches_and_joins(x: np.ndarray, bounds=None, *, joins: bool = True,
                            q: float | None | bool = False) -> list[_Event]:
    """Outliers and cuts in one column (rows of ``x``), experiment by experiment.

    ``bounds`` are the record's ``experiment_bounds()`` (None: one experiment). The cost is O(N)
    and vectorised: the candidates are found block-wise over every experiment at once, and the
    flagged places are judged in batches of equal window shape (:class:`_Geometry`), so neither
    the number of experiments nor the number of legitimate steps (a snap feedforward's force
    steps at every snap switch) adds Python-level work per place. ``joins=False`` skips the
    details of cuts (a force may step; only its outliers are faults). ``q``: the column's
    quantisation step if known (None: not quantised; default: found here).
    """
    n = x.size
    if n == 0:
        return []
    floor = REL_FLOOR * _range(x)
    if q is False:
        q = _quantum(x)
    if q is not None:
        floor = max(floor, q)  # a quantised signal's rounding is not an outlier
    starts, stops = _bounds_of(n, bounds)
    rows, sig, rat = _candidates(x, floor, starts, stops)
    first, last, sigma, peak = _clusters(rows, sig, rat, starts)
    events = _judge(x, first, last, np.maximum(sigma, floor), peak, starts, stops, joins)
    return [ev for ev in events if abs(ev.size) > floor or ev.kind == "join"]


# ----------------------------------------------------------------- checks


def _check_time_unit(record: Record) -> None:
    if record.n < 2:
        return
    Ts = record.Ts
    if Ts < SLOW_TS:
        return
    src = _src(record)
    span = Ts * (record.n - 1)
    span_text = f"{span / 3600:.3g} h" if span >= 7200 else f"{span:.4g} s"
    smooth = ""
    if record.y is not None and record.n >= 16:
        y = np.asarray(record.y[:BLOCK], dtype=float)
        d1 = float(np.sqrt(np.mean(np.diff(y) ** 2)))
        d2 = float(np.sqrt(np.mean(np.diff(y, 2) ** 2)))
        if d1 > 0 and d2 < SMOOTH_MOTION * d1:
            smooth = "; y moves smoothly from sample to sample, as a densely sampled motion does"
    t = np.asarray(record.t[:BLOCK])
    if abs(Ts - 1.0) < 1e-9 and np.all(t == np.round(t)):
        cause = "t looks like a sample index, not a time in seconds"
    elif Ts / 1e3 < SLOW_TS:
        cause = f"is t in milliseconds? (then Ts = {Ts:.6g} ms; write t in seconds)"
    elif Ts / 1e6 < SLOW_TS:
        cause = f"is t in microseconds? (then Ts = {Ts:.6g} us; write t in seconds)"
    else:
        cause = "write t in seconds"
    raise DataError(
        f"{src}column 't': sample time {Ts:.6g} s ({1 / Ts:.3g} Hz; {record.n} samples span "
        f"{span_text}) is far too slow for a motion record{smooth}; {cause}"
    )


def _constant(record: Record, purpose: str, findings: list[Finding]) -> None:
    """Constant columns, judged once (:func:`lpvff.data.io.constant_value`): a constant ``y`` or ``u``
    is refused, a constant ``r`` warned about; ``rho`` is refused for identify and diagnose when it is
    constant or takes too few values (:func:`lpvff.data.io.check_rho_spread`), warned about in a reference."""
    src = _src(record)
    first = record.first_row
    if purpose != "reference":
        for name in ("y", "u"):
            col = getattr(record, name)
            if col is not None:
                refuse_constant(src, name, col, (first, first + record.n - 1))
        check_rho_spread(record, purpose)
    cols = [("r", record.r)]
    if purpose == "reference":
        cols += list(zip(record.rho_names, [record.rho] if record.rho.ndim == 1 else record.rho.T))
    for name, col in cols:
        value = constant_value(col)
        if value is not None:
            findings.append(Finding("constant", name, (), "warned", f"{src}column '{name}' is constant ({value:.6g})"))


def _quantisation(record: Record, findings: list[Finding], steps: dict) -> None:
    src = _src(record)
    for name, unit in (("u", "N"), ("y", "m")):
        col = getattr(record, name)
        if col is None:
            continue
        q = steps[name]
        if q is None:
            continue
        span = _range(col)
        bits = math.log2(span / q) if span > 0 else 0.0
        rms = q / math.sqrt(12.0)
        if name == "u":
            coarse = q > COARSE_DAC * span
            findings.append(Finding(
                "quantisation", "u", (), "warned" if coarse else "noted",
                f"{src}column 'u' is quantised to a step of {q:.3g} N (a DAC, {bits:.1f} bits over "
                f"the range used): rounding noise {rms:.2g} N rms"
                + ("; force terms no larger than that (the snap term?) may not be identifiable: identify "
                   "puts the rounding noise into the band (as white noise of variance q^2/12; --strict "
                   "refuses such a record)" if coarse else "; its flat peaks are not taken for saturation"), q))
        else:
            findings.append(Finding(
                "quantisation", "y", (), "noted",
                f"{src}column 'y' is quantised to a step of {q:.3g} m (the encoder's resolution; "
                f"rounding noise {rms:.2g} m rms)", q))


def _check_units(record: Record) -> None:
    """Refuse r and y on different scales (y in mm with r in m, ...), naming the factor."""
    if constant_value(record.r) is not None or constant_value(record.y) is not None:
        return                  # a constant column is judged by _constant, not by its scale
    span_r, span_y = _range(record.r), _range(record.y)
    ratio = span_y / span_r
    if 1 / UNITS_FACTOR <= ratio <= UNITS_FACTOR:
        return
    exponent = round(math.log10(ratio) / 3) * 3
    hint = {3: "y in mm with r in m?", 6: "y in um with r in m?", -3: "r in mm with y in m?",
            -6: "r in um with y in m?"}.get(exponent, "r and y in different units?")
    raise DataError(f"{_src(record)}columns 'r' and 'y' are on different scales: y spans {span_y:.4g}, "
                    f"r {span_r:.4g} ({ratio:.3g} times as much); {hint} (write both in m)")


def _start_in_motion(record: Record, findings: list[Finding]) -> None:
    """Warn about experiments whose reference already moves at their first sample."""
    r = record.r
    n = record.n
    if n < 3:
        return
    peak = max(float(np.max(np.abs(np.diff(np.asarray(r[a:min(n, a + BLOCK + 1)])))))
               for a in range(0, n - 1, BLOCK))
    if peak <= 0:
        return
    bounds = record.experiment_bounds()
    st = np.array([s for _, s, e in bounds if e - s >= 3])
    labels = [lab for lab, s, e in bounds if e - s >= 3]
    v0 = np.abs(np.asarray(r[st + 1]) - np.asarray(r[st]))
    bad = np.flatnonzero(v0 > MOTION_START * peak)
    if bad.size == 0:
        return
    k = int(bad[np.argmax(v0[bad])])
    rows = tuple(record.first_row + int(st[i]) for i in bad)
    which = "the record" if labels[k] is None else f"experiment {labels[k]}"
    more = f" ({bad.size} experiments in all)" if bad.size > 1 else ""
    findings.append(Finding(
        "start_in_motion", "r", rows, "warned",
        f"{_src(record)}{which} starts in motion: the reference moves at {v0[k] / record.Ts:.3g} m/s at "
        f"row {rows[list(bad).index(k)]} ({100 * v0[k] / peak:.0f} % of its peak speed){more}; w = iint u "
        f"assumes the record starts at rest (its momentum there is missing): start it where the axis rests",
        float(v0[k] / record.Ts)))


def _freezes(record: Record, q_y, findings: list[Finding]) -> np.ndarray | None:
    """Find runs where y stands exactly still while the reference moves (an encoder freeze); repair
    them by a polynomial through the neighbours, or refuse a long one. Returns the repaired y or None."""
    y, r = record.y, record.r
    n = record.n
    if n < FREEZE_MIN + 2:
        return None
    still = np.asarray(y[1:]) == np.asarray(y[:-1])          # y[k + 1] == y[k]
    for _, s, _ in record.experiment_bounds()[1:]:
        still[s - 1] = False
    edges = np.diff(np.concatenate([[0], still.view(np.int8), [0]]))
    a0, a1 = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # runs of still[a0:a1]
    long_ = (a1 - a0) >= FREEZE_MIN - 1
    a0, a1 = a0[long_], a1[long_]
    if a0.size == 0:
        return None
    res = max(q_y or 0.0, FREEZE_NOISE * _noise(y), REL_FLOOR * _range(y))
    moved = np.array([float(np.ptp(np.asarray(r[b0:b1 + 1]))) for b0, b1 in zip(a0, a1)])
    # the encoder catches up after a freeze: y jumps at the run's end (a rest ends smoothly)
    after = np.minimum(a1 + 1, n - 1)
    catch = np.abs(np.asarray(y[after], dtype=float) - np.asarray(y[a1], dtype=float))
    frozen = (moved > FREEZE_MOTION * res) & (catch > FREEZE_MOTION * res)
    a0, a1, moved = a0[frozen], a1[frozen], moved[frozen]
    if a0.size == 0:
        return None
    src = _src(record)
    out = np.array(y, dtype=float)
    bounds = record.experiment_bounds()
    starts = np.array([s for _, s, _ in bounds])
    stops = np.array([e for _, _, e in bounds])
    rows = []
    for b0, b1, mv in zip(a0, a1, moved):
        first, last = int(b0) + 1, int(b1)          # y[b0] is the last good value, frozen b0+1..b1
        length = last - first + 1
        e = int(np.searchsorted(starts, first, side="right")) - 1
        lo, hi = first - FREEZE_FIT, last + 1 + FREEZE_FIT
        where = f"rows {record.first_row + first}-{record.first_row + last}"
        if length > MAX_FREEZE or lo < starts[e] or hi > stops[e]:
            raise DataError(
                f"{src}column 'y' freezes at {float(y[first]):.6g} for {length} samples ({where}) while "
                f"the reference moves by {mv:.3g}: an encoder freeze (a stalled encoder or a dropped "
                f"connection), too long or too near an end to repair; cut it out of the record")
        idx = np.concatenate([np.arange(lo, first), np.arange(last + 1, hi)])
        centre, scale = (first + last) / 2, (hi - lo) / 2
        coef = np.polyfit((idx - centre) / scale, np.asarray(y[idx], dtype=float), FREEZE_DEGREE)
        out[first:last + 1] = np.polyval(coef, (np.arange(first, last + 1) - centre) / scale)
        rows.append(record.first_row + first)
    big = int(np.argmax(a1 - a0))
    findings.append(Finding(
        "freeze", "y", tuple(rows), "repaired",
        f"{src}column 'y' stands still for {int(a1[big] - a0[big])} samples from row {rows[big]} while "
        f"the reference moves by {moved[big]:.3g}: an encoder freeze (not lost counts: y catches up "
        f"after it); {len(rows)} freeze{'s' if len(rows) > 1 else ''} repaired by a polynomial through "
        f"the neighbours: rows {_rows_text(rows)}", float(moved[big])))
    return out


def _drift(src: str, r: np.ndarray, y: np.ndarray, first_row: int, Ts: float, sigma: float, floor: float,
           findings: list[Finding]) -> None:
    """Drift of ``y`` in the rests at an experiment's start and end (its rows ``r``, ``y``)."""
    r = np.asarray(r)
    n = r.size
    tol = REST_RTOL * max(1.0, float(np.max(np.abs(r[:BLOCK]))))
    moving = np.flatnonzero(np.abs(r[:BLOCK] - r[0]) > tol)
    n0 = int(moving[0]) if moving.size else min(n, BLOCK)
    tail = np.asarray(r[max(0, n - BLOCK):])
    moved = np.flatnonzero(np.abs(tail - tail[-1]) > tol)
    n1 = tail.size - 1 - int(moved[-1]) if moved.size else tail.size

    def line(a, b):
        yy = np.asarray(y[a:b], dtype=float)
        k = np.arange(yy.size) - (yy.size - 1) / 2
        slope = float(k @ (yy - yy.mean()) / (k @ k))
        change = slope * (yy.size - 1)
        std = sigma * math.sqrt(12.0 / yy.size)
        return slope / Ts, change, std

    if n0 >= MIN_REST:
        rate, change, std = line(0, n0)
        if abs(change) > max(DRIFT_THRESHOLD * std, floor):
            rows = (first_row, first_row + n0 - 1)
            findings.append(Finding(
                "drift", "y", rows, "warned",
                f"{src}column 'y' drifts by {change:.3g} m ({rate:.3g} m/s) over rows "
                f"{rows[0]}-{rows[1]} while the reference rests there (the record should start at "
                f"rest): sensor drift or a loop that had not settled", rate))
            return
    if n1 >= MIN_REST and n1 < n:
        a = n - n1
        rate, change, std = line(a, n)
        away = np.sign(change) == np.sign(float(y[n - 1]) - float(r[n - 1]))
        if away and abs(change) > max(DRIFT_THRESHOLD * std, floor):
            rows = (first_row + a, first_row + n - 1)
            findings.append(Finding(
                "drift", "y", rows, "warned",
                f"{src}column 'y' drifts away from the resting reference by {change:.3g} m "
                f"({rate:.3g} m/s) over rows {rows[0]}-{rows[1]}: sensor drift?", rate))


# ----------------------------------------------------------------- screen


def screen(record: Record, *, purpose: str = "identify") -> tuple[Record, FaultReport]:
    """Find the faults of a loaded record; return the (repaired or split) record and a report.

    ``purpose`` is ``"identify"`` or ``"diagnose"`` (a measured record: all checks)
    or ``"reference"`` (only ``t``, ``r``, ``rho``: the time unit and constant
    columns). Refusals raise :class:`DataError` with one line. The returned record
    is ``record`` itself when nothing was changed; repaired columns are copies.
    """
    if purpose not in PURPOSES:
        raise DataError(f"unknown screening purpose {purpose!r}; choose from {', '.join(PURPOSES)}")
    if not isinstance(record, Record):
        raise DataError("screen needs a Record")
    findings: list[Finding] = []
    _check_time_unit(record)
    _constant(record, purpose, findings)
    if purpose == "reference" or record.u is None or record.y is None:
        return record, FaultReport(record.source, record.n, tuple(findings))
    src = _src(record)
    _check_units(record)
    _start_in_motion(record, findings)
    steps = {name: _quantum(getattr(record, name)) for name in ("u", "y")}
    _quantisation(record, findings, steps)
    unfrozen = _freezes(record, steps["y"], findings)

    n = record.n
    declared = record.experiment is not None
    limit = max(MIN_GLITCHES, math.ceil(GLITCH_FRACTION * n))
    columns = {"y": record.y if unfrozen is None else unfrozen, "u": record.u}
    repaired: dict[str, np.ndarray] = {} if unfrozen is None else {"y": unfrozen}
    glitches: dict[str, list[tuple[int, int, float]]] = {"y": [], "u": []}
    cuts: list[tuple[int, float, float]] = []   # (file row, jump, slope jump per sample)
    bounds = record.experiment_bounds()
    starts = np.array([s for _, s, _ in bounds])
    for name, col in columns.items():
        for ev in find_glitches_and_joins(col, bounds, joins=(name == "y"), q=steps[name]):
            row = ev.start
            if ev.kind == "glitch":
                glitches[name].append((row, ev.width, ev.size))
                if len(glitches[name]) <= limit:
                    if name not in repaired:
                        repaired[name] = np.array(col, dtype=float)
                    repaired[name][row:row + ev.width] = ev.fill
            elif name == "y":
                label = bounds[int(np.searchsorted(starts, row, side="right")) - 1][0]
                where = f"row {record.first_row + row}"
                what = f"jumps by {ev.size:.3g} m"
                if declared:
                    raise DataError(
                        f"{src}column 'y' {what} at {where}, inside experiment {label}: an "
                        f"encoder fault, or a boundary missing from the '{EXPERIMENT}' column"
                    )
                if not ev.at_rest_after:
                    raise DataError(
                        f"{src}column 'y' {what} at {where} while the axis moves: lost encoder "
                        f"counts or a cut in the record (a join of experiments would start at "
                        f"rest); cannot split there"
                    )
                cuts.append((row, ev.size, ev.slope_jump))
    for name in ("y", "u"):
        found = glitches[name]
        if not found:
            continue
        rows = [record.first_row + r for r, _, _ in found]
        if len(found) > limit:
            raise DataError(
                f"{src}column '{name}' has {len(found)} outliers (glitches) at rows "
                f"{_rows_text(rows)}: more than the {limit} that are repaired "
                f"({max(MIN_GLITCHES, GLITCH_FRACTION * n):.0f} = max({MIN_GLITCHES}, "
                f"{GLITCH_FRACTION:g} N)); the signal is unreliable"
            )
        big = max(found, key=lambda g: abs(g[2]))
        unit = "m" if name == "y" else "N"
        samples = sum(w for _, w, _ in found)
        findings.append(Finding(
            "glitch", name, tuple(rows), "repaired",
            f"{src}column '{name}': {len(found)} outlier{'s' if len(found) > 1 else ''} "
            f"({samples} sample{'s' if samples > 1 else ''}, largest {big[2]:.3g} {unit} at row "
            f"{record.first_row + big[0]}) replaced by a polynomial through the neighbours: rows "
            f"{_rows_text(rows)}", big[2]))
    out = record
    if repaired:
        out = out.replace(**repaired)
    if cuts:
        rows = [record.first_row + c for c, _, _ in cuts]
        experiment = np.zeros(n, dtype=np.int64)
        for c, _, _ in cuts:
            experiment[c:] += 1
        big = max(cuts, key=lambda c: abs(c[1]))
        findings.append(Finding(
            "join", "y", tuple(rows), "split",
            f"{src}column 'y' jumps at {len(cuts)} row{'s' if len(cuts) > 1 else ''} where the "
            f"axis then rests (largest {big[1]:.3g} m at row {record.first_row + big[0]}): joined "
            f"experiments without an '{EXPERIMENT}' column, split into {len(cuts) + 1} at rows "
            f"{_rows_text(rows)}", big[1]))
        out = out.replace(experiment=experiment)
    sigma = _noise(out.y)
    floor = REL_FLOOR * _range(out.y)
    Ts = out.Ts
    for _, start, stop in out.experiment_bounds():
        _drift(src, out.r[start:stop], out.y[start:stop], out.first_row + start, Ts, sigma, floor, findings)
    return out, FaultReport(record.source, n, tuple(findings))
