"""Faults that real test rigs put into records: found, named, and repaired, split or refused.

:func:`screen` looks at a loaded :class:`~lpvff.dataio.Record` (which already
passed the file checks of :mod:`lpvff.dataio`) and decides per fault class what
a careful engineer would do:

``time_unit`` (refused)
    a sample time of :data:`SLOW_TS` or more is not a motion record's: the
    likely cause, t written in milliseconds (or microseconds, or as a sample
    index), is named.
``constant`` (refused / warned)
    a constant ``y`` (no motion: encoder not connected) or ``u`` is refused, a
    constant ``r`` or ``rho`` dimension warned about.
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
    small force terms such as the snap term's). (:mod:`lpvff.dataio` no longer mistakes the flat top of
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

from lpvff.dataio import BLOCK, EXPERIMENT, Record, quantisation_step
from lpvff.errors import DataError

__all__ = ["Finding", "FaultReport", "screen", "find_glitches_and_joins", "FAULTS", "ACTIONS",
           "PURPOSES", "SLOW_TS", "THRESHOLD"]

FAULTS = ("time_unit", "constant", "glitch", "join", "quantisation", "drift")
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
#: Screening gives up (refuses) beyond this many flagged places (or N / 100).
MAX_CLUSTERS = 10000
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
#: Fewest resting samples at an experiment's start or end for the drift check.
MIN_REST = 20
#: A drift is reported when the line through the rest moves by more than this many
#: of its standard deviations.
DRIFT_THRESHOLD = 8.0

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
    lo = min(float(np.min(x[a:a + BLOCK])) for a in range(0, x.size, BLOCK))
    hi = max(float(np.max(x[a:a + BLOCK])) for a in range(0, x.size, BLOCK))
    return hi - lo


def _noise(x: np.ndarray) -> float:
    """White-noise std of ``x`` from the MAD of its 4th differences (first block)."""
    s = np.asarray(x[:BLOCK], dtype=float)
    if s.size < 14:
        return 0.0
    d = np.diff(s, 4)
    return float(1.482602218505602 * np.median(np.abs(d - np.median(d))) / math.sqrt(70.0))


# ------------------------------------------------------- glitches and joins


@dataclass(frozen=True)
class _Event:
    kind: str          # "glitch" or "join"
    start: int         # glitch: first sample; join: first sample after the cut (local row)
    width: int         # glitch width (0 for a join)
    size: float        # largest outlier deviation, or the jump in value at the cut
    slope_jump: float  # join only: jump of the slope [unit per sample]
    sigma: float
    fill: np.ndarray | None = None  # glitch: the neighbours' polynomial at its samples
    at_rest_after: bool = False


def _local_scale(e_abs: np.ndarray, half: int) -> np.ndarray:
    """Mean of ``e_abs`` over +-half samples around each, without the centre +-3 samples."""
    n = e_abs.size
    c = np.concatenate([[0.0], np.cumsum(e_abs)])
    k = np.arange(n)
    lo, hi = np.maximum(k - half, 0), np.minimum(k + half + 1, n)
    ilo, ihi = np.maximum(k - 3, 0), np.minimum(k + 4, n)
    total = (c[hi] - c[lo]) - (c[ihi] - c[ilo])
    count = (hi - lo) - (ihi - ilo)
    return total / np.maximum(count, 1)


def _candidate_clusters(x: np.ndarray, floor: float,
                        cap: int) -> tuple[list[tuple[int, int, float, int]], bool]:
    """``[(first, last, sigma_x, peak), ...]`` clusters of flagged rows, block-wise.

    The flag is True when more than ``cap`` clusters were found (the scan stops there).
    """
    n = x.size
    pad = HALF_WINDOW + 4
    flagged: list[tuple[int, float, float]] = []
    for lo in range(0, n, BLOCK):
        hi = min(n, lo + BLOCK)
        a, b = max(0, lo - pad), min(n, hi + pad)
        seg = np.asarray(x[a:b], dtype=float)
        if seg.size < 5:
            continue
        e = np.zeros(seg.size)
        e[2:-2] = (seg[:-4] - 4 * seg[1:-3] + 6 * seg[2:-2] - 4 * seg[3:-1] + seg[4:]) / 6
        ea = np.abs(e)
        mad = 1.482602218505602 * float(np.median(ea[2:-2]))
        scale = np.maximum(_MEAN_ABS * _local_scale(ea, HALF_WINDOW), max(mad, floor))
        core = slice(lo - a, hi - a)
        idx = np.flatnonzero(ea[core] > CANDIDATE_THRESHOLD * scale[core])
        ratio = ea[core][idx] / scale[core][idx]
        for i, q in zip(idx, ratio):
            flagged.append((lo + int(i), float(scale[core][i]) / _E_STD, float(q)))
        if len(flagged) > cap and len(_cluster(flagged)) > cap:
            return _cluster(flagged), True
    return _cluster(flagged), False


def _cluster(flagged: list[tuple[int, float, float]]) -> list[tuple[int, int, float, int]]:
    """``(first, last, sigma, peak)`` per group of flagged rows at most 4 apart."""
    out: list[list] = []
    for i, s, q in flagged:
        if out and i - out[-1][1] <= 4:
            out[-1][1] = i
            out[-1][2] = min(out[-1][2], s)
            if q > out[-1][4]:
                out[-1][3], out[-1][4] = i, q
        else:
            out.append([i, i, s, i, q])
    return [tuple(c[:4]) for c in out]


def _fit(idx: np.ndarray, val: np.ndarray, centre: float, degree: int):
    x = (idx - centre) / max(1.0, float(np.ptp(idx)) / 2)
    V = np.vander(x, degree + 1)
    coef, *_ = np.linalg.lstsq(V, val, rcond=None)
    res = val - V @ coef
    scale = max(1.0, float(np.ptp(idx)) / 2)
    return coef, float(res @ res), (lambda j: np.vander((np.asarray(j, float) - centre) / scale,
                                                       degree + 1) @ coef)


def _classify(x: np.ndarray, first: int, last: int, sigma: float,
              peak: int | None = None) -> _Event | None:
    """The local model that explains a flagged cluster best: nothing, an outlier, or a cut.

    Candidates are compared by chi^2 + p log n with the local noise ``sigma``. The
    best fault model (outlier or cut) is accepted when it beats the best smooth model
    (one polynomial, or a position-continuous spline with a knot) by THRESHOLD^2 with the noise
    taken as the larger of ``sigma`` and the fault model's own residual (an F-test: a
    transient that no model here describes is not called a fault).
    """
    n = x.size
    a = max(0, first - 2 - FIT_MARGIN)
    b = min(n, last + 3 + FIT_MARGIN)
    idx = np.arange(a, b)
    val = np.asarray(x[a:b], dtype=float)
    m = idx.size
    if m < 2 * FIT_MARGIN:
        return None
    centre = (first + last) / 2
    s2 = sigma**2
    logn = math.log(m)
    p0 = FIT_DEGREE + 1
    _, rss0, _ = _fit(idx, val, centre, FIT_DEGREE)
    smooth = (rss0 / s2 + p0 * logn, rss0, p0)
    # the alternatives without a fault: a sharp change of the force (a kink of the velocity,
    # a step of the acceleration) at a knot, the position staying continuous
    scale = max(1.0, float(np.ptp(idx)) / 2)
    xs = (idx - centre) / scale
    V = np.vander(xs, p0)
    peak = (first + last) // 2 if peak is None else peak
    for j in range(max(a + 3, peak - 2), min(b - 3, peak + 3) + 1):
        knot = np.maximum(xs - (j - 0.5 - centre) / scale, 0.0)
        D = np.column_stack([V, knot, knot**2])
        coef, *_ = np.linalg.lstsq(D, val, rcond=None)
        res = val - D @ coef
        rss = float(res @ res)
        crit = rss / s2 + (p0 + 2) * logn
        if crit < smooth[0]:
            smooth = (crit, rss, p0 + 2)
    fault = None   # (crit, rss, p, kind, info)
    # outliers: the polynomial fitted without rows S, from the full fit's hat matrix
    H = V @ np.linalg.pinv(V)
    res = val - H @ val
    rss_full = float(res @ res)
    lo_s, hi_s = max(a + 2, peak - 3) - a, min(b - 3, peak + 1) - a
    for s0 in range(lo_s, hi_s + 1):
        for w in range(1, MAX_GLITCH_WIDTH + 1):
            if s0 + w > m - 2:
                break
            S = slice(s0, s0 + w)
            d = np.linalg.solve(np.eye(w) - H[S, S], res[S])   # y_S minus the prediction
            rss = rss_full - float(res[S] @ d)
            crit = rss / s2 + (p0 + w) * logn
            if fault is None or crit < fault[0]:
                fault = (crit, rss, p0 + w, "glitch", (a + s0, w, val[S] - d))
    for j in range(max(a + FIT_MARGIN, peak - 1), min(b - FIT_MARGIN, peak + 2) + 1):
        left, right = idx < j, idx >= j
        _, rl, fl = _fit(idx[left], val[left], j - 0.5, FIT_DEGREE)
        _, rr, fr = _fit(idx[right], val[right], j - 0.5, FIT_DEGREE)
        crit = (rl + rr) / s2 + 2 * p0 * logn
        if fault is None or crit < fault[0]:
            fault = (crit, rl + rr, 2 * p0, "join", (j, fl, fr))
    if fault is None or fault[0] >= smooth[0]:
        return None
    _, rss_f, p_f, kind, info = fault
    sig = max(sigma, math.sqrt(rss_f / max(1, m - p_f)))
    gain = (smooth[1] - rss_f) / sig**2 - (p_f - smooth[2]) * logn
    if gain < THRESHOLD**2:
        return None
    if kind == "glitch":
        s0, w, fill = info
        dev = np.asarray(x[s0:s0 + w], dtype=float) - fill
        # samples at the ends of the glitch that the polynomial explains are not part of it
        tol = 5 * sig
        while w > 1 and abs(dev[0]) < tol:
            s0, w, fill, dev = s0 + 1, w - 1, fill[1:], dev[1:]
        while w > 1 and abs(dev[-1]) < tol:
            w, fill, dev = w - 1, fill[:-1], dev[:-1]
        if np.max(np.abs(dev)) < THRESHOLD / 2 * sig:
            return None
        k = int(np.argmax(np.abs(dev)))
        return _Event("glitch", s0, w, float(dev[k]), 0.0, sig, fill)
    j, fl, fr = info
    jump = float(fr([j - 0.5])[0] - fl([j - 0.5])[0])
    slope_jump = float((fr([j]) - fr([j - 1]))[0] - (fl([j]) - fl([j - 1]))[0])
    # a jump no larger than the change of the velocity from sample to sample cannot be told
    # from a sharp change of the force at this sample rate
    cut = j - a
    motion = max(float(np.max(np.abs(np.diff(val[:cut], 2)))), float(np.max(np.abs(np.diff(val[cut:], 2)))))
    if abs(jump) < max(THRESHOLD / 2 * sig, JUMP_MOTION_FACTOR * motion):
        return None
    after = np.asarray(x[j:min(n, j + FIT_MARGIN + 1)], dtype=float)
    at_rest = float(np.ptp(after)) <= 8 * sig
    return _Event("join", j, 0, jump, slope_jump, sig, None, at_rest)


def find_glitches_and_joins(x: np.ndarray, *, cap: int | None = None) -> tuple[list[_Event], bool]:
    """Outliers and cuts in one column (local rows); True when more than ``cap`` rows were flagged."""
    n = x.size
    floor = REL_FLOOR * _range(x) if n else 0.0
    q = quantisation_step(x) if n else None
    if q is not None:
        floor = max(floor, q)  # a quantised signal's rounding is not an outlier
    cap = cap if cap is not None else max(MAX_CLUSTERS, n // 100)
    clusters, capped = _candidate_clusters(x, floor, cap)
    events = []
    for first, last, sigma, peak in clusters:
        ev = _classify(x, first, last, max(sigma, floor), peak)
        if ev is not None and (abs(ev.size) > floor or ev.kind == "join"):
            events.append(ev)
    return events, capped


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
        if d1 > 0 and d2 < 0.1 * d1:
            smooth = f"; y moves smoothly from sample to sample, as a densely sampled motion does"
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
    src = _src(record)
    first = record.first_row
    for name in ("y", "u"):
        col = getattr(record, name)
        if col is None or purpose == "reference":
            continue
        if _range(col) == 0:
            what = "no motion (is the encoder connected?)" if name == "y" else "no excitation"
            raise DataError(f"{src}column '{name}' is constant ({float(col[0]):.6g}) over rows "
                            f"{first}-{first + record.n - 1}; the record has {what}")
    cols = [("r", record.r)] + list(zip(record.rho_names,
                                        [record.rho] if record.rho.ndim == 1 else record.rho.T))
    for name, col in cols:
        if _range(col) == 0:
            findings.append(Finding("constant", name, (), "warned",
                                    f"{src}column '{name}' is constant ({float(col[0]):.6g})"))


def _quantisation(record: Record, findings: list[Finding]) -> None:
    src = _src(record)
    for name, unit in (("u", "N"), ("y", "m")):
        col = getattr(record, name)
        if col is None:
            continue
        q = quantisation_step(col)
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
                + ("; force terms no larger than that (the snap term?) may not be identifiable"
                   if coarse else "; its flat peaks are not taken for saturation"), q))
        else:
            findings.append(Finding(
                "quantisation", "y", (), "noted",
                f"{src}column 'y' is quantised to a step of {q:.3g} m (the encoder's resolution; "
                f"rounding noise {rms:.2g} m rms)", q))


def _drift(sub: Record, sigma: float, floor: float, findings: list[Finding]) -> None:
    src = _src(sub)
    r = np.asarray(sub.r)
    n = sub.n
    tol = 1e-12 * max(1.0, float(np.max(np.abs(r[:BLOCK]))))
    moving = np.flatnonzero(np.abs(r[:BLOCK] - r[0]) > tol)
    n0 = int(moving[0]) if moving.size else min(n, BLOCK)
    tail = np.asarray(r[max(0, n - BLOCK):])
    moved = np.flatnonzero(np.abs(tail - tail[-1]) > tol)
    n1 = tail.size - 1 - int(moved[-1]) if moved.size else tail.size
    Ts = sub.Ts

    def line(a, b):
        y = np.asarray(sub.y[a:b], dtype=float)
        k = np.arange(y.size) - (y.size - 1) / 2
        slope = float(k @ (y - y.mean()) / (k @ k))
        change = slope * (y.size - 1)
        std = sigma * math.sqrt(12.0 / y.size)
        return slope / Ts, change, std

    if n0 >= MIN_REST:
        rate, change, std = line(0, n0)
        if abs(change) > max(DRIFT_THRESHOLD * std, floor):
            rows = (sub.first_row, sub.first_row + n0 - 1)
            findings.append(Finding(
                "drift", "y", rows, "warned",
                f"{src}column 'y' drifts by {change:.3g} m ({rate:.3g} m/s) over rows "
                f"{rows[0]}-{rows[1]} while the reference rests there (the record should start at "
                f"rest): sensor drift or a loop that had not settled", rate))
            return
    if n1 >= MIN_REST and n1 < n:
        a = n - n1
        rate, change, std = line(a, n)
        away = np.sign(change) == np.sign(float(sub.y[n - 1]) - float(r[n - 1]))
        if away and abs(change) > max(DRIFT_THRESHOLD * std, floor):
            rows = (sub.first_row + a, sub.first_row + n - 1)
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
    _quantisation(record, findings)

    n = record.n
    declared = record.experiment is not None
    limit = max(MIN_GLITCHES, math.ceil(GLITCH_FRACTION * n))
    columns = {"y": record.y, "u": record.u}
    repaired: dict[str, np.ndarray] = {}
    glitches: dict[str, list[tuple[int, int, float]]] = {"y": [], "u": []}
    cuts: list[tuple[int, float, float]] = []   # (file row, jump, slope jump per sample)
    for label, start, stop in record.experiment_bounds():
        for name, col in columns.items():
            events, capped = find_glitches_and_joins(col[start:stop])
            if capped:
                raise DataError(
                    f"{src}column '{name}' is not smooth from sample to sample: more than "
                    f"{max(MAX_CLUSTERS, (stop - start) // 100)} places from row "
                    f"{record.first_row + start} on stand out "
                    f"as outliers or jumps; the record is too noisy or broken to screen"
                )
            for ev in events:
                row = start + ev.start
                if ev.kind == "glitch":
                    glitches[name].append((row, ev.width, ev.size))
                    if len(glitches[name]) <= limit:
                        if name not in repaired:
                            repaired[name] = np.array(col, dtype=float)
                        repaired[name][row:row + ev.width] = ev.fill
                elif name == "y":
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
    for sub in out.experiments():
        _drift(sub, sigma, floor, findings)
    return out, FaultReport(record.source, n, tuple(findings))
