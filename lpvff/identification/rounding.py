"""The rounding noise of a coarse DAC in the posterior band (issue 18).

A drive's DAC puts out ``u`` on a grid of step ``q``; the record holds the rounded force. Its
rounding error ``e`` (at most ``q / 2``) enters the data as ``w + M e``, with ``M`` the chain from
the force samples to the fitted rows of ``w``: the n-fold integral of each experiment
(:func:`~lpvff.model.spec.force_integral`), the zero-phase low-pass, the rows kept. The posterior mean
is linear in the fitted ``w``, ``a = A H^T w`` in weight space (``A`` the posterior covariance of the
weights over the noise variance, ``H`` the features), so the rounding moves the weights by
``A H^T M e``. With the standard model of rounding noise (white, uniform on ``[-q/2, q/2]``, variance
``q^2 / 12``; Widrow and Kollar 2008) the weights' covariance gains

    (q^2 / 12) A (M^T H)^T (M^T H) A^T,

which :func:`with_rounding_noise` adds to the estimators the band comes from (the fit, and the
components of a length-scale mixture that carry weight). ``M^T H`` is computed by
the chain's adjoint, experiment by experiment, on the columns of ``H``: the rows scattered back, the
low-pass applied again (a zero-phase filter is symmetric; it differs from its transpose only within
the filter's reach of an experiment's ends, which identify does not fit), and the integral's
transpose (trapezoids summed backwards, with the transpose of its end correction).
``tests/test_rounding.py`` compares it with the chain's dense matrix.

The model is an approximation where ``u`` changes by less than a step from one sample to the next
(at rest the rounding error stays put); book chapter 6 measures the coverage it gives.
"""
from __future__ import annotations

import copy
import dataclasses

import numpy as np

from lpvff import signals
from lpvff.errors import LpvffError
from lpvff.identification.identify import IdentifyOptions, Identification, fitted_parts

__all__ = ["with_rounding_noise", "chain_adjoint", "integral_adjoint", "rounding_covariance"]


def _trapezoid_adjoint(Ts: float, Z: np.ndarray) -> np.ndarray:
    """The transpose of :func:`lpvff.signals.integral` (cumulative trapezoids from zero) on the
    columns of ``Z``: ``(T^T z)_0 = Ts/2 sum_{n>0} z_n``, ``(T^T z)_k = Ts (z_k / 2 + sum_{n>k} z_n)``."""
    tail = np.zeros_like(Z)
    tail[:-1] = np.cumsum(Z[:0:-1], axis=0)[::-1]          # sum over n > k
    out = Ts * tail
    out[1:] += Ts / 2 * Z[1:]
    out[0] = Ts / 2 * tail[0]
    return out


def _gradient_adjoint(Ts: float, Z: np.ndarray) -> np.ndarray:
    """The transpose of ``np.gradient(., Ts, edge_order=2)`` (central differences, second-order
    one-sided ends) on the columns of ``Z``."""
    out = np.zeros_like(Z)
    inner = Z[1:-1] / (2 * Ts)
    out[2:] += inner
    out[:-2] -= inner
    for k, c in ((0, -3), (1, 4), (2, -1)):
        out[k] += c * Z[0] / (2 * Ts)
    for k, c in ((-1, 3), (-2, -4), (-3, 1)):
        out[k] += c * Z[-1] / (2 * Ts)
    return out


def _less_first(Z: np.ndarray) -> np.ndarray:
    """The transpose of ``x -> x - x[0]``: ``z`` with the sum of ``z`` taken from its first row."""
    out = Z.copy()
    out[0] -= Z.sum(axis=0)
    return out


def integral_adjoint(t, Z, n: int) -> np.ndarray:
    """The transpose of the n-fold integral of :func:`lpvff.model.spec.nfold_integral` (no held steps)
    on the columns of ``Z``. That integral is trapezoids ``T`` with the Euler-Maclaurin end
    correction: ``T u - c (g - g_0)`` for n = 1 and ``T (T u - c (g - g_0)) - c (u - u_0)`` for
    n = 2, with ``g`` the gradient of ``u`` and ``c = Ts^2 / 12``."""
    Ts = signals.sample_time(t)
    c = Ts**2 / 12
    Z = np.asarray(Z, dtype=float)
    if n == 1:
        return _trapezoid_adjoint(Ts, Z) - c * _gradient_adjoint(Ts, _less_first(Z))
    if n == 2:
        TZ = _trapezoid_adjoint(Ts, Z)
        return _trapezoid_adjoint(Ts, TZ) - c * _gradient_adjoint(Ts, _less_first(TZ)) - c * _less_first(Z)
    raise LpvffError(f"integrations must be 1 or 2, got {n}")


def chain_adjoint(t, Z, cutoff: float | None, n: int, order: int = 4) -> np.ndarray:
    """``M^T Z`` for one experiment: ``Z`` (samples x columns) holds values at the fitted rows (zero
    elsewhere); ``M`` is the n-fold integral of the force followed by the low-pass at ``cutoff``
    (None: not filtered)."""
    Z = np.asarray(Z, dtype=float)
    if cutoff is not None:
        Z = signals.lowpass(t, Z, cutoff, order)
    return integral_adjoint(t, Z, n)


