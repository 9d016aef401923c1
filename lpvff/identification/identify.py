"""Identification of a feedforward model from closed-loop data (paper Procedure 1 and its noisy variants).

In ``w = I^n u`` (the n-fold integral of the force; n = 2 for the paper's plant) a model spec
(:class:`lpvff.model.spec.ModelSpec`) declares ``w = sum_i theta_i(rho) psi_i y + e``; one
:class:`~lpvff.gp.estimator.KernelEstimator` estimates every theta_i, hyperparameters by marginal
likelihood.  Three ways of handling the measurement (``method``):

``raw``
    Procedure 1 literally: every sample, ``y''`` by central differences (``cutoff`` [Hz]
    optionally low-passes ``y`` before it is differentiated).
``lowpass`` (default)
    the *same* zero-phase Butterworth low-pass ``L`` on ``w`` and on every regressor (the model is
    linear in its regressors, so ``L w = sum theta_i L psi_i y`` up to the slow variation of
    theta(rho(t))), the filter's edge transients dropped and the record decimated to the filter's
    bandwidth, so that the equation error is nearly white at the new rate and the posterior band is
    honest.  The cutoff comes from the record's own noise level (:func:`lpvff.signals.choose_cutoff`).
    When differentiation costs nothing (noise in ``y''`` below :data:`RAW_NOISE_LIMIT` of its RMS) the
    record is used raw.  Book chapter 6.
``filtered_output``
    the paper's Remark 7 literally: only ``y`` is low-passed before it is differentiated.

Records of several experiments (``experiment``) are handled one experiment at a time: integrals,
derivatives, filters and ``w`` restart at every boundary, and the fitted samples are stacked.
Noisy records get a constant nuisance column per experiment (``nuisance_offset_k``): the regressors
measure ``y`` from its first sample, which carries a noise sample.

The result, :class:`Identification`, holds the fitted estimator (and the length-scale mixture when
an SE term's length scale is integrated out), what was done to the data (:class:`Processing`), and
gives the :class:`lpvff.model.spec.FeedforwardModel` and the contract's JSON.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from lpvff import signals
from lpvff.errors import DataError, LpvffError
from lpvff.data.io import MIN_EXPERIMENT_SAMPLES, experiment_slices
from lpvff.gp.basis import HilbertBasis
from lpvff.gp.estimator import KernelEstimator, LengthScaleMixture, SourceRegressor, integrate_length_scale
from lpvff.model.paper import section52
from lpvff.gp.kernels import ConstantKernel, SquaredExponential, SumKernel, TrigKernel
from lpvff.model.spec import (FRICTION, NOISE_MODELS, FeedforwardModel, ModelSpec, force_integral, force_sources,
                              nfold_integral, regressors as model_regressors)
from lpvff.gp.threads import limits_blas

METHODS = ("lowpass", "raw", "filtered_output")
RAW_NOISE_LIMIT = 1e-3
"""Below this ratio of acceleration noise to acceleration RMS the record is used unfiltered."""
MIN_FIT_SAMPLES = 40
"""Decimation never leaves fewer samples than this per experiment."""
LENGTH_SCALE_GRID = 13
"""Grid points of log(length scale) over its bounds when an SE length scale is integrated out."""
WEAK_EXCITATION = 0.1
"""Where a term's information density is below this fraction of its peak, theta rests on the prior."""
EXCITATION_WINDOWS = 15
"""Default width (standard deviation) of :func:`excitation`'s window: the rho range over this."""
GRID_POINTS = 101
"""Points of the rho grid of the JSON, the summary and fit_quality (one scheduling variable; the
contract asks for at least 50); GRID_POINTS_ND per dimension of a tensor grid."""
GRID_POINTS_ND = 21
SUMMARY_POINTS = 10_000
"""Fitted samples (at most; evenly spaced in the record) over which the summary gives a function's
range: on 1e6 fitted samples the range was most of the summary's time (2 s)."""
LENGTH_SCALE_RANGE = (50, 20)
"""Bounds of an SE length scale: from the data's rho span over the first to the span times the second."""
NOISE_VARIANCE = {True: (1e-4, (1e-20, 10.0)), False: (1e-6, (1e-12, 10.0))}
"""Start and bounds of the noise variance (normalised units), for a noisy (True) or a noise-free fit:
the floor 1e-12 of mean(w^2) keeps a noise-free fit's factorisations well posed; a filtered noisy
record may sit below it, so the floor is lowered there."""
AT_LOWER_BOUND = 1.01
"""A noise variance within this factor of its lower bound is at the bound (the fit interpolates)."""
STILL_WINDOW = 0.01
"""[s] Moving average of the position whose speed decides where an axis rests (_still)."""
STILL_SPEED = 1e-3
"""The axis rests where that speed is below this fraction of its peak."""
SPLIT_SAMPLES = 100_000
"""An experiment longer than this is split at its rests (:func:`fitted_parts`): the errors of the force
integral (a feedback force held between samples, a step not told apart) add up in ``w`` over an
experiment; over the book's records (up to 25,000 samples, integrated whole as the paper does) they
stay below the noise, over 1e6 samples they do not (the snap record of issue 18: theta_snap 74 % off
integrated whole, 0.3 % split at its rests)."""
SPLIT_REST = 0.1
"""[s] A rest at least this long is a place to split a long experiment (at its middle)."""
REST_SPAN = 0.1
"""[s] At most this much of an experiment's leading rest is averaged for its origin (rest_origin)."""
MIN_REST_SAMPLES = 5
"""A leading rest of fewer samples (in its first half) is not averaged: the first sample is the origin."""
MIN_NOISE_SAMPLES = 20
"""An experiment shorter than this does not enter the pooled noise level."""
WHITENESS_LAGS = 20
"""fit_quality's whiteness counts the first this many residual autocorrelations outside the 95 % band."""
NUISANCE = "nuisance_offset"
"""Name (prefix) of the constant nuisance column of an experiment (see :func:`nuisance_kernel`)."""
STICK_FRACTION = 0.02
"""With friction terms and the increments noise model, samples slower than this fraction of the peak
speed are not fitted: in the stick/creep regime the friction force is set by the loop, not by the
velocity (the inverse-model practice of the EMPS benchmark)."""


def _moving(t, x, fraction: float = STICK_FRACTION) -> np.ndarray:
    v = np.abs(signals.derivative(t, x, 1))
    return v >= fraction * max(float(v.max()), 1e-300)


def nuisance_kernel() -> ConstantKernel:
    """The prior of a :data:`NUISANCE` offset column, in the estimator's normalised units: a small
    start (1e-6: what the noisy origin leaves is small against w) and a range over 22 decades, so that
    the evidence can switch it off or let it take what it must."""
    return ConstantKernel(1e-6, (1e-16, 1e6))


def paper_regressors(t, y, cutoff: float | None = None) -> dict:
    """Regressors ``psi_i y`` of eq. (23a): ``int(y - y0)``, ``y - y0`` and ``d2y/dt2`` (the paper's spec)."""
    y = np.asarray(y, dtype=float)
    return model_regressors(ModelSpec.paper(), t, y, smooth=signals.lowpass(t, y, cutoff))


