"""Kernels for scheduling-dependent feedforward parameters theta_i(rho).

Modelled on scikit-learn's ``gaussian_process.kernels``: every kernel keeps its
hyperparameters in log space (``theta``) with log-space ``bounds``, returns its
gradient with respect to ``theta`` on request, and can be cloned with new values.
Two extras that the feedforward needs:

* derivative kernels ``d^a/drho^a d^b/drho'^b k(rho, rho')`` (``dx=a, dy=b``), so the
  representer theorem gives theta', theta'' (and their variances) exactly;
* the spectral density ``S(omega)`` of stationary kernels, used by the reduced-rank
  (Hilbert-space) solver in :mod:`lpvff.estimator`.

Paper eq. (19) is :class:`SquaredExponential`.  The paper calls the kernel of a
constant parameter "identity"; an identity matrix would make theta(rho) white
noise in time.  A constant parameter theta(rho) = theta has covariance
``E[theta(rho) theta(rho')] = sigma^2`` for every pair, i.e. the all-ones matrix
times sigma^2: :class:`ConstantKernel`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _hermite_prob(n: int, z: np.ndarray) -> np.ndarray:
    """Probabilists' Hermite polynomial He_n(z) (recurrence He_{n+1} = z He_n - n He_{n-1})."""
    h0, h1 = np.ones_like(z), z
    if n == 0:
        return h0
    for k in range(1, n):
        h0, h1 = h1, z * h1 - k * h0
    return h1


@dataclass(frozen=True)
class Hyperparameter:
    name: str
    value: float
    bounds: tuple[float, float]

    def __post_init__(self):
        lo, hi = self.bounds
        if not (0 < lo <= hi):
            raise ValueError(f"bounds of hyperparameter {self.name} must satisfy 0 < low <= high")
        if not (lo * (1 - 1e-9) <= self.value <= hi * (1 + 1e-9)):   # exp(log(x)) round-off
            raise ValueError(f"hyperparameter {self.name}={self.value:g} outside its bounds {self.bounds}")


class Kernel:
    """Base class: a positive semi-definite covariance function of a scalar rho."""

    hyperparameters: tuple[Hyperparameter, ...] = ()
    stationary = True

    @property
    def theta(self) -> np.ndarray:
        """Log of the hyperparameter values."""
        return np.log([h.value for h in self.hyperparameters])

    @property
    def bounds(self) -> np.ndarray:
        """Log-space bounds, shape (n_hyperparameters, 2)."""
        return np.log([h.bounds for h in self.hyperparameters]).reshape(-1, 2)

    @property
    def names(self) -> list[str]:
        return [h.name for h in self.hyperparameters]

    def clone_with_theta(self, theta) -> "Kernel":
        raise NotImplementedError

    def __call__(self, X, Y=None, eval_gradient=False, dx=0, dy=0):
        raise NotImplementedError

    def diag(self, X, d=0):
        """Variance of the d-th derivative at each X (diagonal of k^(d,d)(X, X))."""
        return np.diag(self(X, X, dx=d, dy=d)).copy()

    def spectral_density(self, omega, eval_gradient=False):
        raise NotImplementedError(f"{type(self).__name__} has no spectral density")

    def get_params(self) -> dict:
        return {h.name: h.value for h in self.hyperparameters}


class ConstantKernel(Kernel):
    """``k(rho, rho') = sigma^2``: a parameter that does not depend on rho."""

    def __init__(self, variance: float = 1.0, variance_bounds=(1e-12, 1e12)):
        self.variance = float(variance)
        self.variance_bounds = tuple(variance_bounds)
        self.hyperparameters = (Hyperparameter("variance", self.variance, self.variance_bounds),)

    def clone_with_theta(self, theta):
        return ConstantKernel(float(np.exp(theta[0])), self.variance_bounds)

    def __call__(self, X, Y=None, eval_gradient=False, dx=0, dy=0):
        X = np.atleast_1d(np.asarray(X, dtype=float))
        Y = X if Y is None else np.atleast_1d(np.asarray(Y, dtype=float))
        value = self.variance if (dx == 0 and dy == 0) else 0.0
        K = np.full((X.size, Y.size), value)
        if eval_gradient:
            return K, K[:, :, None].copy()
        return K

    def __repr__(self):
        return f"ConstantKernel(variance={self.variance:.4g})"


class SquaredExponential(Kernel):
    """``k(rho, rho') = sigma^2 exp(-(rho - rho')^2 / (2 l^2))`` (paper eq. 19)."""

    def __init__(self, variance: float = 1.0, length_scale: float = 1.0,
                 variance_bounds=(1e-12, 1e12), length_scale_bounds=(1e-3, 1e3)):
        self.variance = float(variance)
        self.length_scale = float(length_scale)
        self.variance_bounds = tuple(variance_bounds)
        self.length_scale_bounds = tuple(length_scale_bounds)
        self.hyperparameters = (
            Hyperparameter("variance", self.variance, self.variance_bounds),
            Hyperparameter("length_scale", self.length_scale, self.length_scale_bounds),
        )

    def clone_with_theta(self, theta):
        return SquaredExponential(float(np.exp(theta[0])), float(np.exp(theta[1])),
                                  self.variance_bounds, self.length_scale_bounds)

    def __call__(self, X, Y=None, eval_gradient=False, dx=0, dy=0):
        """Kernel matrix of ``d^dx/dX^dx d^dy/dY^dy k(X, Y)``; gradient w.r.t. log hyperparameters.

        With ``z = (X - Y)/l`` and ``g = exp(-z^2/2)``:
        ``d^a_X d^b_Y k = sigma^2 (-1)^a l^{-(a+b)} He_{a+b}(z) g``.
        """
        X = np.atleast_1d(np.asarray(X, dtype=float))
        Y = X if Y is None else np.atleast_1d(np.asarray(Y, dtype=float))
        ell = self.length_scale
        z = (X[:, None] - Y[None, :]) / ell
        g = np.exp(-0.5 * z**2)
        n = dx + dy
        He = _hermite_prob(n, z)
        K = self.variance * (-1) ** dx * ell ** (-n) * He * g
        if not eval_gradient:
            return K
        # d/dlog(l) of l^{-n} He_n(z) g(z) with dz/dlog(l) = -z, using He_n' = n He_{n-1}:
        dHe = n * _hermite_prob(n - 1, z) if n > 0 else np.zeros_like(z)
        dK_dlogl = self.variance * (-1) ** dx * ell ** (-n) * g * (-n * He - z * dHe + z**2 * He)
        return K, np.stack([K, dK_dlogl], axis=-1)

    def spectral_density(self, omega, eval_gradient=False):
        """``S(omega) = sigma^2 sqrt(2 pi) l exp(-l^2 omega^2 / 2)`` and its log-hyperparameter gradient."""
        omega = np.asarray(omega, dtype=float)
        ell = self.length_scale
        S = self.variance * np.sqrt(2 * np.pi) * ell * np.exp(-0.5 * (ell * omega) ** 2)
        if not eval_gradient:
            return S
        return S, np.stack([S, S * (1 - (ell * omega) ** 2)], axis=-1)

    def __repr__(self):
        return f"SquaredExponential(variance={self.variance:.4g}, length_scale={self.length_scale:.4g})"