def _grams(ests, rows_of, t, parts, cutoff, n, order, path: str = "auto") -> list:
    """``(M^T H)^T (M^T H) = H^T (M M^T) H`` of each estimator of ``ests`` (normalised features),
    summed over the experiments.  An experiment with fewer fitted rows than the estimators have
    columns gets ``M M^T`` (fitted rows x fitted rows, by the adjoint on the unit vectors of its rows;
    experiments of the same length and rows share it), a longer one ``M^T H`` on all the
    estimators' columns at once (``path`` "rows" or "columns" forces one way, for the tests)."""
    for est in ests:
        if not est.all_weights_:
            raise LpvffError("the rounding noise is added to weight-space fits only (solver 'scalable')")
    Hs = [est.linear_smoother()[0] for est in ests]
    H = np.hstack(Hs)
    P = H.shape[1]
    blocks, c0 = [], 0
    for h in Hs:
        blocks.append(slice(c0, c0 + h.shape[1]))
        c0 += h.shape[1]
    grams = [np.zeros((b.stop - b.start, b.stop - b.start)) for b in blocks]
    last_key, K = None, None
    for s, (rows, keep) in zip(parts, rows_of):
        if rows.size == 0:
            continue
        m = s.stop - s.start
        if path == "rows" or (path == "auto" and keep.size <= P):
            key = (m, signals.sample_time(t[s]), keep.tobytes())
            if key != last_key:
                E = np.zeros((m, keep.size))
                E[keep, np.arange(keep.size)] = 1.0
                Y = chain_adjoint(t[s], E, cutoff, n, order)
                last_key, K = key, Y.T @ Y
            for g, b in zip(grams, blocks):
                Hb = H[rows, b]
                g += Hb.T @ K @ Hb
        else:
            Z = np.zeros((m, P))
            Z[keep] = H[rows]
            Y = chain_adjoint(t[s], Z, cutoff, n, order)
            for g, b in zip(grams, blocks):
                g += Y[:, b].T @ Y[:, b]
    return grams


def _rows(ident: Identification, parts):
    """Per experiment (part): the positions in the fitted rows, and the rows within the experiment."""
    idx = np.asarray(ident.processing.sample_index)
    out = []
    for s in parts:
        rows = np.flatnonzero((idx >= s.start) & (idx < s.stop))
        out.append((rows, idx[rows] - s.start))
    return out


def _carrying(ident: Identification) -> list:
    """The estimators whose band the identification reports: its estimator, and the components of its
    length-scale mixture that carry weight."""
    if ident.mixture is None:
        return [ident.estimator]
    return [ident.estimator] + ident.mixture.active_components


def rounding_covariance(ident: Identification, t, y, experiment, q: float, order: int | None = None) -> list:
    """The weights' covariance that rounding noise of step ``q`` adds, ``(q^2 / 12) A (M^T H)^T (M^T H)
    A^T``, for each estimator the band comes from (the identification's estimator, then the
    length-scale mixture's components that carry weight), in the estimators' normalised units."""
    p = ident.processing
    if p.noise_model != "w":
        raise LpvffError("the rounding noise is added for the noise model 'w' only")
    if p.batches:
        raise LpvffError("the rounding noise is not added to a fit in batches")
    order = IdentifyOptions().order if order is None else int(order)
    t = np.asarray(t, dtype=float)
    parts, _ = fitted_parts(t, np.asarray(y, dtype=float), experiment)
    rows_of = _rows(ident, parts)
    if sum(r.size for r, _ in rows_of) != p.sample_index.size:
        raise LpvffError("the record does not match the identification's fitted rows")
    cutoff = p.cutoff_hz if p.method == "lowpass" else None
    ests = _carrying(ident)
    out = []
    for est, G in zip(ests, _grams(ests, rows_of, t, parts, cutoff, ident.spec.integrations, order)):
        _, A = est.linear_smoother()               # the posterior mean's weights: a = A H^T w
        out.append(q**2 / 12 / est.w_scale_**2 * (A @ G @ A.T))
    return out


def with_rounding_noise(ident: Identification, t, y, experiment, q: float, order: int | None = None) -> Identification:
    """The identification with the rounding noise of a DAC of step ``q`` in its band: the weight
    covariance of each estimator the band comes from widened by :func:`rounding_covariance` (the
    mean is unchanged), and ``rounding_step`` set to ``q``.  ``t, y, experiment`` are the record the
    identification was fitted to (its experiments and their splits are found again from them)."""
    if not q > 0:
        raise LpvffError(f"the DAC step must be positive, got {q}")
    extra = rounding_covariance(ident, t, y, experiment, q, order)
    widened = {}
    for est, add in zip(_carrying(ident), extra):
        out = copy.copy(est)
        out.weight_cov_ = est.weight_cov_ + add
        widened[id(est)] = out
    if ident.mixture is None:
        return dataclasses.replace(ident, estimator=widened[id(ident.estimator)], rounding_step=float(q))
    comps = [widened.get(id(c), c) for c in ident.mixture.components]
    return dataclasses.replace(ident, estimator=widened[id(ident.estimator)],
                               mixture=dataclasses.replace(ident.mixture, components=comps),
                               rounding_step=float(q))