def default_kernels(rho, spec: ModelSpec | None = None) -> dict:
    """Prior of every parameter, in the estimator's normalised units (see :class:`KernelEstimator`).

    Constant terms get an all-ones kernel with a wide variance range; SE terms a squared
    exponential in rho whose length scale may range from 1/50 to 20 times the data's rho span
    (one length scale per scheduling dimension).
    """
    spec = spec or ModelSpec.paper()
    rho = np.asarray(rho, dtype=float)
    span = np.ptp(rho, axis=0)

    def prior(kind, term):
        if kind == "constant":
            return ConstantKernel(1e-2 if term.order == -1 else 1.0, (1e-14, 1e6))
        if kind == "trig":      # Fourier features in rad: the variance of the constant, ratios of the orders
            d, prior_kind = 1 if rho.ndim == 1 else rho.shape[1], term.trig_prior or "product"
            if prior_kind == "product":
                return TrigKernel(term.trig_order, d, 1e-2, 1e-1, (1e-16, 1e4), (1e-10, 1e6))
            return TrigKernel(term.trig_order, d, 1e-3, None, (1e-16, 1e4), prior=prior_kind)
        if rho.ndim == 1:
            s = float(span)
            return SquaredExponential(1e-6, s / 2, (1e-16, 1e4), (s / LENGTH_SCALE_RANGE[0], LENGTH_SCALE_RANGE[1] * s))
        s = np.where(span > 0, span, 1.0)
        return SquaredExponential(1e-6, s / 2, (1e-16, 1e4),
                                  (float(s.min()) / LENGTH_SCALE_RANGE[0], LENGTH_SCALE_RANGE[1] * float(s.max())))

    out = {}
    for term in spec.terms:
        for col in term.columns:
            parts = [prior(kind, term) for kind in term.kernels]
            out[col] = parts[0] if len(parts) == 1 else SumKernel(parts)
    return out


# ------------------------------------------------------------------- the result
@dataclass(frozen=True)
class Processing:
    """What was done to the record before fitting."""

    method: str                       # "raw", "lowpass" or "filtered_output"
    cutoff_hz: float | None           # low-pass cutoff (None: unfiltered)
    decimation: int                   # every q-th sample fitted
    noise_std: float                  # measured position noise [m]
    sample_index: np.ndarray = field(repr=False)   # fitted samples (indices into the record)
    experiments: int = 1
    equations: int | None = None      # equations fitted when they are not the samples (instrumental variables)
    noise_model: str = "w"            # white equation error on w ("w") or on its n-th increment ("increments")
    samples: int | None = None        # samples of the record (before decimation and trimming)
    batches: int | None = None        # batches of whole experiments the record was reduced in (batches.py)
    pilot_experiments: int | None = None   # experiments of the pilot that started the batched fit
    passes: int | None = None         # passes over the record of the batched fit
    rest_splits: int = 0              # long experiments split at this many rests (fitted_parts)

    def to_dict(self) -> dict:
        return {"name": self.method, "cutoff_hz": self.cutoff_hz, "decimation": int(self.decimation),
                "fitted_samples": int(self.sample_index.size), "noise_std": float(self.noise_std),
                **({"samples": int(self.samples)} if self.samples is not None else {}),
                "experiments": int(self.experiments), "noise_model": self.noise_model,
                **({"rest_splits": int(self.rest_splits)} if self.rest_splits else {}),
                **({"equations": int(self.equations)} if self.equations is not None else {}),
                **({"batches": {"batches": int(self.batches), "pilot_experiments": int(self.pilot_experiments),
                                "passes": int(self.passes)}} if self.batches is not None else {})}


