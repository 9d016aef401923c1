"""Instrumental variables from the reference: the paper's suggestion for closed-loop noise (Remark 8).

With the measured position ``y = y_true + n`` in the regressors, the equation error of the
model in ``w`` is ``e = -(theta_a n + theta_snap(rho) n'' + theta_v int n)``: it sits inside
the regressors, and least squares (and its kernel-regularised form) is biased towards zero
(errors in variables; :mod:`lpvff.studies.noise_study`).  Instruments are signals correlated with the
noise-free regressors but not with ``n`` (Soderstrom and Stoica 1989): built here from the
reference ``r``, which the noise does not reach.

Instruments.  ``x_0 = r - r_0`` and ``n_filters`` cascaded causal first-order low-passes of
it (corner ``filter_hz``): together they span the closed-loop response of the position to
the reference closely.  Each ``x_k`` gets the model's own features, ``int x_k``, ``x_k`` and
``x_k'' b_j(rho)`` with a Hilbert basis ``b_j`` fixed from half the rho range, plus a constant:
``Z`` (N x K), ``K`` two to three times the number of weights.

Equations.  With ``U`` an orthonormal basis of ``range(Z)`` the projected model
``U^T w = U^T H a + U^T e`` is consistent, but ``U^T e`` is not white:
``Cov(U^T e) = sigma^2 U^T L L^T U`` with ``L = theta_a I + diag(theta_snap(rho)) D2`` (``D2``
the second-difference matrix of :func:`lpvff.signals.second_derivative`).  Whitening with the
Cholesky factor ``C^T C = U^T L L^T U`` gives ``K`` equations with white errors of variance
``sigma^2`` (the optimal weighting for these instruments).  ``L`` needs the parameters: an
unweighted first pass supplies them.  The equations are fitted by the package's own
:class:`~lpvff.gp.estimator.KernelEstimator` (its ``operator``), so the Gaussian-process prior on
``theta_snap(rho)``, its marginal-likelihood hyperparameters and its band carry over.
"""
from __future__ import annotations

import numpy as np
from scipy import linalg, sparse

from lpvff import signals
from lpvff.gp.basis import HilbertBasis
from lpvff.data.io import constant_value
from lpvff.errors import DataError
from lpvff.gp.estimator import KernelEstimator, integrate_length_scale
from lpvff.identification.identify import (LENGTH_SCALE_GRID, NUISANCE, Identification, Processing, default_kernels,
                                           nuisance_kernel, paper_regressors)
from lpvff.gp.threads import limits_blas
from lpvff.model.spec import ModelSpec, force_integral

MIN_IV_SAMPLES = 50
"""Fewest samples of a record for instrumental variables (a shorter one is refused as too short)."""


def reference_instruments(t, r, n_filters: int = 3, filter_hz: float = 3.0) -> list:
    """``r - r[0]`` and ``n_filters`` cascaded causal first-order low-passes of it (corner ``filter_hz``)."""
    xs = [np.asarray(r, dtype=float) - float(r[0])]
    for _ in range(int(n_filters)):
        xs.append(signals.causal_lowpass(t, xs[-1], filter_hz))
    return xs


def instrument_matrix(t, rho, xs, basis: HilbertBasis) -> np.ndarray:
    """``Z``: for every instrument signal its velocity and acceleration features, its snap feature
    times each basis function of rho, each column scaled to unit RMS; and one constant column."""
    cols = [np.ones((len(t), 1))]
    B = basis(np.asarray(rho, dtype=float))
    for x in xs:
        f = paper_regressors(t, x)
        cols += [f["velocity"][:, None], f["acceleration"][:, None], f["snap"][:, None] * B]
    Z = np.hstack(cols)
    rms = np.sqrt(np.mean(Z**2, axis=0))
    return Z / np.where(rms > 0, rms, 1.0)


