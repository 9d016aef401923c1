"""Procedure 1 of the paper: identify the dynamic-LPV feedforward from closed-loop data.

In ``w = iint u dt^2`` the model of the contract (paper eq. 23a with ``y`` for ``r``):

    w = theta_velocity * int(y - y0) + theta_acceleration * (y - y0) + theta_snap(rho) * d2y/dt2

``y0 = y(t0)``: a record that starts at rest at a position ``y0`` has
``w(t0) = theta_acceleration y0`` and ``w'(t0) = theta_velocity y0`` in the model,
while the computed double integral starts at zero; measuring ``y`` and its
integral from ``y0`` removes exactly that mismatch (for constant velocity and
acceleration parameters).

Kernels: constant (all-ones) kernels for the velocity and acceleration parameters
and a squared-exponential kernel in rho for the snap parameter (Section 5.2),
hyperparameters by marginal likelihood.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import signals
from .errors import LpvffError
from .estimator import KernelEstimator
from .feedforward import ParameterFunction, paper_feedforwards
from .kernels import ConstantKernel, SquaredExponential

TERMS = ("velocity", "acceleration", "snap")


def paper_regressors(t, y, cutoff: float | None = None) -> dict:
    """Regressors ``psi_i y`` of eq. (23a): ``int(y - y0)``, ``y - y0`` and ``d2y/dt2``."""
    y = np.asarray(y, dtype=float)
    ys = signals.lowpass(t, y, cutoff)
    dev = y - y[0]
    return {
        "velocity": signals.integral(t, dev),
        "acceleration": dev,
        "snap": signals.second_derivative(t, ys),
    }


def default_kernels(rho) -> dict:
    """Constant kernels for velocity and acceleration, SE in rho for snap (normalised units)."""
    span = float(np.ptp(rho))
    return {
        "velocity": ConstantKernel(1e-2, (1e-14, 1e6)),
        "acceleration": ConstantKernel(1.0, (1e-14, 1e6)),
        "snap": SquaredExponential(1e-6, span / 2, (1e-16, 1e4), (span / 50, 20 * span)),
    }


@dataclass
class IdentifiedFeedforward:
    """Result of :func:`identify`: the fitted estimator and the parameters it implies."""

    estimator: KernelEstimator
    rho_range: tuple
    w: np.ndarray = field(repr=False)
    regressors: dict = field(repr=False)
    mixture: object = field(default=None, repr=False)   # LengthScaleMixture, when the length scale is integrated out

    @property
    def posterior(self):
        """What ``theta`` comes from: the length-scale mixture if there is one, else the estimator."""
        return self.mixture if self.mixture is not None else self.estimator

    def theta(self, name: str, rho, derivative: int = 0, return_std: bool = False):
        return self.posterior.predict(name, rho, derivative, return_std)

    @property
    def theta_velocity(self) -> float:
        return float(self.theta("velocity", [self.rho_range[0]])[0])

    @property
    def theta_acceleration(self) -> float:
        return float(self.theta("acceleration", [self.rho_range[0]])[0])

    def snap_function(self) -> ParameterFunction:
        """theta_snap(rho) with its derivatives from the representer theorem."""
        post = self.posterior
        return ParameterFunction(lambda rho, d: post.predict("snap", rho, d))

    def feedforwards(self, rho_bar: float = 0.5) -> dict:
        return paper_feedforwards(self.theta_velocity, self.theta_acceleration, self.snap_function(), rho_bar)

    def grid(self, n: int = 101) -> np.ndarray:
        return np.linspace(*self.rho_range, n)


METHODS = ("lowpass", "raw")


def identify(t, u, y, rho, *, method: str = "lowpass", solver: str = "scalable", w=None,
             cutoff: float | None = None, kernels: dict | None = None, n_restarts: int = 2,
             random_state: int = 0) -> IdentifiedFeedforward:
    """Identify ``theta_velocity``, ``theta_acceleration`` and ``theta_snap(rho)`` from a record.

    ``method="lowpass"`` (default, robust to measurement noise; book chapter 6) filters
    ``w`` and ``y`` with the same zero-phase low-pass, its cutoff chosen from the
    record's noise level, and decimates to the filter's bandwidth: see
    :func:`lpvff.noise.identify_lowpass`.  ``method="raw"`` is Procedure 1 literally:
    every sample, ``y''`` by central differences (``cutoff`` [Hz] optionally low-passes
    ``y`` before it is differentiated).  ``w`` may be given (e.g. the simulator's
    exact double integral); otherwise it is :func:`lpvff.signals.double_integral` of ``u``.
    """
    if method == "lowpass":
        from .noise import identify_lowpass   # noise builds on this module

        return identify_lowpass(t, u, y, rho, cutoff=cutoff, w=w, solver=solver, kernels=kernels,
                                n_restarts=n_restarts, random_state=random_state)
    if method != "raw":
        raise LpvffError(f"method must be one of {METHODS}, got {method!r}")
    t = np.asarray(t, dtype=float)
    rho = np.asarray(rho, dtype=float)
    w = signals.double_integral(t, u) if w is None else np.asarray(w, dtype=float)
    reg = paper_regressors(t, y, cutoff)
    est = KernelEstimator(kernels or default_kernels(rho), solver=solver, noise_variance=1e-6,
                          n_restarts=n_restarts, random_state=random_state)
    est.fit(rho, reg, w)
    return IdentifiedFeedforward(est, (float(rho.min()), float(rho.max())), w, reg)


WEAK_EXCITATION = 0.1
"""Where the snap information density is below this fraction of its peak, theta_snap rests on the prior."""


def snap_excitation(model: IdentifiedFeedforward, rho_grid, width: float | None = None) -> np.ndarray:
    """Information density of the data about ``theta_snap`` along rho, relative to its peak.

    ``sum_n K(rho_n - rho) phi_snap[n]^2`` over the fitted samples (binned to the grid) with a Gaussian window
    ``K`` of standard deviation ``width`` (default 1/15 of the data's rho range): the
    curvature that the data add to the log-likelihood of ``theta_snap(rho)``.
    ``theta_snap`` is informed only where the record accelerates; where this is below
    :data:`WEAK_EXCITATION` the estimate is an interpolation by the prior and its band is
    not to be trusted (book chapter 6).
    """
    grid = np.asarray(rho_grid, dtype=float)
    rho = np.asarray(model.estimator.rho_, dtype=float)
    phi2 = np.asarray(model.regressors["snap"], dtype=float) ** 2
    h = float(width) if width is not None else max(float(np.ptp(rho)), 1e-12) / 15
    # O(N): the samples' phi^2 summed into the grid's cells, then smoothed over the grid
    edges = np.concatenate([[-np.inf], (grid[1:] + grid[:-1]) / 2, [np.inf]])
    cells = np.bincount(np.searchsorted(edges, rho, side="right") - 1, weights=phi2, minlength=grid.size)
    dens = np.exp(-0.5 * ((grid[:, None] - grid[None, :]) / h) ** 2) @ cells
    return dens / dens.max() if dens.max() > 0 else dens


def identify_record(record, solver: str = "scalable") -> dict:
    """The ``identify`` command: fit a :class:`~lpvff.dataio.Record` and return the contract's JSON.

    Beyond the contract's keys: ``theta_std`` (posterior standard deviations on the grid),
    ``snap_excitation`` (:func:`snap_excitation`) and ``method`` (the noise handling chosen:
    ``lowpass`` with its cutoff and decimation, or ``raw``, and the measured noise level) and,
    when the snap length scale was integrated out, ``snap_length_scale_posterior``.
    """
    from .noise import noise_std

    model = identify(record.t, record.u, record.y, record.rho, solver=solver)
    rho = model.grid(101)
    est = model.estimator
    cutoff = getattr(model, "cutoff", None)
    out = {
        "rho": rho.tolist(),
        "theta": {
            "velocity": np.full(rho.size, model.theta_velocity).tolist(),
            "acceleration": np.full(rho.size, model.theta_acceleration).tolist(),
            "snap": model.theta("snap", rho).tolist(),
        },
        "theta_std": {name: model.theta(name, rho, return_std=True)[1].tolist() for name in TERMS},
        "snap_excitation": snap_excitation(model, rho).tolist(),
        "method": {"name": "raw" if cutoff is None else "lowpass", "cutoff_hz": cutoff,
                   "decimation": int(getattr(model, "decimation", 1)),
                   "fitted_samples": int(est.N_), "noise_std": noise_std(record.y)},
        "hyperparameters": est.hyperparameters(),
        "log_marginal_likelihood": est.log_marginal_likelihood_physical(),
        "solver": solver,
        "n": int(record.n),
    }
    if model.mixture is not None:
        # theta and theta_std above come from the mixture over the snap length scale
        out["snap_length_scale_posterior"] = {"length_scale": model.mixture.length_scales.tolist(),
                                              "weight": model.mixture.weights.tolist()}
    return out
