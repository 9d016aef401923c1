"""Identification from noisy closed-loop data (paper Remarks 7 and 8).

The regressor ``d2y/dt2`` of the snap parameter is a second derivative of the
measured position.  White position noise of standard deviation ``sigma``
becomes, after the three-point stencil, noise of standard deviation
``sqrt(6) sigma / Ts^2`` in the regressor (Remark 7), and in closed loop the
same noise reaches the force ``u`` through the controller (Remark 8).  The
equation error of the model is then

    w - [theta_v int(y) + theta_a y + theta_3 y''] = -theta_a n - theta_3 n'' + ...,

which is correlated with the regressors themselves (``n`` sits in ``y``, ``n''``
in ``y''``): an errors-in-variables problem whose least-squares (and kernel)
estimate is biased.

Methods in this module (the two identifiers return :class:`lpvff.identification.IdentifiedFeedforward`):

:func:`identify_lowpass` (recommended default)
    the *same* zero-phase Butterworth low-pass ``L`` applied to ``w`` and to ``y``
    (the model is linear in ``y`` and ``L`` commutes with integration and
    differentiation, so ``L w = sum theta_i L phi_i`` up to the slow variation of
    theta(rho(t))), followed by decimation to the filter's bandwidth so that
    the residual is close to white at the new rate and the Gaussian-process
    posterior band is not overconfident.  The cutoff follows
    :func:`choose_cutoff` from the measured noise level.
:func:`identify_filtered_output`
    the paper's Remark 7 literally: only ``y`` is low-passed before it is
    differentiated; ``w`` and all samples are kept.
:func:`average_periods`
    repeated experiments: averaging ``R`` periods divides the noise variance by
    ``R`` before any of the above.
:func:`lpvff.iv.identify_iv`
    instrumental variables built from the noise-free reference (the paper's suggestion
    for Remark 8), on the raw measurement.

The filtered identifiers integrate the snap kernel's length scale out of the posterior
(:func:`lpvff.estimator.integrate_length_scale`) instead of plugging in its most likely
value: where the record hardly accelerates that value is poorly determined, and the
plugged-in band is too narrow.  :class:`IdentificationExperiment` is a reference that
excites theta_snap over the whole range; :func:`prior_bias` separates the part of an
estimate's bias that the prior causes.

:func:`noise_std` estimates ``sigma`` from the record itself; :func:`noise_study`
repeats the benchmark's identification experiment over noise realisations and
summarises bias, spread and the coverage of the 95 % band (book chapter 6).
"""
from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from . import signals
from .errors import DataError
from .estimator import KernelEstimator, integrate_length_scale
from .identification import IdentifiedFeedforward, default_kernels, paper_regressors
from .kernels import ConstantKernel, SquaredExponential


# ------------------------------------------------------------------ noise level
def noise_std(y, order: int = 4) -> float:
    """Standard deviation of white measurement noise in ``y`` from its ``order``-th differences.

    For white noise the ``k``-th difference has variance ``C(2k, k) sigma^2``; a
    smooth signal contributes ``Ts^k y^(k)``, negligible for a sampled motion
    record at ``k = 4``.  The median absolute deviation makes the estimate
    insensitive to the few samples where the trajectory's snap jumps.
    """
    y = np.asarray(y, dtype=float)
    if y.ndim != 1 or y.size < order + 10:
        raise DataError(f"noise_std needs a 1-D record of at least {order + 10} samples")
    d = np.diff(y, order)
    mad = np.median(np.abs(d - np.median(d)))
    return float(1.482602218505602 * mad / np.sqrt(comb(2 * order, order)))


