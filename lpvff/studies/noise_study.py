"""The noise study of book chapter 6: repeated noisy closed-loop experiments, bias, spread and coverage.

The regressor ``d2y/dt2`` of the snap parameter is a second derivative of the measured position:
white position noise of standard deviation ``sigma`` becomes noise of ``sqrt(6) sigma / Ts^2`` in
the regressor (Remark 7), and in closed loop the same noise reaches the force through the
controller (Remark 8).  The identifiers that handle it are in :mod:`lpvff.identification.identify`
(``method="lowpass"``, the default, and ``"filtered_output"``) and :mod:`lpvff.identification.iv`; this module
repeats the benchmark's identification over noise realisations and summarises what they do:

:class:`IdentificationExperiment`  a reference that excites theta_snap over the whole rho range;
:func:`simulate_noisy`             closed-loop records with white position noise;
:func:`prior_bias`                 the part of an estimate's bias that the prior alone causes;
:func:`noise_study`                bias, spread and coverage of the 95 % band per method and level.

Book chapter 6 writes the Monte Carlo loop and the summary out in its cells and checks them
against :meth:`NoiseStudy.summary`; its figures are drawn there, from the arrays it computes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpvff.studies.benchmark import BenchmarkSettings
from lpvff.errors import DataError
from lpvff.identification.identify import identify
from lpvff.identification.iv import identify_iv
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, multi_move


# -------------------------------------------------------- where a bias comes from
def clean_target(model, plant=None) -> np.ndarray:
    """The fitted samples' ``w`` had the record been explained exactly by the true parameters.

    ``sum_i theta_i(rho) phi_i`` over the paper's three terms with the regressors the
    model was fitted to (so with their noise, filtering and decimation) and the true
    ``theta_i`` of ``plant`` (default: the benchmark's).
    """
    plant = plant or TwoMassSpringDamper()
    th = plant.theta(model.rho)
    return sum(th[k] * np.asarray(model.regressors[k], dtype=float) for k in ("velocity", "acceleration", "snap"))


def prior_bias(model, rho, plant=None) -> np.ndarray:
    """Relative error of theta_snap on ``rho`` that the prior alone causes, at the model's hyperparameters.

    The posterior mean is linear in ``w``: applied to :func:`clean_target` (no
    equation error at all) it differs from the truth only by the regularisation
    (smoothing) bias of the Gaussian-process prior.  The rest of the estimate's
    bias is the noise's: errors in the variables and closed-loop correlation
    (Remarks 7 and 8).
    """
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
METHODS = {
    "naive": "identify(..., method=\"raw\"): raw second difference of y",
    "filtered_output": "paper Remark 7: zero-phase low-pass of y only (w and all samples kept)",
    "lowpass": "same low-pass on w and y, decimated to the cutoff (recommended)",
    "lowpass_full": "same low-pass on w and y, all samples kept (no decimation)",
    "lowpass_plugin": "'lowpass' with the most likely snap length scale plugged in (not integrated out)",
    "iv": "instrumental variables from the reference, raw y, whitened equations (lpvff.identification.iv)",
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
    acceleration and deceleration (book chapter 6).  Sample time and
    controller are the benchmark's (``base``); ``dwell`` [s] is the rest before, between
    and after the moves.  It has the attributes :func:`simulate_noisy` uses.

    The experiment has its own trajectory ``bounds`` (v 0.5 m/s, a 1 m/s^2, j 4 m/s^3,
    snap 16 m/s^4): an identification experiment is designed to excite, and need not share
    the evaluation move's snap bound, which :class:`BenchmarkSettings` calibrates on the
    paper's LTI figure (2.553 m/s^4, a far gentler move).  ``bounds=None`` takes the base's.
    """

    waypoints: tuple = (0.2, 0.35, 0.5, 0.65, 0.8, 0.65, 0.5, 0.35, 0.2)
    dwell: float = 0.1
    base: object = None
    bounds: object = Bounds(0.5, 1.0, 4.0, 16.0)

    @property
    def settings(self):
        return self.base or BenchmarkSettings()

    Ts = property(lambda self: self.settings.Ts)
    substeps = property(lambda self: self.settings.substeps)
    controller = property(lambda self: self.settings.controller)

    def trajectory(self):
        return multi_move(self.waypoints, self.settings.bounds if self.bounds is None else self.bounds,
                          Ts=self.Ts, dwell=self.dwell)

    @property
    def n_samples(self) -> int:
        return int(round(self.trajectory().duration / self.Ts)) + 1


def simulate_noisy(sigma: float, realisations: int, seed: int = 0, settings=None):
    """Closed-loop benchmark records (feedback only) with white position noise, all realisations at once."""
    s = settings or BenchmarkSettings()
    rng = np.random.default_rng(seed)
    noise = sigma * rng.standard_normal((realisations, s.n_samples))
    return simulate(s.trajectory(), None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, noise=noise)


def _fit_method(method, t, u, y, rho, n_restarts, r=None):
    if method == "naive":
        return identify(t, u, y, rho, method="raw", n_restarts=n_restarts)
    if method == "filtered_output":
        return identify(t, u, y, rho, method="filtered_output", n_restarts=n_restarts)
    if method == "lowpass":
        return identify(t, u, y, rho, n_restarts=n_restarts)
    if method == "lowpass_full":
        return identify(t, u, y, rho, decimate=False, n_restarts=n_restarts)
    if method == "lowpass_plugin":
        return identify(t, u, y, rho, integrate=False, n_restarts=n_restarts)
    if method == "iv":
        return identify_iv(t, u, y, rho, r, n_restarts=n_restarts)
    raise DataError(f"unknown method {method!r}; choose from {sorted(METHODS)}")


def noise_study(sigmas=(1e-8, 1e-7, 1e-6), realisations: int = 20, methods=tuple(METHODS), *,
                seed: int = 0, rho=None, n_restarts: int = 0, settings=None) -> NoiseStudy:
    """Identify theta on ``realisations`` noisy benchmark records per noise level and method.

    The ``averaged`` method uses the same records in groups of :data:`PERIODS`
    (``realisations // PERIODS`` fits).  ``n_restarts`` is passed to the estimator
    (0: start only from the default hyperparameters).  ``settings`` is the experiment:
    the benchmark's single move (:class:`lpvff.studies.benchmark.BenchmarkSettings`, default) or an
    :class:`IdentificationExperiment`.  Each fit also stores :func:`prior_bias`.
    """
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
                fit = lambda u, y: identify(d.t, u, y, d.rho, n_restarts=n_restarts)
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
                c = model.processing.cutoff_hz
                fc.append(np.nan if c is None else float(c))
            estimates[(m, sigma)] = dict(snap=np.array(snap), snap_std=np.array(sd), prior_bias=np.array(pb),
                                         length_scale=np.array(ell),
                                         acceleration=np.array(acc), cutoff=np.array(fc))
    return NoiseStudy(rho, plant.theta_snap(rho), plant.m1 + plant.m2, tuple(sigmas), tuple(methods), estimates)
