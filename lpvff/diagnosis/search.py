"""Closing the loop on measured data: find what a feedforward model lacks, add it, fit again.

:func:`diagnose` is the one search.  It starts from a model spec (default: the paper's,
:meth:`lpvff.model.spec.ModelSpec.paper`) and tries every candidate effect as spec *terms*, each fit made
by :func:`lpvff.identification.identify.identify` -- the model layer's regressors, the identification's
preprocessing (its low-pass and decimation, per experiment), the one
:class:`~lpvff.gp.estimator.KernelEstimator` -- and each scored by that estimator's log marginal
likelihood (the evidence) on the same fitted samples:

=========================  =================================================================
effect                     term(s) added
=========================  =================================================================
``coulomb_friction``       ``coulomb`` (sign of the velocity), constant
``force_offset``           ``offset``, constant
``asymmetric_friction``    ``viscous_positive`` and ``coulomb_positive``, constant
``cogging``                ``cogging`` at a period from the residual's lines against position,
                           refined by least squares on the residual
``delay``                  the spec's top-level ``delay`` (regressors at ``t + delay``)
``pose_force``             ``offset`` with ``"where": "force"`` and an SE kernel over the position
                           (``"over": "y"``) or over the file's rho: a force of the pose,
                           learned inside the integral
``disturbance``            ``sinusoid`` at a frequency from the residual's spectrum in time,
                           ``"role": "nuisance"``: fitted, not in the feedforward
=========================  =================================================================

Every fit of the search holds the noise model fixed (white error on the increments of w, i.e. on
the force, unless the spec declares ``noise``) and fits every sample of the processing (no stick
rows dropped), so that the evidences are of the same data.  A candidate is added when

1. its evidence gain minus the search penalty ``log(trials)`` exceeds :data:`THRESHOLD` nats (for a
   term that does nothing, twice the gain is about chi-square with as many degrees of freedom as
   parameters added: ``P(gain > 10)`` is of order ``e^-10``);
2. held-out (blocked) validation agrees: with the tuned hyperparameters, the posterior mean fitted on
   four of :data:`CV_FOLDS` contiguous blocks predicts the fifth clearly better than without the
   candidate (held-out residual energy at most :data:`CV_MAX_RATIO` of that without it,
   :meth:`KernelEstimator.held_out_sse`; on a noise-free record the residual is a numerical remainder
   that any candidate lowers a little, with a large evidence gain);
3. the model's force on the measured motion fits the record better, by at least
   :data:`MIN_IMPROVEMENT` of its error.

The best candidate that passes is added and the search repeats.  The reported model is the found
spec fitted as ``identify`` fits it (a friction term then leaves the stick phase out).

Errors (``rms``, ``relative_error``) are of the inverse model, by the EMPS benchmark's recipe: the
model's force on the measured motion (the position low-passed at :data:`MOTION_BAND` of the sampling
frequency) and the recorded force both low-passed at :data:`ERROR_BAND` (40 Hz at 1 kHz: the
Chebyshev filter of decimating to 100 Hz), edges dropped (:func:`force_residual`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lpvff import signals
from lpvff.data.io import Record, refuse_constant
from lpvff.errors import LpvffError
from lpvff.gp.threads import limits_blas
from lpvff.identification.identify import Identification, identify
from lpvff.model.spec import FeedforwardModel, ModelSpec, Reference, Term, force_columns

__all__ = ["diagnose", "Diagnosis", "EFFECTS", "THRESHOLD", "PUBLISHED_EMPS",
           "force_residual", "model_error"]

#: Evidence threshold [nats] after the search penalty.
THRESHOLD = 10.0
#: The candidate effects.
EFFECTS = ("coulomb_friction", "force_offset", "asymmetric_friction", "cogging", "delay", "pose_force",
           "disturbance")
#: Blocked cross-validation: folds, and the largest held-out residual ratio (with / without) accepted.
#: Measured on the data of the book: at 1.0 the robot's base axis gets a force over its own angle that
#: raises the error on the unseen run from 7.6 % to 10.7 %; at 0.5 EMPS, from the published symmetric
#: model, rejects the asymmetric friction (ratio 0.59) that lowers the error on its validation record.
CV_FOLDS = 5
CV_MAX_RATIO = 0.8
#: The least relative fall of the force error on the record that a candidate must bring (on a
#: noise-free record the evidence backs terms of 1e-7 N that change the error in its fifth digit).
MIN_IMPROVEMENT = 0.01
#: Band of the error metrics, as a fraction of the sampling frequency.
ERROR_BAND = 0.04
#: Band of the motion the model's force is computed from (the EMPS recipe's 100 Hz at 1 kHz).
MOTION_BAND = 0.1
#: Lines of the residual tried per step (cogging: against position; disturbance: against time).
LINES = 3
#: Cogging lines are looked for up to the wavenumber whose line lies in the error band at this quantile
#: of the moving speeds (at the median, a 5 mm period at 0.5 m/s sampled at 1 kHz is out of reach).
COGGING_SPEED_QUANTILE = 0.1
#: Delays tried, in samples (up to 20: 10 ms at 0.5 ms sampling; the old search went to 25 ms).
DELAY_SAMPLES = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 16.0, 20.0)
#: Points of the least-squares refinement of a period or a frequency around a line.
REFINE_POINTS = 81
#: The published EMPS reference models (Janot, Gautier, Brunot 2019).
PUBLISHED_EMPS = {
    "symmetric": {"M": 95.1089, "Fv": 203.5034, "Fc": 20.3935, "offset": -3.1648,
                  "relative_error_estimation": 0.0408, "relative_error_validation": 0.0598},
    "asymmetric": {"M": 95.1540, "Fv+": 166.7061, "Fc+": 20.1440, "Fv-": 240.4236, "Fc-": 20.6277,
                   "relative_error_estimation": 0.0311},
}


# --------------------------------------------------------------------------- errors
def _parts(record: Record) -> list:
    return record.experiments() if record.experiment is not None else [record]


def force_residual(model: FeedforwardModel, record: Record) -> dict:
    """The inverse model's residual: ``u`` minus the model's force on the measured motion (and minus its
    fitted nuisance terms, e.g. a disturbance at a fixed frequency), one experiment at a time.

    The EMPS benchmark's recipe (*parallel filtering*): the motion is the position low-passed at
    :data:`MOTION_BAND` of the sampling frequency, the model's force is computed from it at the full
    rate, and then the force and ``u`` go through the same low-pass at :data:`ERROR_BAND` (the
    Chebyshev filter of ``decimate``, :func:`lpvff.signals.lowpass`), so that a
    force that jumps (a sign of the velocity) is compared in the band where ``u`` is.  Edges dropped.

    Returns arrays ``t, y, v, rho, u, residual`` on the rows kept (``y`` the low-passed position, ``v``
    its velocity, ``u`` the low-passed force).
    """
    out = {k: [] for k in ("t", "y", "v", "rho", "u", "residual")}
    for part in _parts(record):
        t = np.asarray(part.t, float)
        Ts = signals.sample_time(t)
        cutoff = ERROR_BAND / Ts
        y = signals.lowpass(t, np.asarray(part.y, float), MOTION_BAND / Ts)
        ref = Reference.from_samples(t, y, part.rho)
        force = model.force(ref)["u_ff"] + _nuisance_force(model, t)
        u = signals.lowpass(t, np.asarray(part.u, float), cutoff, order=8, design="cheby1")
        res = u - signals.lowpass(t, force, cutoff, order=8, design="cheby1")
        trim = min(int(np.ceil(2 / (cutoff * Ts))), t.size // 4)
        keep = slice(trim, t.size - trim)
        for k, v in (("t", t), ("y", y), ("v", ref.R[1]), ("rho", np.asarray(part.rho, float)), ("u", u),
                     ("residual", res)):
            out[k].append(v[keep])
    return {k: np.concatenate(v) for k, v in out.items()}


def _nuisance_force(model: FeedforwardModel, t) -> np.ndarray:
    """The fitted force of the nuisance terms at the times ``t`` (the feedforward leaves it out)."""
    out = np.zeros(np.size(t))
    for term in model.spec.terms:
        if term.nuisance:
            for c, f in zip(term.columns, force_columns(term, np.zeros(np.size(t)), np.zeros(np.size(t)), t)):
                out += float(model.parameters[c](np.zeros((1, model.parameters[c].dim)))[0]) * f
    return out


def model_error(model: FeedforwardModel, record: Record) -> dict:
    """``rms`` [N] and ``relative_error`` ``||res|| / ||u||`` of :func:`force_residual`."""
    r = force_residual(model, record)
    return {"rms": float(np.sqrt(np.mean(r["residual"] ** 2))),
            "relative_error": float(np.linalg.norm(r["residual"]) / max(np.linalg.norm(r["u"]), 1e-300))}


# ----------------------------------------------------------------------- lines
def _sin_cos_sse(x, res, k):
    """Residual energy of ``res`` after a least-squares fit of sin, cos(2 pi k x) for each wavenumber k.

    All wavenumbers at once, by the 2 x 2 normal equations of each pair (a pair over more than a
    period is close to orthogonal: the system is well conditioned)."""
    x, res, k = (np.asarray(a, float) for a in (x, res, np.atleast_1d(k)))
    out = np.empty(k.size)
    step = max(1, SIN_COS_CHUNK // max(x.size, 1))          # wavenumbers per chunk: bounded memory
    for i in range(0, k.size, step):
        phase = 2 * np.pi * np.outer(k[i:i + step], x)
        S, C = np.sin(phase), np.cos(phase)
        ss, cc, sc = np.einsum("ij,ij->i", S, S), np.einsum("ij,ij->i", C, C), np.einsum("ij,ij->i", S, C)
        sr, cr = S @ res, C @ res
        det = ss * cc - sc**2
        out[i:i + step] = (cc * sr**2 - 2 * sc * sr * cr + ss * cr**2) / np.where(det > 0, det, np.inf)
    return float(res @ res) - out


SIN_COS_CHUNK = 2_000_000
"""Samples times wavenumbers evaluated at once by :func:`_sin_cos_sse` (about 16 MB per array)."""


def _lines(x, res, k_min: float, k_max: float, count: int = LINES) -> list:
    """The ``count`` strongest wavenumbers of ``res`` as a function of ``x`` (binned means, zero-padded
    FFT) in ``(k_min, k_max)``, each refined by least squares on the samples (:data:`REFINE_POINTS`
    within a quarter of the line's width)."""
    x = np.asarray(x, float)
    lo, hi = float(x.min()), float(x.max())
    span = max(hi - lo, 1e-300)
    nb = 4096
    bins = np.clip(((x - lo) / span * nb).astype(int), 0, nb - 1)
    counts = np.bincount(bins, minlength=nb)
    prof = np.where(counts > 0, np.bincount(bins, weights=res, minlength=nb) / np.maximum(counts, 1), 0.0)
    pad = 8
    power = np.abs(np.fft.rfft(prof - prof[counts > 0].mean() * (counts > 0), pad * nb)) ** 2
    k = np.arange(power.size) / (pad * span)
    power[(k <= k_min) | (k >= k_max)] = 0.0
    found = []
    for i in np.argsort(power)[::-1]:
        if power[i] <= 0 or len(found) >= count:
            break
        if any(abs(k[i] - f) < 1.0 / span for f in found):          # a side lobe of a line already found
            continue
        found.append(float(k[i]))
    refined = []
    for f in found:
        grid = f + np.linspace(-0.5, 0.5, REFINE_POINTS) / span
        grid = grid[grid > 0]
        refined.append(float(grid[int(np.argmin(_sin_cos_sse(x, res, grid)))]))
    return refined


# ----------------------------------------------------------------------- result
@dataclass(frozen=True)
class Diagnosis:
    """Outcome of :func:`diagnose`: the start and the found model (each an
    :class:`~lpvff.identification.identify.Identification`), the steps, errors before and after, and every
    candidate tried with its score."""

    baseline: Identification
    final: Identification
    steps: tuple
    before: dict
    after: dict
    validation: dict | None
    candidates: tuple
    noise_model: str
    record: Record = field(repr=False, compare=False, default=None)
    validation_record: Record | None = field(repr=False, compare=False, default=None)

    @property
    def effects(self) -> list:
        return [s["effect"] for s in self.steps]

    def model(self) -> FeedforwardModel:
        return self.final.model

    def spec(self) -> dict:
        return self.final.spec.to_dict()

    def parameters(self) -> dict:
        """The found model's constant parameters by term name (a list for a two-column term)."""
        ident = self.final
        out = {}
        for t in ident.spec.terms:
            if t.kernel != "constant":
                continue
            vals = [float(ident.theta(c, ident.rho[:1])[0]) for c in t.columns]
            out[t.name] = vals[0] if len(vals) == 1 else vals
        return out

    def summary(self, rejected: int = 5) -> str:
        """The diagnosis as text, as a statsmodels result prints itself: the start, each added effect
        with its evidence gain, search penalty, held-out ratio, error and parameters, the errors before
        and after (and on the validation record), and the ``rejected`` strongest rejected candidates
        with the reason."""
        src = getattr(self.record, "source", None) or "record"
        lines = [f"Diagnosis of {src}",
                 f"  start: {', '.join(t.name for t in self.baseline.spec.terms)} "
                 f"(integrations {self.baseline.spec.integrations}, noise on {self.noise_model})",
                 f"  added: {', '.join(self.effects) if self.effects else 'none'}"]
        if self.steps:
            lines.append(f"  {'effect':20s} {'gain':>9s} {'penalty':>8s} {'held-out':>9s} {'rel. error':>10s}  "
                         "parameters")
            for st in self.steps:
                par = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                for k, v in st["parameters"].items())
                lines.append(f"  {st['effect']:20s} {st['evidence']:9.4g} {st['search_penalty']:8.3g} "
                             f"{st['cv_ratio']:9.3g} {st['relative_error']:10.4g}  {par}")
        rows = [("record", self.before, self.after)]
        if self.validation is not None:
            v = self.validation
            rows.append(("validation", {"rms": v["rms_before"], "relative_error": v["relative_error_before"]},
                         {"rms": v["rms_after"], "relative_error": v["relative_error_after"]}))
        lines.append(f"  {'':12s} {'rel. error before':>17s} {'after':>9s} {'rms before':>11s} {'after':>9s}")
        for name, b, a in rows:
            lines.append(f"  {name:12s} {b['relative_error']:17.4g} {a['relative_error']:9.4g} {b['rms']:11.4g} "
                         f"{a['rms']:9.4g}")
        out = sorted((c for c in self.candidates if "rejected" in c and "gain" in c),
                     key=lambda c: c["gain"], reverse=True)[:rejected]
        if out:
            lines.append("  rejected:")
            lines += [f"    {c['effect']} (gain {c['gain']:.4g}): {c['rejected']}" for c in out]
        lines.append(f"  evidence threshold {THRESHOLD:g} nats after the search penalty; held-out ratio at most "
                     f"{CV_MAX_RATIO:g} ({CV_FOLDS} blocks); the error must fall by {MIN_IMPROVEMENT:.0%}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        base = self.baseline
        out = {"effect": self.effects[0] if self.effects else "none", "effects": list(self.effects),
               "steps": [dict(s) for s in self.steps],
               "rms_before": self.before["rms"], "rms_after": self.after["rms"],
               "relative_error_before": self.before["relative_error"],
               "relative_error_after": self.after["relative_error"],
               "baseline_terms": [t.name for t in base.spec.terms],
               "baseline_parameters": {c: float(base.theta(c, base.rho[:1])[0])
                                       for t in base.spec.terms if t.kernel == "constant" for c in t.columns},
               "settings": {"threshold_nats": THRESHOLD, "noise_model": self.noise_model,
                            "cv_folds": CV_FOLDS, "cv_max_ratio": CV_MAX_RATIO, "error_band": ERROR_BAND,
                            "evidence": "log marginal likelihood of the one KernelEstimator (identify)"},
               "candidates": [dict(c) for c in self.candidates],
               "model": self.model().to_dict(),
               "model_parameters": self.parameters()}
        if self.validation is not None:
            out["validation"] = dict(self.validation)
        return out

    def feedforward(self, reference: Record):
        """``(t, u_ff_before, u_ff_after)`` for a reference record (t, r, rho)."""
        ref = Reference.from_samples(reference.t, reference.r, reference.rho)
        return ref.t, self.baseline.model.force(ref)["u_ff"], self.final.model.force(ref)["u_ff"]

    def simulation_feedforwards(self):
        """(before, after) feedforwards with ``force(R, P)`` for :func:`lpvff.systems.simulation.simulate`."""
        return (self.baseline.model.for_simulation("dynamic", name="baseline", origin=0.0),
                self.final.model.for_simulation("dynamic", name="diagnosed", origin=0.0))

    def residuals(self, record: Record | None = None) -> dict:
        """:func:`force_residual` of the start and of the found model on ``record`` (default: the one
        diagnosed): ``t, y, v, rho, u, before, after``."""
        record = self.record if record is None else record
        b = force_residual(self.baseline.model, record)
        a = force_residual(self.final.model, record)
        return {**{k: b[k] for k in ("t", "y", "v", "rho", "u")}, "before": b["residual"], "after": a["residual"]}

    def plot(self):
        """Figure: the residual before and after against time, position, velocity and rho."""
        from matplotlib.figure import Figure

        r = self.residuals()
        fig = Figure(figsize=(10, 6.5))
        ax = fig.subplots(2, 2)
        after = "with " + (", ".join(self.effects) if self.effects else "no added effect")
        rho = r["rho"] if r["rho"].ndim == 1 else r["rho"][:, 0]
        for a, x, label in ((ax[0, 0], r["t"], "time [s]"), (ax[0, 1], r["y"], "position y"),
                            (ax[1, 0], r["v"], "velocity dy/dt"), (ax[1, 1], rho, "rho" if r["rho"].ndim == 1
                                                                   else "rho_1")):
            style = dict(lw=0.6) if a is ax[0, 0] else dict(ls="", marker=".", ms=1.5)
            a.plot(x, r["before"], label="start", **style)
            a.plot(x, r["after"], label=after, **style)
            a.set(xlabel=label, ylabel="force residual")
        ax[0, 0].legend(fontsize=7)
        fig.tight_layout()
        return fig


# ----------------------------------------------------------------------- search
def _has(spec: ModelSpec, regressor: str, **kw) -> bool:
    return any(t.regressor == regressor and all(getattr(t, k) == v for k, v in kw.items()) for t in spec.terms)


def _free(spec: ModelSpec, name: str) -> str:
    names = {t.name for t in spec.terms}
    out, k = name, 2
    while out in names:
        out, k = f"{name}_{k}", k + 1
    return out


def _candidates(spec: ModelSpec, ident: Identification, record: Record, effects) -> list:
    """``(effect, spec, searched parameters, trials of the search)`` of every candidate on ``spec``."""
    out = []
    if "coulomb_friction" in effects and not _has(spec, "coulomb"):
        out.append(("coulomb_friction", spec.with_terms(Term(_free(spec, "coulomb"), "coulomb")), {}, 1))
    if "force_offset" in effects and not _has(spec, "offset"):
        out.append(("force_offset", spec.with_terms(Term(_free(spec, "offset"), "offset")), {}, 1))
    if "asymmetric_friction" in effects and not _has(spec, "viscous_positive"):
        out.append(("asymmetric_friction", spec.with_terms(
            Term(_free(spec, "velocity_positive"), "viscous_positive"),
            Term(_free(spec, "coulomb_positive"), "coulomb_positive")), {}, 1))
    if "pose_force" in effects and not _has(spec, "offset", where="force"):
        trials = [("y", spec.with_terms(Term(_free(spec, "pose_force"), "offset", "se", where="force", over="y")))]
        rho = np.asarray(record.rho, float)
        if rho.ndim > 1 or np.ptp(rho - record.y) > 1e-3 * max(np.ptp(record.y), 1e-300):
            trials.append(("rho", spec.with_terms(Term(_free(spec, "pose_force"), "offset", "se", where="force"))))
        out += [("pose_force", s, {"over": over}, len(trials)) for over, s in trials]
    if "delay" in effects and not spec.delay:
        Ts = signals.sample_time(record.t[:min(record.n, 1000)])
        out += [("delay", ModelSpec(spec.terms, spec.integrations, float(k * Ts), spec.noise), {"delay": k * Ts},
                 len(DELAY_SAMPLES)) for k in DELAY_SAMPLES]
    need_res = ("cogging" in effects and not _has(spec, "cogging")) or \
               ("disturbance" in effects and not _has(spec, "sinusoid"))
    if need_res:
        r = force_residual(ident.model, record)
        moving = np.abs(r["v"]) > 0.05 * np.max(np.abs(r["v"]))
        if "cogging" in effects and not _has(spec, "cogging") and moving.sum() > 50:
            stroke = float(np.ptp(r["y"][moving]))
            # the shortest period whose line lies inside the error band at the slow end of the motion
            # (the residual is low-passed at that band: a short period is seen while the axis is slow)
            slow = float(np.quantile(np.abs(r["v"][moving]), COGGING_SPEED_QUANTILE))
            k_max = ERROR_BAND / signals.sample_time(record.t[:1000]) / max(slow, 1e-300)
            ks = _lines(r["y"][moving], r["residual"][moving], 2.0 / stroke, k_max)
            out += [("cogging", spec.with_terms(Term(_free(spec, "cogging"), "cogging", period=1 / k)),
                     {"period": 1 / k, "extent": stroke}, LINES * REFINE_POINTS) for k in ks]
        if "disturbance" in effects and not _has(spec, "sinusoid"):
            duration = float(np.ptp(r["t"]))
            fs = 1 / signals.sample_time(record.t[:1000])
            fr = _lines(r["t"], r["residual"], 2.0 / duration, ERROR_BAND * fs)
            out += [("disturbance", spec.with_terms(Term(_free(spec, "disturbance"), "sinusoid", frequency=f,
                                                         role="nuisance")), {"frequency": f, "extent": duration},
                     LINES * REFINE_POINTS) for f in fr]
    return out


def _constants(terms, ident: Identification) -> dict:
    """The fitted constants of ``terms`` by column, and the amplitude of each sin/cos pair."""
    out = {}
    for t in terms:
        if t.kernel != "constant":
            continue
        for c in t.columns:
            out[c] = float(ident.theta(c, ident.rho[:1])[0])
        if t.regressor in ("cogging", "sinusoid"):
            out[f"{t.name}_amplitude"] = float(np.hypot(out[f"{t.name}_sin"], out[f"{t.name}_cos"]))
    return out


def _step_parameters(effect, spec: ModelSpec, ident: Identification, searched: dict) -> dict:
    new = spec.terms[-2:] if effect == "asymmetric_friction" else spec.terms[-1:]
    params = {k: float(v) for k, v in searched.items() if k not in ("over", "extent")}
    if effect == "delay":
        return params
    params.update({"over": t.over for t in new if t.kernel != "constant"})
    params.update(_constants(new, ident))
    return params


DELAY_FALLS = 3
"""The delays are fitted in increasing order until the evidence has fallen at this many in a row
and lies twice the threshold below the best one fitted (the evidence is smooth in the delay: past
its peak it keeps falling; the search penalty still counts every delay of the grid)."""


def _delays_done(gains: list, threshold: float) -> bool:
    """Whether the delays still to come need no fit (:data:`DELAY_FALLS`)."""
    if len(gains) <= DELAY_FALLS:
        return False
    falling = all(b < a for a, b in zip(gains[-DELAY_FALLS - 1:-1], gains[-DELAY_FALLS:]))
    return falling and gains[-1] < max(gains) - 2 * threshold


GOLDEN_STEPS = 8
"""Evidence evaluations of the golden-section refinement of a period or a frequency."""


LINE_EFFECTS = {"cogging": "period", "disturbance": "frequency"}
"""The effects found at a line of the residual, and the quantity their refinement moves."""


def _best_lines(scored) -> list:
    """``scored`` with only the best candidate of each line effect (the others are not tried)."""
    best = {}
    for s in scored:
        if s[1] in LINE_EFFECTS and (s[1] not in best or s[0] > best[s[1]][0]):
            best[s[1]] = s
    return [s for s in scored if s[1] not in LINE_EFFECTS] + list(best.values())


def _refined(best, fit, lml0, table):
    """A cogging or disturbance candidate refined by evidence: a golden section over half a line
    width about the residual's line (:data:`GOLDEN_STEPS` fits); the refined candidate when its gain
    is higher (its row added to ``table``), else ``best`` itself.

    Every point is a full fit: the evidence at the unrefined candidate's hyperparameters was tried
    instead (one evaluation per point) and misled the search, 0.3025 Hz for a 0.30 Hz disturbance
    (tests/test_diagnosis.py): hyperparameters tuned at the residual's coarse line are not those of
    the true frequency."""
    score, effect, spec0, searched, cand, row = best
    key = LINE_EFFECTS[effect]
    term = spec0.terms[-1]
    rest = ModelSpec(spec0.terms[:-1], spec0.integrations, spec0.delay, spec0.noise)
    x0 = 1 / term.period if key == "period" else term.frequency
    half = 0.5 / row["extent"]
    cache = {}

    def gain(x):
        if x not in cache:
            kwt = {"period": 1 / x} if key == "period" else {"frequency": x, "role": "nuisance"}
            sp = rest.with_terms(Term(term.name, term.regressor, **kwt))
            try:
                c = fit(sp)
                cache[x] = (c.estimator.log_marginal_likelihood_physical() - lml0, sp, c)
            except LpvffError:
                cache[x] = (-np.inf, sp, None)
        return cache[x][0]

    a, b = x0 - half, x0 + half
    g = (np.sqrt(5) - 1) / 2
    c1, c2 = b - g * (b - a), a + g * (b - a)
    for _ in range(GOLDEN_STEPS):
        if gain(c1) > gain(c2):
            b, c2 = c2, c1
            c1 = b - g * (b - a)
        else:
            a, c1 = c1, c2
            c2 = a + g * (b - a)
    xb = max(cache, key=lambda x: cache[x][0])
    gb, sp, c = cache[xb]
    if not gb > row["gain"]:
        return best
    value = 1 / xb if key == "period" else xb
    row = dict(row, gain=float(gb), **{key: float(value)}, refined="evidence")
    table.append(row)
    return (gb - row["penalty"], effect, sp, {key: value}, c, row)


@limits_blas
def diagnose(record: Record, spec: ModelSpec | None = None, validation: Record | None = None, *,
             threshold: float = THRESHOLD, effects=EFFECTS, max_steps: int = 6, method: str = "lowpass",
             noise_model: str | None = None, progress=None) -> Diagnosis:
    """Find the effects ``spec`` (default: the paper's model) lacks on ``record``, add them, fit again.

    Every candidate of :data:`EFFECTS` is tried on every spec (module docstring): fitted by
    :func:`~lpvff.identification.identify.identify`, scored by the estimator's evidence and by held-out blocked
    validation.  ``validation``: a record the fits never see, on which the errors before and after
    are also reported.  ``noise_model`` of the search (default: the spec's ``noise`` if declared,
    else ``"increments"``).  ``progress``: a function called after every fit (the command line's
    progress line).
    """
    unknown = [e for e in effects if e not in EFFECTS]
    if unknown:
        raise LpvffError(f"unknown effect(s) {', '.join(map(str, unknown))} (known: {', '.join(EFFECTS)})")
    spec = spec or ModelSpec.paper()
    refuse_constant(f"{record.source}: " if record.source else "", "y", record.y)
    noise = noise_model or spec.noise or "increments"
    kw = dict(experiment=record.experiment, method=method, noise_model=noise, stick_fraction=0.0, integrate=False)

    def fit(s, restarts=0):
        # every fit starts from the default hyperparameters, the base fit with `restarts` random
        # restarts of the optimiser, a candidate with none. (Starting a candidate from the current
        # model's optimum instead was measured on EMPS: the optimiser then stops in other local
        # optima, 193 nats higher for one candidate and 103 lower for another, at twice the time.)
        out = identify(record.t, record.u, record.y, record.rho, spec=s, n_restarts=restarts, **kw)
        if progress is not None:
            progress()
        return out

    current, ident = spec, fit(spec, restarts=2)
    baseline = ident
    steps, table = [], []
    for _ in range(max_steps):
        lml0 = ident.estimator.log_marginal_likelihood_physical()
        cv0 = ident.estimator.held_out_sse(CV_FOLDS)
        err0 = model_error(ident.model, record)
        scored = []
        delays = []                 # the gains of the delays fitted so far, in increasing delay
        for effect, cand_spec, searched, trials in _candidates(current, ident, record, effects):
            if effect == "delay" and _delays_done(delays, threshold):
                continue
            try:
                cand = fit(cand_spec)
            except LpvffError as exc:
                table.append({"effect": effect, **searched, "rejected": str(exc)})
                continue
            gain = cand.estimator.log_marginal_likelihood_physical() - lml0
            if effect == "delay":
                delays.append(gain)
            row = {"effect": effect, **{k: (float(v) if k != "over" else v) for k, v in searched.items()},
                   "gain": float(gain), "penalty": float(np.log(trials))}
            scored.append((gain - np.log(trials), effect, cand_spec, searched, cand, row))
            table.append(row)
        # the best line of each kind is refined before the order is set: a refined line can
        # overtake a candidate that would pass (refining a line only when its turn came was tried:
        # a force of the position then took the place of a cogging force, tests/test_diagnosis.py)
        scored = [_refined(s, fit, lml0, table) if s[1] in LINE_EFFECTS and s[0] > threshold else s
                  for s in _best_lines(scored)]
        passing = None
        for score, effect, cand_spec, searched, cand, row in sorted(scored, key=lambda s: s[0], reverse=True):
            if not score > threshold:
                break
            row["cv_ratio"] = float(cand.estimator.held_out_sse(CV_FOLDS) / max(cv0, 1e-300))
            if not row["cv_ratio"] < CV_MAX_RATIO:
                row["rejected"] = f"held-out blocks: residual ratio {row['cv_ratio']:.3g} > {CV_MAX_RATIO}"
                continue
            err = model_error(cand.model, record)
            if not err["relative_error"] < (1 - MIN_IMPROVEMENT) * err0["relative_error"]:
                row["rejected"] = (f"the force error on the record goes from {err0['relative_error']:.4g} "
                                   f"to {err['relative_error']:.4g} with it (less than "
                                   f"{MIN_IMPROVEMENT:.0%} lower)")
                continue
            passing = (effect, cand_spec, searched, cand, row, err)
            break
        if passing is None:
            break
        effect, current, searched, ident, row, err = passing
        steps.append({"effect": effect, "evidence": row["gain"], "search_penalty": row["penalty"],
                      "cv_ratio": row["cv_ratio"], "parameters": _step_parameters(effect, current, ident, searched),
                      "rms": err["rms"], "relative_error": err["relative_error"]})
        effects = [e for e in effects if e != effect or e in ("cogging", "disturbance")]
    final = ident
    if steps:
        # the evidences compare fits on every sample; the reported model is fitted as identify fits
        # the found spec (a friction term leaves the stick phase out)
        final = identify(record.t, record.u, record.y, record.rho, spec=current, experiment=record.experiment,
                         method=method, noise_model=noise)
        for s in steps:       # each step's constants as the reported model has them
            s["parameters"].update(_constants([t for t in current.terms
                                               if any(c in s["parameters"] for c in t.columns)], final))
    before, after = model_error(baseline.model, record), model_error(final.model, record)
    val = None
    if validation is not None:
        vb, va = model_error(baseline.model, validation), model_error(final.model, validation)
        val = {"rms_before": vb["rms"], "rms_after": va["rms"],
               "relative_error_before": vb["relative_error"], "relative_error_after": va["relative_error"]}
    return Diagnosis(baseline, final, tuple(steps), before, after, val, tuple(table), noise, record, validation)