def choose_cutoff(t, y, sigma: float | None = None, *, snr: float = 100.0, fmin: float = 2.0,
                  fmax_fraction: float = 0.4, bands_per_octave: int = 3) -> float:
    """Cutoff [Hz] where the measured acceleration spectrum falls to ``snr`` times the noise floor.

    The noise floor of the second difference of white noise is
    ``S_n(f) = 2 sigma^2 Ts (4 sin^2(pi f Ts) / Ts^2)^2`` (one-sided); the signal
    spectrum is the periodogram of the measured ``y''``.  Both are summed over
    fractional-octave bands (``bands_per_octave``), so the gaps between the
    harmonics of a periodic or long record do not matter.  The cutoff is the
    lower edge of the first band (from ``fmin`` up) whose measured power is below
    ``snr`` times the noise power in that band, clipped to
    ``[fmin, fmax_fraction * fs]``: above it the regressor is mostly noise.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    Ts = signals.sample_time(t)
    fs = 1 / Ts
    sigma = noise_std(y) if sigma is None else float(sigma)
    fmax = fmax_fraction * fs
    if not 0 < fmin < fmax:
        raise DataError(f"fmin {fmin:g} Hz must lie between 0 and {fmax:g} Hz")
    a = signals.second_derivative(t, y - y[0])[1:-1]
    win = np.hanning(a.size)
    spec = np.abs(np.fft.rfft(a * win)) ** 2 * 2 * Ts / np.sum(win**2)
    f = np.fft.rfftfreq(a.size, Ts)
    floor = 2 * sigma**2 * Ts * (4 * np.sin(np.pi * f * Ts) ** 2 / Ts**2) ** 2
    edges = fmin * 2.0 ** (np.arange(0, 64) / bands_per_octave)
    edges = edges[edges <= fmax]
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (f >= lo) & (f < hi)
        if sel.any() and spec[sel].sum() < snr * floor[sel].sum():
            return float(lo)
    return float(fmax)


# ------------------------------------------------------- consistent low-pass
RAW_NOISE_LIMIT = 1e-3
"""Below this ratio of acceleration noise to acceleration RMS the record is used unfiltered."""

MIN_FIT_SAMPLES = 40
"""Decimation never leaves fewer samples than this (a short record keeps a denser grid)."""


def _decimation(Ts: float, cutoff: float) -> int:
    return max(1, int(np.floor(1 / (2 * cutoff * Ts))))


def lowpass_regressors(t, y, w, cutoff: float, order: int = 4):
    """``L w`` and the regressors of ``L y`` for one zero-phase Butterworth ``L``."""
    y = np.asarray(y, dtype=float)
    dev = signals.lowpass(t, y - y[0], cutoff, order)
    wf = signals.lowpass(t, np.asarray(w, dtype=float), cutoff, order)
    reg = {"velocity": signals.integral(t, dev), "acceleration": dev,
           "snap": signals.second_derivative(t, dev)}
    return wf, reg


def _check(t, u, y, rho):
    t, u, y, rho = (np.asarray(a, dtype=float) for a in (t, u, y, rho))
    if not (t.ndim == u.ndim == y.ndim == rho.ndim == 1) or not (t.size == u.size == y.size == rho.size):
        raise DataError("t, u, y and rho must be 1-D arrays of equal length (one realisation)")
    if t.size < 50:
        raise DataError(f"record too short for noisy identification: {t.size} samples")
    return t, u, y, rho


def noisy_kernels(rho) -> dict:
    """:func:`lpvff.identification.default_kernels` plus a constant ``offset`` term.

    The regressors measure ``y`` from its first sample ``y[0]``, which carries a
    noise sample: ``theta_a (y[0] - y0)`` is a constant error in ``w`` that, at
    ``sigma = 1e-6`` m, is a few per cent of the snap term.  A constant
    regressor with a constant kernel absorbs it.
    """
    ks = default_kernels(rho)
    ks["offset"] = ConstantKernel(1e-6, (1e-16, 1e6))
    return ks


LENGTH_SCALE_GRID = 13
"""Grid points of log(length scale) over its bounds when the snap length scale is integrated out."""


def _fit(rho, reg, w, *, solver, kernels, n_restarts, random_state, rho_range=None, integrate=True):
    reg = dict(reg)
    kernels = kernels or noisy_kernels(rho)
    if "offset" in kernels:
        reg["offset"] = np.ones_like(np.asarray(w, dtype=float))
    # the estimator's default floor (1e-12 of mean(w^2)) is above the residual of a
    # filtered record at sigma <= 1e-7 m: lower it so the noise level is estimated
    est = KernelEstimator(kernels, solver=solver, noise_variance=1e-4, noise_variance_bounds=(1e-20, 10.0),
                          n_restarts=n_restarts, random_state=random_state)
    est.fit(rho, reg, w)
    rr = rho_range or (float(rho.min()), float(rho.max()))
    mixture = None
    if integrate and isinstance(est.kernels.get("snap"), SquaredExponential):
        # the snap length scale is poorly determined where the record hardly accelerates:
        # integrate it out rather than plug in its most likely value (chapter 6)
        mixture = integrate_length_scale(est, rho, reg, w, "snap", n_grid=LENGTH_SCALE_GRID)
    return IdentifiedFeedforward(est, rr, w, reg, mixture)


def identify_lowpass(t, u, y, rho, *, cutoff: float | None = None, sigma: float | None = None,
                     decimate: bool = True, spacing: float = 1.0, edge: float = 1.0, w=None, order: int = 4,
                     solver: str = "scalable", integrate: bool = True,
                     kernels: dict | None = None, n_restarts: int = 2, random_state: int = 0
                     ) -> IdentifiedFeedforward:
    """Identify with ``w`` and ``y`` filtered by the same zero-phase low-pass, then decimated.

    ``cutoff`` [Hz] defaults to :func:`choose_cutoff` (with ``sigma`` from
    :func:`noise_std` unless given).  When the noise that differentiation puts into
    ``y''`` is below ``RAW_NOISE_LIMIT`` of its RMS (an effectively noise-free
    record), nothing is filtered and the raw Procedure 1 is used.  With ``decimate`` every ``q``-th sample is
    kept, ``q = floor(fs / (2 cutoff))``, so the new Nyquist frequency is the
    cutoff: the filtered equation error is then nearly white and the kernel
    estimator's white-noise model (hence its posterior band) holds; ``spacing``
    scales ``q``.  Kernels default to :func:`noisy_kernels` (the paper's plus a
    constant offset term for the noisy first sample ``y[0]``), and the noise
    variance may go down to ``1e-20`` of ``mean(w^2)``.  The cutoff, the
    decimation factor and the fitted sample indices are stored on the result
    (``.cutoff``, ``.decimation``, ``.sample_index``); ``.w``, ``.regressors`` and the
    estimator's residual refer to those filtered samples.  ``edge`` periods of the
    cutoff are dropped at each end (the filter's start-up transients).  With
    ``integrate`` (default) the snap length scale is integrated out
    (:func:`lpvff.estimator.integrate_length_scale`): ``.theta`` then comes from
    ``.mixture``, while ``.estimator`` holds the marginal-likelihood fit.
    """
    t, u, y, rho = _check(t, u, y, rho)
    w = signals.double_integral(t, u) if w is None else np.asarray(w, dtype=float)
    Ts = signals.sample_time(t)
    if cutoff is None:
        sigma = noise_std(y) if sigma is None else float(sigma)
        # noise in the snap regressor relative to its signal: the three-point stencil turns
        # white position noise sigma into sqrt(6) sigma / Ts^2 of acceleration noise
        acc = signals.second_derivative(t, y - y[0])[1:-1]
        rel = np.sqrt(6) * sigma / Ts**2 / max(float(np.sqrt(np.mean(acc**2))), 1e-300)
        if rel < RAW_NOISE_LIMIT:
            # differentiating the record costs nothing: no filter, Procedure 1 on every sample
            # (with the estimator's numerical noise floor)
            from .identification import identify
            model = identify(t, u, y, rho, method="raw", solver=solver, w=w, kernels=kernels,
                             n_restarts=n_restarts, random_state=random_state)
            model.cutoff, model.decimation = None, 1
            model.sample_index = np.arange(t.size)
            return model
        cutoff = choose_cutoff(t, y, sigma)
    if not 0 < cutoff < 0.5 / Ts:
        raise DataError(f"cutoff {cutoff:g} Hz must lie between 0 and the Nyquist frequency {0.5 / Ts:g} Hz")
    wf, reg = lowpass_regressors(t, y, w, cutoff, order)
    q = max(1, int(round(spacing * _decimation(Ts, cutoff)))) if decimate else 1
    # drop the filter's edge transients (``edge`` periods of the cutoff at each end, where
    # filtering does not commute with the integral and the derivative of the regressors;
    # a record that starts and ends at rest loses no information), then keep every q-th
    trim = max(1, int(np.ceil(edge / (cutoff * Ts))))
    trim = min(trim, max(1, (t.size - 2 * MIN_FIT_SAMPLES) // 2))
    q = min(q, max(1, (t.size - 2 * trim) // MIN_FIT_SAMPLES))   # short record: keep enough samples
    keep = np.arange(trim, t.size - trim)[::q]
    model = _fit(rho[keep], {k: v[keep] for k, v in reg.items()}, wf[keep], solver=solver,
                 kernels=kernels, n_restarts=n_restarts, random_state=random_state,
                 rho_range=(float(rho.min()), float(rho.max())), integrate=integrate)
    model.cutoff, model.decimation = float(cutoff), int(q)
    model.sample_index = keep          # samples of the record that were fitted
    return model


def identify_filtered_output(t, u, y, rho, *, cutoff: float | None = None, sigma: float | None = None,
                             solver: str = "scalable", kernels=None, n_restarts: int = 2,
                             random_state: int = 0) -> IdentifiedFeedforward:
    """The paper's Remark 7 literally: low-pass ``y`` only, keep ``w`` and all samples."""
    t, u, y, rho = _check(t, u, y, rho)
    w = signals.double_integral(t, u)
    if cutoff is None:
        cutoff = choose_cutoff(t, y, sigma)
    reg = paper_regressors(t, y, cutoff)
    model = _fit(rho, reg, w, solver=solver, kernels=kernels, n_restarts=n_restarts,
                 random_state=random_state)
    model.cutoff, model.decimation = float(cutoff), 1
    model.sample_index = np.arange(t.size)
    return model


# -------------------------------------------------------- where a bias comes from
def clean_target(model, plant=None) -> np.ndarray:
    """The fitted samples' ``w`` had the record been explained exactly by the true parameters.

    ``sum_i theta_i(rho) phi_i`` over the paper's three terms with the regressors the
    model was fitted to (so with their noise, filtering and decimation) and the true
    ``theta_i`` of ``plant`` (default: the benchmark's).
    """
    from .plant import TwoMassSpringDamper
    plant = plant or TwoMassSpringDamper()
    est = model.estimator
    th = plant.theta(est.rho_)
    return sum(th[k] * np.asarray(model.regressors[k], dtype=float) for k in ("velocity", "acceleration", "snap"))


def prior_bias(model, rho, plant=None) -> np.ndarray:
    """Relative error of theta_snap on ``rho`` that the prior alone causes, at the model's hyperparameters.

    The posterior mean is linear in ``w``: applied to :func:`clean_target` (no
    equation error at all) it differs from the truth only by the regularisation
    (smoothing) bias of the Gaussian-process prior.  The rest of the estimate's
    bias is the noise's: errors in the variables and closed-loop correlation
    (Remarks 7 and 8).
    """
    from .plant import TwoMassSpringDamper
    plant = plant or TwoMassSpringDamper()
    rho = np.asarray(rho, dtype=float)
    mean = model.posterior.predict_for(clean_target(model, plant), "snap", rho)
    return mean / plant.theta_snap(rho) - 1


# ------------------------------------------------------------ repeated periods
def average_periods(*arrays):
    """Average each ``(R, N)`` array over its R periods (repeated identical experiments)."""
    out = []
    for a in arrays:
        a = np.asarray(a, dtype=float)
        if a.ndim != 2:
            raise DataError("average_periods expects (R, N) arrays, one row per period")
        out.append(a.mean(axis=0))
    return out[0] if len(out) == 1 else tuple(out)


# ------------------------------------------------------------------ the study
def _naive(t, u, y, rho, **kw):
    from .identification import identify
    return identify(t, u, y, rho, method="raw", n_restarts=kw.get("n_restarts", 2))


METHODS = {
    "naive": "identify(t, u, y, rho, method=\"raw\"): raw second difference of y",
    "filtered_output": "paper Remark 7: zero-phase low-pass of y only (w and all samples kept)",
    "lowpass": "same low-pass on w and y, decimated to the cutoff (recommended)",
    "lowpass_full": "same low-pass on w and y, all samples kept (no decimation)",
    "lowpass_plugin": "'lowpass' with the most likely snap length scale plugged in (not integrated out)",
    "iv": "instrumental variables from the reference, raw y, whitened equations (lpvff.iv)",
    "averaged": "10 repeated periods averaged, then 'lowpass'",
}
PERIODS = 10
"""Periods averaged by the ``averaged`` method."""


@dataclass
class NoiseStudy:
    """Estimates of repeated noisy experiments: ``estimates[(method, sigma)]`` -> dict of arrays."""

    rho: np.ndarray
    theta_snap: np.ndarray            # true theta_snap on rho
    theta_acceleration: float
    sigmas: tuple
    methods: tuple
    estimates: dict

    def merged(self, other: "NoiseStudy") -> "NoiseStudy":
        """Both studies' estimates in one (same rho grid)."""
        if not np.array_equal(self.rho, other.rho):
            raise DataError("studies on different rho grids cannot be merged")
        methods = self.methods + tuple(m for m in other.methods if m not in self.methods)
        sigmas = tuple(sorted(set(self.sigmas) | set(other.sigmas)))
        return NoiseStudy(self.rho, self.theta_snap, self.theta_acceleration, sigmas, methods,
                          {**self.estimates, **other.estimates})

    def summary(self) -> list:
        """One row per (method, sigma): errors, bias, spread and coverage of the 95 % band."""
        rows = []
        for m in self.methods:
            for s in self.sigmas:
                if (m, s) not in self.estimates:
                    continue
                e = self.estimates[(m, s)]
                rel = e["snap"] / self.theta_snap - 1
                inside = np.abs(e["snap"] - self.theta_snap) <= 1.96 * e["snap_std"]
                rmse = np.sqrt(np.mean((e["snap"] - self.theta_snap) ** 2, axis=0))
                rows.append(dict(
                    method=m, sigma=s, fits=int(rel.shape[0]),
                    theta3_max_error=float(np.max(np.abs(rel))),
                    theta3_median_error=float(np.median(np.max(np.abs(rel), axis=1))),
                    theta3_bias=float(np.max(np.abs(rel.mean(axis=0)))),
                    theta3_prior_bias=float(np.max(np.abs(e["prior_bias"].mean(axis=0)))),
                    theta3_spread=float(np.max(rel.std(axis=0))) if rel.shape[0] > 1 else float("nan"),
                    acceleration_max_error=float(np.max(np.abs(e["acceleration"] / self.theta_acceleration - 1))),
                    coverage=float(inside.mean()),
                    band_ratio=float(np.median(e["snap_std"].mean(axis=0) / rmse)),
                    cutoff=float(np.median(e["cutoff"])) if np.all(np.isfinite(e["cutoff"])) else float("nan"),
                ))
        return rows


@dataclass(frozen=True)
class IdentificationExperiment:
    """A reference that accelerates all over the rho range: moves between equally spaced waypoints.

    theta_snap(rho) is informed only where the reference accelerates (``phi_snap = y''``).
    The benchmark's single 0.2 -> 0.8 m move accelerates near its ends only, so in the
    cruise phase (rho about 0.4 - 0.6) the estimate is carried by the prior; this
    experiment goes out and back in 0.15 m steps, so every part of the range sees
    acceleration and deceleration (book chapter 6).  Sample time, bounds and
    controller are the benchmark's (``base``); ``dwell`` [s] is the rest before, between
    and after the moves.  It has the attributes :func:`simulate_noisy` uses.
    """

    waypoints: tuple = (0.2, 0.35, 0.5, 0.65, 0.8, 0.65, 0.5, 0.35, 0.2)
    dwell: float = 0.1
    base: object = None

    @property
    def settings(self):
        from .benchmark import BenchmarkSettings
        return self.base or BenchmarkSettings()

    Ts = property(lambda self: self.settings.Ts)
    substeps = property(lambda self: self.settings.substeps)
    controller = property(lambda self: self.settings.controller)

    def trajectory(self):
        from .trajectory import multi_move
        return multi_move(self.waypoints, self.settings.bounds, Ts=self.Ts, dwell=self.dwell)

    @property
    def n_samples(self) -> int:
        return int(round(self.trajectory().duration / self.Ts)) + 1


def simulate_noisy(sigma: float, realisations: int, seed: int = 0, settings=None):
    """Closed-loop benchmark records (feedback only) with white position noise, all realisations at once."""
    from .benchmark import BenchmarkSettings
    from .simulation import simulate
    s = settings or BenchmarkSettings()
    rng = np.random.default_rng(seed)
    noise = sigma * rng.standard_normal((realisations, s.n_samples))
    return simulate(s.trajectory(), None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, noise=noise)


def _fit_method(method, t, u, y, rho, n_restarts, r=None):
    if method == "naive":
        return _naive(t, u, y, rho, n_restarts=n_restarts)
    if method == "filtered_output":
        return identify_filtered_output(t, u, y, rho, n_restarts=n_restarts)
    if method == "lowpass":
        return identify_lowpass(t, u, y, rho, n_restarts=n_restarts)
    if method == "lowpass_full":
        return identify_lowpass(t, u, y, rho, decimate=False, n_restarts=n_restarts)
    if method == "lowpass_plugin":
        return identify_lowpass(t, u, y, rho, integrate=False, n_restarts=n_restarts)
    if method == "iv":
        from .iv import identify_iv
        return identify_iv(t, u, y, rho, r, n_restarts=n_restarts)
    raise DataError(f"unknown method {method!r}; choose from {sorted(METHODS)}")


def noise_study(sigmas=(1e-8, 1e-7, 1e-6), realisations: int = 20, methods=tuple(METHODS), *,
                seed: int = 0, rho=None, n_restarts: int = 0, settings=None) -> NoiseStudy:
    """Identify theta on ``realisations`` noisy benchmark records per noise level and method.

    The ``averaged`` method uses the same records in groups of :data:`PERIODS`
    (``realisations // PERIODS`` fits).  ``n_restarts`` is passed to the estimator
    (0: start only from the default hyperparameters).  ``settings`` is the experiment:
    the benchmark's single move (:class:`lpvff.benchmark.BenchmarkSettings`, default) or an
    :class:`IdentificationExperiment`.  Each fit also stores :func:`prior_bias`.
    """
    from .plant import TwoMassSpringDamper
    rho = np.linspace(0.25, 0.75, 51) if rho is None else np.asarray(rho, dtype=float)
    plant = TwoMassSpringDamper()
    for m in methods:
        if m not in METHODS:
            raise DataError(f"unknown method {m!r}; choose from {sorted(METHODS)}")
    estimates = {}
    for k, sigma in enumerate(sigmas):
        d = simulate_noisy(sigma, realisations, seed=seed + k, settings=settings)
        for m in methods:
            if m == "averaged":
                G = realisations // PERIODS
                if G < 1:
                    raise DataError(f"the averaged method needs at least {PERIODS} realisations")
                sl = [slice(i * PERIODS, (i + 1) * PERIODS) for i in range(G)]
                records = [(d.u[s].mean(0), d.y[s].mean(0)) for s in sl]
                fit = lambda u, y: identify_lowpass(d.t, u, y, d.rho, n_restarts=n_restarts)
            else:
                records = [(d.u[i], d.y[i]) for i in range(realisations)]
                fit = lambda u, y, m=m: _fit_method(m, d.t, u, y, d.rho, n_restarts, d.r)
            snap, sd, acc, fc, pb, ell = [], [], [], [], [], []
            for u, y in records:
                model = fit(u, y)
                mu, st = model.theta("snap", rho, return_std=True)
                snap.append(mu)
                sd.append(st)
                pb.append(prior_bias(model, rho, plant))
                ell.append(model.estimator.hyperparameters().get("snap_length_scale", np.nan))
                acc.append(model.theta_acceleration)
                c = getattr(model, "cutoff", None)
                fc.append(np.nan if c is None else float(c))
            estimates[(m, sigma)] = dict(snap=np.array(snap), snap_std=np.array(sd), prior_bias=np.array(pb),
                                         length_scale=np.array(ell),
                                         acceleration=np.array(acc), cutoff=np.array(fc))
    return NoiseStudy(rho, plant.theta_snap(rho), plant.m1 + plant.m2, tuple(sigmas), tuple(methods), estimates)


def _table_rows(study: NoiseStudy, digits: int):
    g = f".{digits}g"
    head = ["method", "sigma [m]", "fits", "th3 max err", "median", "bias", "prior bias", "spread",
            "th_a max err", "coverage", "sd/rmse", "cutoff [Hz]"]
    body = []
    for r in study.summary():
        body.append([r["method"], f"{r['sigma']:.0e}", str(r["fits"]), f"{r['theta3_max_error']:{g}}",
                     f"{r['theta3_median_error']:{g}}", f"{r['theta3_bias']:{g}}", f"{r['theta3_prior_bias']:{g}}",
                     f"{r['theta3_spread']:{g}}",
                     f"{r['acceleration_max_error']:.1g}", f"{r['coverage']:.2f}", f"{r['band_ratio']:.2f}",
                     "-" if not np.isfinite(r["cutoff"]) else f"{r['cutoff']:{g}}"])
    return head, body


def summary_table(study: NoiseStudy, digits: int = 3) -> str:
    """The summary as a Markdown table (numbers to ``digits`` significant digits)."""
    head, body = _table_rows(study, digits)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def summary_text(study: NoiseStudy, digits: int = 2) -> str:
    """The summary as an aligned plain-text table."""
    head, body = _table_rows(study, digits)
    width = [max(len(x) for x in col) for col in zip(head, *body)]
    fmt = lambda row: "  ".join(x.rjust(w) if k else x.ljust(w) for k, (x, w) in enumerate(zip(row, width)))
    return "\n".join([fmt(head), "  ".join("-" * w for w in width)] + [fmt(r) for r in body])


def plot_study(study: NoiseStudy, path=None):
    """Worst-case error of theta_snap against sigma per method, and the bands of one record."""
    import matplotlib.pyplot as plt
    rows = study.summary()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    ax = axes[0]
    for m in study.methods:
        r = [x for x in rows if x["method"] == m]
        ax.loglog([x["sigma"] for x in r], [x["theta3_max_error"] for x in r], "o-", label=f"{m} (worst)")
    ax.axhline(0.03, color="grey", ls=":", lw=1)
    ax.axhline(0.10, color="grey", ls="--", lw=1)
    ax.set_xlabel(r"noise std $\sigma$ [m]")
    ax.set_ylabel(r"max$_\rho$ |rel. error| of $\theta_{snap}$")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax = axes[1]
    s = study.sigmas[len(study.sigmas) // 2]
    rho = study.rho
    for m, c in (("lowpass_full", "C3"), ("lowpass", "C2")):
        if (m, s) not in study.estimates:
            continue
        e = study.estimates[(m, s)]
        rel, band = e["snap"][0] / study.theta_snap - 1, 1.96 * e["snap_std"][0] / study.theta_snap
        ax.plot(rho, 100 * rel, color=c, label=f"{m}, record 1")
        ax.fill_between(rho, 100 * (rel - band), 100 * (rel + band), color=c, alpha=0.2)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel(r"$\rho$ [m]")
    ax.set_ylabel(r"rel. error of $\theta_{snap}$ [%]")
    ax.set_title(rf"$\sigma$ = {s:.0e} m, 95 % bands", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def plot_bias_profiles(studies: dict, sigma: float, method: str = "lowpass", path=None):
    """Bias over rho against the band, one panel per experiment (``{title: NoiseStudy}``).

    Solid: mean relative error of theta_snap over the fits (the shared bias); dashed: the
    part the prior alone causes (:func:`prior_bias`); shaded: the mean 95 % band; thin
    lines: the individual fits.
    """
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(studies), figsize=(5 * len(studies), 3.6), sharey=True, squeeze=False)
    for ax, (title, st) in zip(axes[0], studies.items()):
        e = st.estimates[(method, sigma)]
        rel = 100 * (e["snap"] / st.theta_snap - 1)
        band = 100 * 1.96 * e["snap_std"].mean(axis=0) / st.theta_snap
        ax.plot(st.rho, rel.T, color="0.75", lw=0.6)
        ax.fill_between(st.rho, -band, band, color="C0", alpha=0.2, label="mean 95 % band")
        ax.plot(st.rho, rel.mean(axis=0), color="C3", lw=2, label="bias (mean of fits)")
        ax.plot(st.rho, 100 * e["prior_bias"].mean(axis=0), color="k", ls="--", lw=1.5,
                label="prior's part")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel(r"$\rho$ [m]")
        ax.set_title(title, fontsize=9)
    axes[0, 0].set_ylabel(r"rel. error of $\theta_{snap}$ [%]")
    axes[0, 0].legend(fontsize=8, loc="lower center")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def tracking_rms(model, settings=None) -> float:
    """RMS tracking error of the benchmark move with ``model``'s dynamic-LPV feedforward (noise-free run)."""
    from .benchmark import BenchmarkSettings
    from .simulation import simulate
    s = settings or BenchmarkSettings()
    ff = model.feedforwards(s.rho_bar)["dynamic_lpv"]
    return simulate(s.trajectory(), ff, controller=s.controller, Ts=s.Ts, substeps=s.substeps).rms_error()