@dataclass(frozen=True)
class Identification:
    """An identified feedforward: spec, fitted estimator (and mixture), processing, fitted data."""

    spec: ModelSpec
    estimator: KernelEstimator
    mixture: LengthScaleMixture | None
    processing: Processing
    rho_range: tuple
    rho: np.ndarray = field(repr=False)          # scheduling variable at the fitted samples
    w: np.ndarray = field(repr=False)            # (filtered) w at the fitted samples
    regressors: dict = field(repr=False)         # (filtered) regressors at the fitted samples
    position_range: tuple | None = None          # range of y of the "over": "y" terms
    rounding_step: float | None = None           # DAC step whose rounding noise is in the band (rounding.py)

    @property
    def posterior(self):
        """Where theta comes from: the length-scale mixture if there is one, else the estimator."""
        return self.mixture if self.mixture is not None else self.estimator

    def theta(self, name: str, rho, derivative=0, return_std: bool = False):
        return self.posterior.predict(name, rho, derivative, return_std)

    @limits_blas
    def theta_sum(self, names, rho, return_std: bool = False):
        """Posterior mean (and standard deviation) of ``sum_i theta_i(rho)`` over the columns ``names``.

        For a parameter split over several terms on the same regressor (a constant ``J0`` plus an SE
        term ``g(rho)``: ``J = J0 + g``) the band of the sum needs the joint posterior: the terms are
        correlated (the data fix ``J0 + g`` along the trajectories far better than either part), so
        the standard deviations of the parts do not add up to that of the sum.  Weight-space fits only
        (the scalable solver or constant or trig kernels), without a length-scale mixture.  An entry
        ``(name, part)`` of ``names`` is one part of a sum kernel (``part`` its label, ``"trig"``,
        ``"se"``, ..., or position): ``theta_sum([("inertia", "trig")], rho)`` is the trig part alone.
        """
        est = self.estimator
        if self.mixture is not None or not est.all_weights_:
            raise LpvffError("theta_sum needs a weight-space fit without a length-scale mixture")
        rho = np.asarray(rho, dtype=float)
        F = np.zeros((rho.shape[0], est.P_))
        for entry in names:
            name, part = (entry, None) if isinstance(entry, str) else entry
            if not any(b.name == name for b in est.blocks):
                raise LpvffError(f"the model has no parameter {name!r}")
            try:
                F += est.feature_matrix(name, rho, part=part)
            except ValueError as exc:
                raise LpvffError(str(exc)) from None
        mean = F @ est.weight_mean_
        if not return_std:
            return mean
        return mean, np.sqrt(np.maximum(np.sum((F @ est.weight_cov_) * F, axis=1), 0))

    @property
    def model(self) -> FeedforwardModel:
        """The identified :class:`~lpvff.model.spec.FeedforwardModel` (posterior means; nuisance columns dropped)."""
        post = self.posterior
        return FeedforwardModel(self.spec, {c: post.parameter_function(c) for c in self.spec.columns},
                                self.rho_range, position_range=self.position_range)

    def feedforwards(self, rho_bar=0.5) -> dict:
        """The three feedforwards of Section 5.2 for the simulator: ``lti``, ``static_lpv``, ``dynamic_lpv``."""
        return section52(self.model, rho_bar)

    def summary(self) -> str:
        """The identification as text, as a statsmodels result prints itself: the spec and the
        processing, the evidence, every tuned hyperparameter, and each parameter: a constant with its
        posterior standard deviation, a function with its range over the fitted samples (at most
        :data:`SUMMARY_POINTS` of them; over the position's range for a term over ``y``); then the
        fit's check of itself (:func:`fit_quality`) and where the record hardly excites a term
        (:func:`weakly_excited`)."""
        est, p = self.estimator, self.processing
        noise = "the increments of w (the force)" if p.noise_model == "increments" else "w"
        filt = f", low-pass at {p.cutoff_hz:.4g} Hz" if p.cutoff_hz else ""
        of = f" of {p.samples} samples" if p.samples is not None else ""
        lines = [f"Identification of {', '.join(t.name for t in self.spec.terms)} "
                 f"(integrations {self.spec.integrations}; white error on {noise})",
                 f"  processing: {p.method}{filt}, "
                 f"{'every sample' if p.decimation == 1 else f'every {p.decimation}-th sample'}, "
                 f"{p.sample_index.size} fitted{of}, {p.experiments} experiment(s)"
                 + (f" split at {p.rest_splits} rests (integrated from each)" if p.rest_splits else "")
                 + (f", position noise {p.noise_std:.2g} m" if p.noise_std else ""),
                 *([f"  in batches: {p.batches} batches of whole experiments, {p.passes} pass(es) over the record; "
                    f"hyperparameters started from a pilot of {p.pilot_experiments} experiments, on whose rows the "
                    "fit's check below is computed; the length scale plugged in"] if p.batches else []),
                 *([f"  band: with the rounding noise of a DAC step of {self.rounding_step:.3g} N (white, "
                    f"variance q^2/12, through the integral and the filter: rounding.with_rounding_noise)"]
                   if self.rounding_step else []),
                 f"  solver {est.solver}; log marginal likelihood {est.log_marginal_likelihood_physical():.8g} nats",
                 "  hyperparameters:"]
        lines += [f"    {k:30s} {v:.6g}" for k, v in est.hyperparameters().items()]
        lines.append("  parameters:")
        for term in self.spec.terms:
            if term.over == "y" and self.position_range is not None:
                points = np.linspace(*self.position_range, GRID_POINTS)
            else:
                n = self.rho.shape[0]
                points = self.rho if n <= SUMMARY_POINTS else \
                    self.rho[np.linspace(0, n - 1, SUMMARY_POINTS).round().astype(int)]
            role = " (nuisance: fitted, not in the feedforward)" if term.nuisance else ""
            for c in term.columns:
                if term.kernel == "constant":      # one value: evaluated once, with its band
                    mean, sd = self.theta(c, points[:1], return_std=True)
                    value = f"{float(mean[0]):.6g} +- {float(sd[0]):.2g}"
                else:                              # its range: the mean alone
                    mean = self.theta(c, points)
                    value = f"{float(np.min(mean)):.6g} .. {float(np.max(mean)):.6g} over {term.over}"
                lines.append(f"    {c:30s} {value}{role}")
        q = fit_quality(self)
        verdict = "describes the data" if q["describes_data"] else \
            "does NOT describe the data: an effect may be missing (diagnose finds it)"
        lines.append(f"  fit: normalised residual {q['normalised_residual']:.2g} of w, whiteness "
                     f"{q['whiteness']:.2f}: the model {verdict}")
        if np.ndim(self.rho) == 1:
            weak = [f"{c} at rho {lo:.4g} .. {hi:.4g}" for c, (_, ranges) in weakly_excited(self).items()
                    for lo, hi in ranges]
            if weak:
                lines.append(f"  weakly excited: {', '.join(weak)}: theta there is the prior's interpolation")
        return "\n".join(lines)

    def grid(self, n: int = GRID_POINTS) -> np.ndarray:
        if np.ndim(self.rho) > 1:
            raise LpvffError("grid() is for one scheduling variable; use rho_range")
        return np.linspace(*self.rho_range, n)

    # the paper's names, for the paper's spec
    @property
    def theta_velocity(self) -> float:
        return float(self.theta("velocity", self.rho[:1])[0])

    @property
    def theta_acceleration(self) -> float:
        return float(self.theta("acceleration", self.rho[:1])[0])

    @property
    def cutoff(self):
        return self.processing.cutoff_hz

    @property
    def decimation(self) -> int:
        return self.processing.decimation

    @property
    def sample_index(self) -> np.ndarray:
        return self.processing.sample_index


# ------------------------------------------------------------------ experiments
MAX_NUISANCE = 20
"""Up to this many experiments get a constant nuisance column each."""


def _still(t, y):
    """Samples where the axis rests: the speed of a 10 ms moving average below 1e-3 of its peak
    (cumulative sums: O(N), no filter design, nothing to import)."""
    v = signals.smoothed_speed(t, y, STILL_WINDOW)
    vmax = float(v.max()) if v.size else 0.0
    return v < STILL_SPEED * vmax if vmax > 0 else np.ones(y.size, bool)