def _whitening(U, theta_a: float, theta_snap_on_data, Ts: float) -> np.ndarray:
    """``C^-T U^T`` with ``C^T C = U^T L L^T U``, ``L = theta_a I + diag(theta_snap) D2``."""
    N = U.shape[0]
    Lt = theta_a * sparse.identity(N) + signals.second_derivative_matrix(N, Ts).T @ sparse.diags(theta_snap_on_data)
    V = Lt @ U
    C = linalg.cholesky(V.T @ V, lower=False)
    return linalg.solve_triangular(C, U.T, trans="T")


@limits_blas
def identify_iv(t, u, y, rho, r, *, n_filters: int = 3, filter_hz: float = 3.0, weighting: str = "gls",
                kernels: dict | None = None, integrate: bool = True, n_restarts: int = 0,
                random_state: int = 0, rcond: float = 1e-10) -> Identification:
    """Identify ``theta_v``, ``theta_a`` and ``theta_snap(rho)`` by instrumental variables from ``r``.

    The measured ``y`` is used raw (no filter): the instruments remove the noise's
    correlation with the regressors.  ``weighting="gls"`` whitens the instrument equations
    with the equation-error model (default; the band is then honest), ``"none"`` is the plain
    projection (two-stage least squares with an i.i.d. noise model, whose band is not).
    Kernels default to the paper's (:func:`lpvff.identification.identify.default_kernels`) plus a constant
    nuisance offset; with ``integrate`` the snap length scale is integrated out as in
    :func:`lpvff.identification.identify.identify`.  The result's processing is ``"iv"``; its
    ``decimation`` is 1 and every sample is fitted.
    """
    t, u, y, rho, r = (np.asarray(a, dtype=float) for a in (t, u, y, rho, r))
    if not (t.ndim == u.ndim == y.ndim == rho.ndim == r.ndim == 1) or len({a.size for a in (t, u, y, rho, r)}) != 1:
        raise DataError("t, u, y, rho and r must be 1-D arrays of equal length (one realisation)")
    if t.size < MIN_IV_SAMPLES:
        raise DataError(f"record too short for instrumental variables: {t.size} samples (at least {MIN_IV_SAMPLES})")
    if weighting not in ("gls", "none"):
        raise DataError(f"weighting must be 'gls' or 'none', got {weighting!r}")
    if constant_value(r) is not None:
        raise DataError("the reference r does not move: it cannot serve as an instrument")
    Ts = signals.sample_time(t)
    w = force_integral(t, u, 2)          # the trapezoid, as identify's default
    reg = paper_regressors(t, y)
    reg[NUISANCE] = np.ones(t.size)
    spec = ModelSpec.paper()
    kernels = dict(kernels or {**default_kernels(rho, spec), NUISANCE: nuisance_kernel()})
    basis = HilbertBasis.for_data(rho, float(np.ptp(rho)) / 2, accuracy=2.0)
    Z = instrument_matrix(t, rho, reference_instruments(t, r, n_filters, filter_hz), basis)
    U, s, _ = linalg.svd(Z, full_matrices=False, check_finite=False)
    U = U[:, s > rcond * s[0]]

    def fit(T, kernels, sn2):
        est = KernelEstimator(kernels, noise_variance=sn2, noise_variance_bounds=(1e-30, 1e3), solver="scalable",
                              n_restarts=n_restarts, random_state=random_state, operator=lambda A, T=T: T @ A)
        return est.fit(rho, reg, w)

    est = fit(U.T, kernels, 1e-4)
    if weighting == "gls":
        T = _whitening(U, float(est.predict("acceleration", rho[:1])[0]), est.predict("snap", rho), Ts)
        # whitened equations have error variance sigma^2: start the noise variance there
        sn2 = max(signals.noise_std(y) ** 2 / np.mean((T @ w) ** 2), 1e-30)
        est = fit(T, {b.name: b.kernel for b in est.blocks}, sn2)
    mixture = integrate_length_scale(est, rho, reg, w, "snap", n_grid=LENGTH_SCALE_GRID) if integrate else None
    proc = Processing("iv", None, 1, signals.noise_std(y), np.arange(t.size), equations=int(U.shape[1]),
                      samples=t.size)
    return Identification(spec, est, mixture, proc, (float(rho.min()), float(rho.max())), rho, w, reg)