def fitted_parts(t, y, experiment=None, longest: int = SPLIT_SAMPLES) -> tuple[list, int]:
    """The row ranges identify integrates ``u`` over: the experiments, each longer than ``longest`` split
    at the middle of its rests of at least :data:`SPLIT_REST` seconds; and how many splits were made.

    At a rest the axis's momentum is zero (to the noise), so ``w`` may start again from zero there, with
    the positions measured from that rest (:func:`rest_origin`): an error of the integral then stays
    in its own move instead of drifting ``w`` for the rest of the record. Only rests with motion on
    either side are split (a leading or trailing rest stays with its move)."""
    parts = experiment_slices(t.size, experiment)
    out, splits = [], 0
    for s in parts:
        n = s.stop - s.start
        if n <= longest:
            out.append(s)
            continue
        ts = t[s]
        still = _still(ts, y[s])
        edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
        starts, stops = edges[::2], edges[1::2]
        need = max(int(np.ceil(SPLIT_REST / signals.sample_time(ts))), 2 * MIN_REST_SAMPLES)
        inner = ((stops - starts) >= need) & (starts > 0) & (stops < n)     # a rest between two moves
        cuts = [int(c) for c in (starts + stops)[inner] // 2]
        last = 0
        for c in cuts:
            if c - last >= MIN_EXPERIMENT_SAMPLES and n - c >= MIN_EXPERIMENT_SAMPLES:
                out.append(slice(s.start + last, s.start + c))
                last = c
                splits += 1
        out.append(slice(s.start + last, s.stop))
    return out, splits


def rest_origin(t, y, span: float = REST_SPAN) -> float:
    """Where a noisy experiment's positions are measured from: the mean of the first half of its leading
    rest (at most ``span`` seconds; the second half may hold the slow start of the move), or its first
    sample when it does not start at rest.  Noise-free records (``method="raw"``) keep the first sample,
    which is exact there."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if t.size < 10:
        return float(y[0])
    still = _still(t, y)
    lead = int(np.argmin(still)) if not still.all() else still.size
    m = min(lead // 2, max(1, int(span / signals.sample_time(t))))
    return float(np.mean(y[:m])) if m >= MIN_REST_SAMPLES else float(y[0])


def _pooled_noise(y, parts) -> float:
    var, n = 0.0, 0
    for s in parts:
        if s.stop - s.start >= MIN_NOISE_SAMPLES:
            var += signals.noise_std(y[s]) ** 2 * (s.stop - s.start)
            n += s.stop - s.start
    return float(np.sqrt(var / n)) if n else 0.0


def _check(t, u, y, rho):
    t, u, y = (np.asarray(a, dtype=float) for a in (t, u, y))
    rho = np.asarray(rho, dtype=float)
    if not (t.ndim == u.ndim == y.ndim == 1) or not (t.size == u.size == y.size == rho.shape[0]):
        raise DataError("t, u, y and rho must have one row per sample (one realisation)")
    if rho.ndim not in (1, 2):
        raise DataError(f"rho must be (N,) or (N, d), got shape {rho.shape}")
    return t, u, y, rho


def rho_range_of(rho) -> tuple:
    """``(low, high)`` of one scheduling variable, or one such pair per column of ``rho``."""
    if rho.ndim == 1:
        return float(rho.min()), float(rho.max())
    return tuple((float(a), float(b)) for a, b in zip(rho.min(axis=0), rho.max(axis=0)))


# ------------------------------------------------------------------ identify
@dataclass(frozen=True)
class IdentifyOptions:
    """How :func:`identify` treats a record and fits it; every field's default is identify's.

    Processing: ``method`` (module docstring); ``cutoff`` [Hz] fixes the low-pass
    (``lowpass``/``filtered_output``) or pre-filters ``y`` (``raw``); ``sigma`` the noise level;
    ``decimate``/``spacing`` the thinning (every ``spacing * fs / (2 cutoff)``-th sample); ``edge``
    the cutoff periods dropped at each end of every experiment; ``order`` the Butterworth order;
    ``noise_model`` and ``stick_fraction`` as in :func:`identify`; ``held_steps`` integrates the
    interval before each step of ``u`` with the force's left limit (:func:`lpvff.signals.held_steps`;
    off by default: a detector finds all of a snap feedforward's steps or it does harm, module
    :mod:`lpvff.signals`).

    Fit: ``solver`` of the :class:`~lpvff.gp.estimator.KernelEstimator`; ``kernels`` start
    kernels by column (a warm start: the spec's other columns get :func:`default_kernels`) and
    ``noise_variance`` the start of the noise variance (of w normalised to unit RMS);
    ``optimize=False`` keeps the start's hyperparameters (the evidence at a given setting);
    ``n_restarts`` and ``random_state`` of the optimiser; with ``integrate`` the length scale of a
    one-dimensional SE term is integrated out of the posterior (noisy fits only,
    :func:`lpvff.gp.estimator.integrate_length_scale`).

    ``progress``: a function called once per experiment prepared (a long one once per piece between
    its rests, :func:`fitted_parts`) and once when the estimator is fitted (the command line's
    progress line: ``progress_steps(pieces)`` calls in all).
    """

    method: str = "lowpass"
    noise_model: str | None = None
    cutoff: float | None = None
    sigma: float | None = None
    decimate: bool = True
    spacing: float = 1.0
    edge: float = 1.0
    order: int = 4
    stick_fraction: float | None = None
    held_steps: bool = False
    solver: str = "scalable"
    kernels: dict | None = None
    noise_variance: float | None = None
    optimize: bool = True
    n_restarts: int = 2
    random_state: int = 0
    integrate: bool = True
    progress: Callable[[], None] | None = None

    def with_(self, **changes) -> "IdentifyOptions":
        """A copy with ``changes``; an unknown name is a one-line error."""
        known = [f.name for f in dataclasses.fields(self)]
        unknown = [k for k in changes if k not in known]
        if unknown:
            raise LpvffError(f"identify: unknown setting(s) {', '.join(unknown)} (known: {', '.join(known)})")
        return dataclasses.replace(self, **changes) if changes else self


@limits_blas
def identify(t, u, y, rho, *, spec: ModelSpec | None = None, experiment=None, w=None,
             options: IdentifyOptions | None = None, **settings) -> Identification:
    """Identify the feedforward model ``spec`` (default: the paper's eq. 23a) from a closed-loop record.

    ``t, u, y`` are (N,), ``rho`` (N,) or (N, d); ``experiment`` an optional (N,) label per row.
    ``w`` may be given (e.g. the simulator's exact double integral); otherwise it is the n-fold
    integral of ``u`` per experiment (:func:`~lpvff.model.spec.force_integral`), an experiment
    longer than :data:`SPLIT_SAMPLES` split at its rests (:func:`fitted_parts`).  How the record is processed and fitted is an
    :class:`IdentifyOptions` (``options``), whose fields may also be given by name
    (``identify(t, u, y, rho, method="raw")`` is ``options=IdentifyOptions(method="raw")``).

    ``noise_model`` (default: the spec's, :attr:`lpvff.model.spec.ModelSpec.noise_model`): ``"w"`` (the
    paper's: white equation error on w) or ``"increments"`` (white
    error on the n-th increment of w, i.e. on the force: the same model, fitted after the n-th
    difference of both sides, per experiment).  A force the model lacks at some instant (a
    stick phase, a shock) leaves a ramp in w for the rest of the experiment; on the increments it
    stays local.  On every sample (``method="raw"``) the evidence of the two is comparable once the
    Jacobian of the difference map is added (:meth:`IncrementOperator.log_jacobian`; chapter 7).

    ``stick_fraction`` (default :data:`STICK_FRACTION`): with friction terms and the increments noise
    model, samples slower than this fraction of the peak speed are not fitted; 0 fits every sample
    (needed to compare the evidence of the two noise models on the same samples).
    """
    opts = (options or IdentifyOptions()).with_(**settings)
    method, cutoff, sigma = opts.method, opts.cutoff, opts.sigma
    stick_fraction = STICK_FRACTION if opts.stick_fraction is None else float(opts.stick_fraction)
    if not 0 <= stick_fraction < 1:
        raise LpvffError(f"stick_fraction must lie in [0, 1), got {stick_fraction}")
    spec = spec or ModelSpec.paper()
    noise_model = opts.noise_model or spec.noise_model
    if method not in METHODS:
        raise LpvffError(f"method must be one of {METHODS}, got {method!r}")
    if noise_model not in NOISE_MODELS:
        raise LpvffError(f"noise_model must be one of {NOISE_MODELS}, got {noise_model!r}")
    t, u, y, rho = _check(t, u, y, rho)
    parts, splits = fitted_parts(t, y, experiment)
    for s in parts:
        if s.stop - s.start < MIN_EXPERIMENT_SAMPLES:
            raise DataError(f"experiment at rows {s.start}-{s.stop - 1} has {s.stop - s.start} samples; "
                            f"at least {MIN_EXPERIMENT_SAMPLES} needed")
    if w is None:
        w = np.concatenate([force_integral(t[s], u[s], spec.integrations, opts.held_steps) for s in parts])
    else:
        w = np.asarray(w, dtype=float)
    poly = [t.name for t in spec.terms if t.kernel == "polynomial"]
    if poly:
        raise LpvffError(f"term(s) {', '.join(poly)}: identify fits 'constant' and 'se' kernels; a 'polynomial' "
                         "parameter is for model files written by hand (write the term with kernel 'se' to identify it)")
    if any(c.startswith(NUISANCE) for c in spec.columns):
        raise LpvffError(f"term names starting with '{NUISANCE}' are reserved")
    Ts = signals.sample_time(t[parts[0]])
    sig = _pooled_noise(y, parts) if sigma is None else float(sigma)

    if method == "lowpass" and cutoff is None:
        # noise in the acceleration regressor relative to its signal: the three-point stencil turns
        # white position noise sigma into sqrt(6) sigma / Ts^2 of acceleration noise
        acc = np.concatenate([signals.second_derivative(t[s], y[s] - y[s][0])[1:-1] for s in parts])
        rel = np.sqrt(6) * sig / Ts**2 / max(float(np.sqrt(np.mean(acc**2))), 1e-300)
        if rel < RAW_NOISE_LIMIT:
            return _split(_fit_raw(spec, t, y, rho, w, parts, None, sig, opts, noise_model, stick_fraction), splits)
        longest = max(parts, key=lambda s: s.stop - s.start)
        cutoff = signals.choose_cutoff(t[longest], y[longest], sig)
    if method == "raw":
        return _split(_fit_raw(spec, t, y, rho, w, parts, cutoff, sig, opts, noise_model, stick_fraction), splits)
    if method == "filtered_output" and cutoff is None:
        longest = max(parts, key=lambda s: s.stop - s.start)
        cutoff = signals.choose_cutoff(t[longest], y[longest], sig)
    if not 0 < cutoff < 0.5 / Ts:
        raise DataError(f"cutoff {cutoff:g} Hz must lie between 0 and the Nyquist frequency {0.5 / Ts:g} Hz")

    prep = prepare_experiments(spec, t, y, w, parts, cutoff, opts, noise_model, stick_fraction)
    idx, W, REG, nuis, blocks, positions, chains = (prep.idx, prep.W, prep.REG, prep.nuis, prep.blocks,
                                                     prep.positions, prep.chains)
    increments = noise_model == "increments"
    idx = np.concatenate(idx)
    q_used = int(np.median(np.diff(idx))) if idx.size > 1 else 1
    proc = Processing(method, float(cutoff), q_used if method == "lowpass" else 1, sig, idx, len(parts),
                      noise_model=noise_model, samples=t.size)
    reg = {c: np.concatenate(v) for c, v in REG.items()}
    reg.update(_sources(spec, t, rho, parts, positions, chains))
    if increments:
        op = IncrementOperator(tuple(blocks), spec.integrations)
        return _split(_fit_increments(spec, rho, reg, np.concatenate(W), op, proc, rho_range_of(rho), opts), splits)
    lab = np.concatenate(nuis)
    # a constant per experiment absorbs what the origin's noise leaves in theta_a (y - y0); with many
    # experiments (each measured from the mean of its leading rest) the origins are good enough alone
    for k in range(len(parts) if len(parts) <= MAX_NUISANCE else 0):
        reg[f"{NUISANCE}_{k}" if len(parts) > 1 else NUISANCE] = (lab == k).astype(float)
    return _split(_fit(spec, rho[idx], reg, np.concatenate(W), proc, rho_range_of(rho), opts, noisy=True), splits)


@dataclass(frozen=True)
class StencilIncrements:
    """:class:`IncrementOperator` on the stacked stencil rows (``stencil_rows``): the same increments."""

    n: int
    scale: np.ndarray = field(repr=False)     # 1 / Ts^n per kept row
    jacobian: float = 0.0

    def __call__(self, A):
        A = np.asarray(A, dtype=float)
        K = self.scale.size
        if self.n == 2:
            D = A[2 * K:3 * K] - 2 * A[K:2 * K] + A[:K]
        else:
            D = A[K:2 * K] - A[:K]
        return D * self.scale[:, None]

    @property
    def rows(self) -> int:
        return int(self.scale.size)

    def log_jacobian(self) -> float:
        return self.jacobian


def _fit_increments(spec, rho, reg, w, op, proc, rho_range, o: IdentifyOptions, noisy=True):
    """Fit with white noise on the increments; when few rows are kept (decimation) only the rows the
    difference stencil touches are handed to the estimator (memory ~ the kept rows, not the record)."""
    stencil = op.stencil_rows()
    if stencil.size < w.size:
        sub = IncrementOperator.for_stencil(op)
        return _fit(spec, rho[stencil], {c: v.take(stencil) if isinstance(v, SourceRegressor) else v[stencil]
                                         for c, v in reg.items()}, w[stencil], proc, rho_range,
                    o.with_(solver="scalable"), noisy=noisy, operator=sub,
                    fitted_rho=rho[np.concatenate([s + k for s, _, k, _ in op.blocks])])
    return _fit(spec, rho, reg, w, proc, rho_range, o.with_(solver="scalable"), noisy=noisy, operator=op,
                fitted_rho=rho[np.concatenate([s + k for s, _, k, _ in op.blocks])])


@dataclass(frozen=True)
class IncrementOperator:
    """The n-th difference (divided by Ts^n) of each experiment's rows, then the rows ``keep`` of each.

    Applied by the estimator to ``w`` and to every feature column: the model in w is fitted with
    white noise on its n-th increment (the force), not on w itself.
    """

    blocks: tuple        # (start, stop, keep, Ts) per experiment, keep indexes the experiment's rows
    n: int

    def __call__(self, A):
        A = np.asarray(A, dtype=float)
        out = []
        for start, stop, keep, Ts in self.blocks:
            X = A[start:stop]
            D = np.zeros_like(X)
            if self.n == 2:
                D[1:-1] = (X[2:] - 2 * X[1:-1] + X[:-2]) / Ts**2
            else:
                D[1:] = (X[1:] - X[:-1]) / Ts
            out.append(D[keep])
        return np.vstack(out)

    @property
    def rows(self) -> int:
        return int(sum(len(b[2]) for b in self.blocks))

    def stencil_rows(self) -> np.ndarray:
        """Record rows the stencil reads, arranged as n + 1 stacked copies: [k - 1; k; (k + 1)] for the kept k."""
        kept = [s + k for s, _, k, _ in self.blocks]
        c = np.concatenate(kept) if kept else np.zeros(0, int)
        parts = [c - 1, c, c + 1] if self.n == 2 else [c - 1, c]
        return np.concatenate(parts)

    @classmethod
    def for_stencil(cls, op: "IncrementOperator") -> "StencilIncrements":
        scale = np.concatenate([np.full(len(k), 1 / Ts**op.n) for _, _, k, Ts in op.blocks])
        return StencilIncrements(op.n, scale, op.log_jacobian())

    def log_jacobian(self) -> float:
        """``log |det|`` of the map from w to its increments on the fitted rows (every sample kept)."""
        return float(-self.n * sum(len(keep) * np.log(Ts) for _, _, keep, Ts in self.blocks))


@dataclass
class Prepared:
    """What :func:`prepare_experiments` makes of the experiments: per experiment, the fitted rows
    (``idx``, record indices), ``w`` and the regressors there (``W``, ``REG``), the nuisance label
    of each row (``nuis``), the increments' blocks, the smoothed positions and the row maps."""

    idx: list
    W: list
    REG: dict
    nuis: list
    blocks: list
    positions: list
    chains: list


def prepare_experiments(spec: ModelSpec, t, y, w, parts, cutoff: float, opts: "IdentifyOptions",
                        noise_model: str = "w", stick_fraction: float = STICK_FRACTION) -> Prepared:
    """Filter, trim and decimate each experiment (``method`` ``"lowpass"`` or ``"filtered_output"``
    of ``opts``): the one preprocessing of :func:`identify`, also run batch by batch by
    :mod:`lpvff.identification.stream`."""
    method, order, decimate, spacing, edge = opts.method, opts.order, opts.decimate, opts.spacing, opts.edge
    Ts = signals.sample_time(t[parts[0]])
    idx, W, REG, nuis, blocks = [], [], {c: [] for c in spec.columns}, [], []
    positions, chains = [], []
    increments = noise_model == "increments"
    friction = any(t.regressor in FRICTION for t in spec.terms)
    for k, s in enumerate(parts):
        _advance(opts)
        ts, ys, ws = t[s], y[s], w[s]
        n_e = ts.size
        o = rest_origin(ts, ys)
        if method == "filtered_output":
            positions.append(signals.lowpass(ts, ys, cutoff, order))
            reg = model_regressors(spec, ts, ys, smooth=positions[-1], origin=o)
            keep = np.arange(spec.integrations, n_e) if increments else np.arange(n_e)
            wf = ws
        else:
            # y and w filtered in one call, as the two columns of a matrix (each as it would be alone,
            # to the bit; one call per experiment instead of two: a record split at thousands of
            # rests is thousands of short experiments)
            both = signals.lowpass(ts, np.column_stack((ys - o, ws)), cutoff, order)
            dev, wf = both[:, 0], both[:, 1]
            positions.append(dev + o)
            reg = model_regressors(spec, ts, dev + o, smooth=dev + o, origin=o)
            reg = {c: (signals.lowpass(ts, v, cutoff, order) if spec.term(_term_of(spec, c)).order is None else v)
                   for c, v in reg.items()}
            q = max(1, int(round(spacing * max(1, int(np.floor(1 / (2 * cutoff * Ts))))))) if decimate else 1
            # drop the filter's edge transients, where filtering does not commute with the integral and
            # the derivative of the regressors (a record that starts and ends at rest loses nothing)
            trim = max(1, int(np.ceil(edge / (cutoff * Ts))), spec.integrations if increments else 1)
            trim = min(trim, max(1, (n_e - 2 * MIN_FIT_SAMPLES) // 2))
            q = min(q, max(1, (n_e - 2 * trim) // MIN_FIT_SAMPLES))
            keep = np.arange(trim, n_e - trim)[::q]
        if increments and friction and stick_fraction > 0:
            keep = keep[_moving(ts, dev + ys[0] if method != "filtered_output" else signals.lowpass(ts, ys, cutoff, order),
                                stick_fraction)[keep]]
        idx.append(s.start + keep)
        rows = slice(None) if increments else keep
        if method == "filtered_output":
            chains.append(lambda A, rows=rows: A[rows])
        else:
            chains.append(lambda A, ts=ts, rows=rows: signals.lowpass(ts, A, cutoff, order)[rows])
        if increments:
            # full-rate rows go to the estimator; the operator differences and then picks `keep`
            W.append(wf)
            for c in spec.columns:
                REG[c].append(reg[c])
            blocks.append((s.start, s.stop, keep, Ts))
        else:
            W.append(wf[keep])
            for c in spec.columns:
                REG[c].append(reg[c][keep])
            nuis.append(k * np.ones(keep.size, dtype=int))
    return Prepared(idx, W, REG, nuis, blocks, positions, chains)


def _split(ident: Identification, splits: int) -> Identification:
    """The identification with its processing's count of experiments as recorded and of rest splits."""
    if not splits:
        return ident
    p = ident.processing
    return dataclasses.replace(ident, processing=dataclasses.replace(
        p, experiments=p.experiments - splits, rest_splits=splits))


def _sources(spec, t, rho, parts, positions, chains) -> dict:
    """:class:`~lpvff.gp.estimator.SourceRegressor` of each force-placed term with a rho-dependent kernel.

    ``positions[k]`` is the (smoothed) position of experiment ``k`` that the regressors were built from,
    ``chains[k]`` the map of one of its w-domain columns to its fitted rows (filter, rows kept): each
    basis function of theta times g is integrated n times per experiment and sent down the same path
    as every other regressor.
    """
    names = [term.name for term in spec.terms if term.where == "force" and term.kernel != "constant"]
    if not names:
        return {}
    src = [force_sources(spec, t[s], positions[k], rho[s]) for k, s in enumerate(parts)]
    n = spec.integrations
    out = {}
    for name in names:
        points = np.concatenate([sk[name][0] for sk in src])
        g = np.concatenate([sk[name][1] for sk in src])

        def transform(A, parts=parts, chains=chains):
            A = np.asarray(A, dtype=float)
            # every column at once: the signal operations work along the columns of a matrix
            return np.vstack([chains[k](nfold_integral(t[s], A[s], n)) for k, s in enumerate(parts)])

        out[name] = SourceRegressor(points, g, transform)
    return out


def _position_range(spec, y):
    if any(term.over == "y" for term in spec.terms):
        return float(np.min(y)), float(np.max(y))
    return None


def _term_of(spec: ModelSpec, column: str) -> str:
    for term in spec.terms:
        if column in term.columns:
            return term.name
    raise KeyError(column)


def raw_regressors(spec: ModelSpec, t, y, parts, cutoff, opts: IdentifyOptions | None = None):
    """The regressors on every sample (``method="raw"``; ``y`` pre-filtered at ``cutoff`` for the
    derivatives, None: not filtered), per experiment, concatenated; and the smoothed positions. The one
    raw preprocessing of :func:`identify`, also run batch by batch by :mod:`lpvff.identification.batches`."""
    smooth = [signals.lowpass(t[s], y[s], cutoff) for s in parts]
    regs = []
    for k, s in enumerate(parts):
        if opts is not None:
            _advance(opts)
        regs.append(model_regressors(spec, t[s], y[s], smooth=smooth[k]))
    return {c: np.concatenate([r[c] for r in regs]) for c in spec.columns}, smooth


def _fit_raw(spec, t, y, rho, w, parts, cutoff, sig, o: IdentifyOptions, noise_model="w",
             stick_fraction=STICK_FRACTION):
    reg, smooth = raw_regressors(spec, t, y, parts, cutoff, o)
    reg.update(_sources(spec, t, rho, parts, smooth, [lambda A: A] * len(parts)))
    if noise_model == "increments":
        n = spec.integrations
        friction = any(term.regressor in FRICTION for term in spec.terms)
        keeps = []
        for s in parts:
            keep = np.arange(n, s.stop - s.start - (1 if n == 2 else 0))
            if friction and stick_fraction > 0:
                keep = keep[_moving(t[s], signals.lowpass(t[s], y[s], cutoff), stick_fraction)[keep]]
            keeps.append(keep)
        blocks = tuple((s.start, s.stop, keep, signals.sample_time(t[s])) for s, keep in zip(parts, keeps))
        idx = np.concatenate([s.start + b[2] for s, b in zip(parts, blocks)])
        proc = Processing("raw", cutoff, 1, sig, idx, len(parts), noise_model="increments", samples=t.size)
        return _fit_increments(spec, rho, reg, w, IncrementOperator(blocks, n), proc, rho_range_of(rho),
                               o.with_(integrate=False), noisy=False)
    proc = Processing("raw", cutoff, 1, sig, np.arange(t.size), len(parts), samples=t.size)
    return _fit(spec, rho, reg, w, proc, rho_range_of(rho), o.with_(integrate=False), noisy=False)


def _advance(o: IdentifyOptions) -> None:
    if o.progress is not None:
        o.progress()


def _fit(spec, rho, reg, w, proc, rho_range, o: IdentifyOptions, noisy, operator=None, fitted_rho=None):
    # kernels given (e.g. a warm start) take precedence; the spec's other columns get the defaults
    kernels = o.kernels
    ks = {**default_kernels(rho, spec), **(dict(kernels) if kernels else {})}
    sources = {c: v for c, v in reg.items() if isinstance(v, SourceRegressor)}
    for c, v in sources.items():
        if c not in (kernels or {}) and isinstance(ks.get(c), SquaredExponential):
            # theta of a force-placed term lives on its own points (rho, or y for "over": "y")
            ks[c] = default_kernels(v.points, ModelSpec((spec.term(c),)))[c]
    over_y = [v.points for c, v in sources.items() if spec.term(c).over == "y"]
    position_range = _position_range(spec, np.concatenate(over_y)) if over_y else None
    for c in reg:
        if c.startswith(NUISANCE) and c not in ks:
            ks[c] = nuisance_kernel()
    ks = {c: k for c, k in ks.items() if c in reg}
    missing = [c for c in reg if c not in ks]
    if missing:
        raise LpvffError(f"no kernel for {', '.join(missing)}")
    reg = {c: reg[c] for c in ks}
    est_regressors, est_w = reg, w
    start, bounds = NOISE_VARIANCE[bool(noisy)]
    if o.noise_variance is not None:
        start = o.noise_variance
    est = KernelEstimator(ks, solver=o.solver, noise_variance=start, noise_variance_bounds=bounds,
                          optimize=o.optimize, n_restarts=o.n_restarts, random_state=o.random_state,
                          operator=operator)
    est.fit(rho, reg, w)
    _advance(o)
    reg = {c: v.column() if isinstance(v, SourceRegressor) else v for c, v in reg.items()}
    if operator is not None:
        # the estimator saw the increments: the Identification's data are those it fitted
        w, reg, rho = est.w_ * est.w_scale_, {c: operator(np.asarray(v)[:, None])[:, 0] for c, v in reg.items()}, fitted_rho
    mixture = None
    se = [c for c in spec.columns if isinstance(est.kernels_.get(c), SquaredExponential)]
    if o.integrate and o.optimize and noisy and len(se) == 1 and np.ndim(rho) == 1 and not sources:
        # the length scale is poorly determined where the record hardly excites the term:
        # integrate it out rather than plug in its most likely value (chapter 6)
        mixture = _drop_interpolants(
            integrate_length_scale(est, est.rho_, est_regressors, est_w, se[0], n_grid=LENGTH_SCALE_GRID))
    return Identification(spec, est, mixture, proc, rho_range, rho, w, reg, position_range)


def _drop_interpolants(mixture: LengthScaleMixture) -> LengthScaleMixture:
    """Give no weight to grid points whose fit has its noise variance at the lower bound.

    Such a fit interpolates the data (as many weights as distinct samples, e.g. a record that
    repeats one noise realisation); its marginal likelihood then grows without bound and would
    take all the weight, with an estimate that means nothing.  If every point does, keep them.
    """
    ok = np.array([c.noise_variance_ > AT_LOWER_BOUND * c.noise_variance_bounds[0] for c in mixture.components])
    if ok.all() or not ok.any():
        return mixture
    lml = np.where(ok, mixture.log_marginal_likelihoods, -np.inf)
    w = np.exp(lml - lml[ok].max())
    return dataclasses.replace(mixture, weights=w / w.sum())


# ----------------------------------------------------------------- diagnostics
def excitation(ident: Identification, name: str, rho_grid, width: float | None = None) -> np.ndarray:
    """Information density of the data about ``theta_name`` along rho, relative to its peak (one dimension).

    ``sum_n K(rho_n - rho) phi_name[n]^2`` over the fitted samples (binned to the grid) with a
    Gaussian window of standard deviation ``width`` (default 1/15 of the data's rho range): the
    curvature that the data add to the log-likelihood of ``theta_name(rho)``.  Where this is below
    :data:`WEAK_EXCITATION` the estimate is the prior's interpolation and its band is not to be
    trusted (book chapter 6).
    """
    grid = np.asarray(rho_grid, dtype=float)
    rho = np.asarray(ident.rho, dtype=float)
    if rho.ndim != 1:
        raise LpvffError("excitation along rho is computed for one scheduling variable")
    phi2 = np.asarray(ident.regressors[name], dtype=float) ** 2
    h = float(width) if width is not None else max(float(np.ptp(rho)), 1e-12) / EXCITATION_WINDOWS
    edges = np.concatenate([[-np.inf], (grid[1:] + grid[:-1]) / 2, [np.inf]])
    cells = np.bincount(np.searchsorted(edges, rho, side="right") - 1, weights=phi2, minlength=grid.size)
    dens = np.exp(-0.5 * ((grid[:, None] - grid[None, :]) / h) ** 2) @ cells
    return dens / dens.max() if dens.max() > 0 else dens


def snap_excitation(ident: Identification, rho_grid, width: float | None = None) -> np.ndarray:
    """:func:`excitation` of the paper's snap term."""
    return excitation(ident, "snap", rho_grid, width)


FIT_WARN_RESIDUAL = 1e-4
"""``fit_quality`` warns when the normalised residual of w exceeds this and the residual is not white.

Measured on the simulated axis (five moves, lowpass default): noise-free 2e-8 (the numerical
floor), white position noise 1e-7 / 1e-6 / 3e-6 m: 6e-8 / 4e-7 / 9e-7 (white: whiteness <= 0.1);
an effect the model lacks: Coulomb 0.01 / 0.05 / 0.3 N 1.8e-3 / 7e-3 / 1.8e-2, cogging 0.05 N 9.5e-4,
offset 0.05 N 0.2 (whiteness 1.0).  The threshold sits a decade from both groups."""
FIT_WARN_WHITENESS = 0.5


def fit_quality(ident: Identification) -> dict:
    """How well the model describes the data it was fitted to (issue 12: the fit checks itself).

    ``normalised_residual`` ``||w - w_hat|| / ||w||`` on the fitted samples; ``lag1`` the residual's
    lag-1 autocorrelation and ``whiteness`` the fraction of its first 20 autocorrelations outside
    the 95 % band of white noise (``+-1.96 / sqrt(N)``: about 0.05 for white residuals, near 1 for a
    systematic remainder); ``relative_spread`` the median posterior standard deviation over |theta|
    of each rho-dependent term where the record excites it.  ``describes_data`` is False when the
    residual is both large (> :data:`FIT_WARN_RESIDUAL`) and far from white
    (whiteness > :data:`FIT_WARN_WHITENESS`): a remainder the model has no term for.
    """
    est = ident.estimator
    r = np.asarray(est.residual_, dtype=float)
    w = np.asarray(ident.w, dtype=float)
    nres = float(np.linalg.norm(r) / max(np.linalg.norm(w), 1e-300))
    rc = r - r.mean()
    den = float(rc @ rc) or 1.0
    lags = [float(rc[k:] @ rc[:-k]) / den for k in range(1, min(WHITENESS_LAGS + 1, rc.size // 4))]
    band = 1.96 / np.sqrt(max(rc.size, 1))
    white = float(np.mean(np.abs(lags) > band)) if lags else 0.0
    spread = {}
    if np.ndim(ident.rho) == 1:
        grid = ident.grid()
        forced = {term.name for term in ident.spec.terms if term.where == "force"}
        for c in ident.spec.columns:
            if isinstance(est.kernels_.get(c), SquaredExponential) and c not in forced:
                m, sd = ident.theta(c, grid, return_std=True)
                ok = excitation(ident, c, grid) >= WEAK_EXCITATION
                spread[c] = float(np.median(sd[ok] / np.maximum(np.abs(m[ok]), 1e-300))) if ok.any() else None
    return {"normalised_residual": nres, "lag1": lags[0] if lags else 0.0, "whiteness": white,
            "relative_spread": spread,
            "describes_data": not (nres > FIT_WARN_RESIDUAL and white > FIT_WARN_WHITENESS),
            "thresholds": {"normalised_residual": FIT_WARN_RESIDUAL, "whiteness": FIT_WARN_WHITENESS}}


def _weak_ranges(rho, excitation_values) -> list:
    weak = np.asarray(excitation_values) < WEAK_EXCITATION
    out, k = [], 0
    while k < rho.size:
        if weak[k]:
            j = k
            while j + 1 < rho.size and weak[j + 1]:
                j += 1
            out.append([float(rho[k]), float(rho[j])])
            k = j + 1
        else:
            k += 1
    return out


def weakly_excited(ident: Identification, rho_grid=None) -> dict:
    """``{column: (excitation on the grid, [[lo, hi], ...])}`` for every rho-dependent (SE) w-domain term of a
    one-dimensional rho: its :func:`excitation` on ``rho_grid`` (default ``ident.grid(101)``) and the
    intervals where it is below :data:`WEAK_EXCITATION`, where theta is the prior's interpolation."""
    rho = ident.grid() if rho_grid is None else np.asarray(rho_grid, dtype=float)
    over_y = {c for term in ident.spec.terms if term.over == "y" for c in term.columns}
    forced = {term.name for term in ident.spec.terms if term.where == "force"}
    out = {}
    for c in ident.spec.columns:
        if isinstance(ident.estimator.kernels_.get(c), SquaredExponential) and c not in forced | over_y:
            e = excitation(ident, c, rho)
            out[c] = (e, _weak_ranges(rho, e))
    return out


def to_json(ident: Identification, n: int | None = None) -> dict:
    """The ``identify`` command's JSON (the contract's keys) and the model file's ``model`` section.

    Beyond the contract: ``theta_std`` (posterior standard deviations on the grid), ``excitation``
    and ``weakly_excited`` (per one-dimensional SE term), ``method`` (the processing),
    ``fit_quality``, ``snap_length_scale_posterior`` when a length scale was integrated out, and
    ``model`` (:meth:`lpvff.model.spec.FeedforwardModel.to_dict`: everything needed to rebuild theta).
    """
    est = ident.estimator
    model = ident.model
    out = {}
    over_y = [c for term in ident.spec.terms if term.over == "y" for c in term.columns]
    on_rho = [c for c in ident.spec.columns if c not in over_y]
    if over_y and ident.position_range is not None:
        # theta of the terms over the position, on the position's own grid
        y = np.linspace(*ident.position_range, GRID_POINTS)
        out["theta_over_y"] = {"y": y.tolist(), **{c: ident.theta(c, y).tolist() for c in over_y}}
    if np.ndim(ident.rho) == 1:
        rho = ident.grid()
        out["rho"] = rho.tolist()
        out["theta"], out["theta_std"] = {}, {}
        for c in on_rho:
            m, sd = ident.theta(c, rho, return_std=True)
            out["theta"][c], out["theta_std"][c] = m.tolist(), sd.tolist()
        weak = weakly_excited(ident, rho)
        exc = {c: e for c, (e, _) in weak.items()}
        out["excitation"] = {c: e.tolist() for c, e in exc.items()}
        out["weakly_excited"] = {c: ranges for c, (_, ranges) in weak.items()}
        if "snap" in exc:
            out["snap_excitation"] = exc["snap"].tolist()
    else:
        d = ident.rho.shape[1]
        axes = [np.linspace(lo, hi, GRID_POINTS_ND) for lo, hi in ident.rho_range]
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
        out["rho"] = mesh.tolist()
        out["theta"], out["theta_std"] = {}, {}
        for c in on_rho:
            m, sd = ident.theta(c, mesh, return_std=True)
            out["theta"][c], out["theta_std"][c] = m.tolist(), sd.tolist()
    out.update({
        "hyperparameters": est.hyperparameters(),
        "log_marginal_likelihood": est.log_marginal_likelihood_physical(),
        "solver": est.solver,
        "n": int(n if n is not None else ident.processing.sample_index.size),
        "method": {**ident.processing.to_dict(), "rounding_step": ident.rounding_step},
        "fit_quality": fit_quality(ident),
    })
    # bounded cost: the basis is capped (256 functions per dimension, 4096 for a tensor basis, 256 for a
    # length-scale grid); say so when a cap, not the data, set its size
    caps = {}
    for b in est.blocks:
        if b.basis is not None and isinstance(b.kernel, SquaredExponential):
            rr = np.asarray(est.rho_range_, dtype=float) if est.rho_range_ is not None else None
            want = None
            if rr is not None:
                ell = b.kernel.length_scale if rr.ndim == 1 else b.kernel.length_scales
                want = (HilbertBasis.for_data(rr, float(ell), accuracy=est.accuracy, max_M=10**6).M if rr.ndim == 1
                        else None)
            caps[b.name] = {"basis_functions": int(b.basis.M),
                            "capped": bool(want is not None and want > b.basis.M)}
    if ident.mixture is not None:
        caps["length_scale_grid_capped"] = bool(ident.mixture.capped)
    out["limits"] = caps
    if ident.mixture is not None:
        out[f"{ident.mixture.term}_length_scale_posterior"] = {
            "length_scale": ident.mixture.length_scales.tolist(), "weight": ident.mixture.weights.tolist()}
    out["model"] = model.to_dict()
    return out


def progress_steps(n_experiments: int) -> int:
    """How many times :func:`identify` calls its ``progress`` on a record of ``n_experiments``."""
    return int(n_experiments) + 1
