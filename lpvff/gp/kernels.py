"""Kernels for scheduling-dependent feedforward parameters theta_i(rho).

Modelled on scikit-learn's ``gaussian_process.kernels``: every kernel keeps its
hyperparameters in log space (``theta``) with log-space ``bounds``, returns its
gradient with respect to ``theta`` on request, and can be cloned with new values.
Two extras that the feedforward needs:

* derivative kernels ``d^a/drho^a d^b/drho'^b k(rho, rho')`` (``dx=a, dy=b``), so the
  representer theorem gives theta', theta'' (and their variances) exactly;
* the spectral density ``S(omega)`` of stationary kernels, used by the reduced-rank
  (Hilbert-space) solver in :mod:`lpvff.gp.estimator`.

A scheduling variable of several dimensions is an array ``rho`` of shape ``(N, d)``.
:class:`SquaredExponential` then takes one length scale per dimension (ARD); derivative
orders become multi-indices ``dx = (a_1, ..., a_d)`` (the order in each dimension), and the
kernel, being a product over dimensions, has the product of the 1-D derivative formulas as
its derivative kernels.  A scalar rho of shape ``(N,)`` with an int order ``dx = k`` is the
1-D case, unchanged.

Paper eq. (19) is :class:`SquaredExponential`.  The paper calls the kernel of a
constant parameter "identity"; an identity matrix would make theta(rho) white
noise in time.  A constant parameter theta(rho) = theta has covariance
``E[theta(rho) theta(rho')] = sigma^2`` for every pair, i.e. the all-ones matrix
times sigma^2: :class:`ConstantKernel`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpvff.gp.basis import TrigBasis


def _hermite_prob(n: int, z: np.ndarray) -> np.ndarray:
    """Probabilists' Hermite polynomial He_n(z) (recurrence He_{n+1} = z He_n - n He_{n-1})."""
    h0, h1 = np.ones_like(z), z
    if n < 0:
        raise ValueError(f"Hermite polynomial of negative order {n}")
    if n == 0:
        return h0
    for k in range(1, n):
        h0, h1 = h1, z * h1 - k * h0
    return h1


def _as_points(X, d: int | None = None) -> np.ndarray:
    """Points as an ``(N, d)`` array: ``(N,)`` is N points of one dimension, a scalar is one point."""
    X = np.asarray(X, dtype=float)
    if X.ndim == 0:
        X = X.reshape(1, 1)
    elif X.ndim == 1:
        X = X[:, None]
    elif X.ndim != 2:
        raise ValueError(f"points must have shape (N,) or (N, d), got {X.shape}")
    if d is not None and X.shape[1] != d:
        raise ValueError(f"points have {X.shape[1]} dimension(s), the kernel has {d}")
    return X


def multi_index(order, d: int) -> tuple[int, ...]:
    """A derivative order as a multi-index of d non-negative ints.

    An int ``k`` is ``(k,)`` for d = 1; for d > 1 only ``0`` (no derivative) is accepted as an int.
    """
    if np.ndim(order) == 0:
        k = int(order)
        if k != order or k < 0:
            raise ValueError(f"a derivative order must be a non-negative int, got {order!r}")
        if d == 1:
            return (k,)
        if k == 0:
            return (0,) * d
        raise ValueError(f"a derivative in a rho of {d} dimensions needs a multi-index of {d} orders, got {order!r}")
    idx = tuple(int(a) for a in order)
    if len(idx) != d or any(a < 0 or a != b for a, b in zip(idx, order)):
        raise ValueError(f"a derivative multi-index for {d} dimension(s) must be {d} non-negative ints, got {order!r}")
    return idx


@dataclass(frozen=True)
class Hyperparameter:
    """One positive hyperparameter: its value and its (positive) bounds."""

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
    """Base class: a positive semi-definite covariance function of rho (scalar, or a vector of d entries)."""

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
        """Variance of the d-th derivative at each X (diagonal of k^(d,d)(X, X)); d an int or a multi-index."""
        return np.diag(self(X, X, dx=d, dy=d)).copy()

    def spectral_density(self, omega, eval_gradient=False):
        raise NotImplementedError(f"{type(self).__name__} has no spectral density")

    def get_params(self) -> dict:
        return {h.name: h.value for h in self.hyperparameters}


class ConstantKernel(Kernel):
    """``k(rho, rho') = sigma^2``: a parameter that does not depend on rho (of any dimension)."""

    def __init__(self, variance: float = 1.0, variance_bounds=(1e-12, 1e12)):
        self.variance = float(variance)
        self.variance_bounds = tuple(variance_bounds)
        self.hyperparameters = (Hyperparameter("variance", self.variance, self.variance_bounds),)

    def clone_with_theta(self, theta):
        return ConstantKernel(float(np.exp(theta[0])), self.variance_bounds)

    def __call__(self, X, Y=None, eval_gradient=False, dx=0, dy=0):
        X = _as_points(X)
        Y = X if Y is None else _as_points(Y, X.shape[1])
        d = X.shape[1]
        zero = not any(multi_index(dx, d)) and not any(multi_index(dy, d))
        K = np.full((X.shape[0], Y.shape[0]), self.variance if zero else 0.0)
        if eval_gradient:
            return K, K[:, :, None].copy()
        return K

    def __repr__(self):
        return f"ConstantKernel(variance={self.variance:.4g})"


class SquaredExponential(Kernel):
    """``k(rho, rho') = sigma^2 exp(-sum_i (rho_i - rho'_i)^2 / (2 l_i^2))`` (paper eq. 19 for d = 1).

    ``length_scale`` a float: the paper's kernel; points of shape ``(N,)`` (or ``(N, d)``, then
    isotropic: one length scale for all dimensions).  A sequence of d length scales: one per
    dimension of rho (ARD), points of shape ``(N, d)``.  Hyperparameters (``theta`` = their
    logs): ``variance``, then ``length_scale`` (float) or ``length_scale_1`` ... ``length_scale_d``.
    ``length_scale_bounds`` is one ``(low, high)`` pair for every length scale, or d pairs.
    """

    def __init__(self, variance: float = 1.0, length_scale=1.0,
                 variance_bounds=(1e-12, 1e12), length_scale_bounds=(1e-3, 1e3)):
        self.variance = float(variance)
        self.variance_bounds = tuple(variance_bounds)
        self.ard = np.ndim(length_scale) > 0
        if self.ard:
            ell = np.asarray(length_scale, dtype=float).ravel()
            if ell.size == 0:
                raise ValueError("length_scale needs at least one value")
            self.length_scale = ell
            bounds = np.asarray(length_scale_bounds, dtype=float)
            if bounds.shape == (2,):
                bounds = np.tile(bounds, (ell.size, 1))
            if bounds.shape != (ell.size, 2):
                raise ValueError(f"length_scale_bounds must be one (low, high) pair or {ell.size} pairs, "
                                 f"got shape {bounds.shape}")
            # as given: one pair for all, or one pair per dimension (clone_with_theta passes it on)
            self.length_scale_bounds = (tuple(map(tuple, np.asarray(length_scale_bounds, float).tolist()))
                                        if np.ndim(length_scale_bounds) == 2 else tuple(length_scale_bounds))
            self._bounds_per_dim = [tuple(b) for b in bounds.tolist()]
            ls = tuple(Hyperparameter(f"length_scale_{i + 1}", float(v), b)
                       for i, (v, b) in enumerate(zip(ell, self._bounds_per_dim)))
        else:
            self.length_scale = float(length_scale)
            self.length_scale_bounds = tuple(length_scale_bounds)
            ls = (Hyperparameter("length_scale", self.length_scale, self.length_scale_bounds),)
        self.hyperparameters = (Hyperparameter("variance", self.variance, self.variance_bounds),) + ls

    @property
    def input_dim(self) -> int | None:
        """Number of dimensions of rho (ARD), or None (a single length scale fits any)."""
        return int(self.length_scale.size) if self.ard else None

    @property
    def length_scales(self) -> np.ndarray:
        """The length scales as an array (one entry for a single length scale)."""
        return np.atleast_1d(np.asarray(self.length_scale, dtype=float))

    def clone_with_theta(self, theta):
        theta = np.asarray(theta, dtype=float)
        ell = np.exp(theta[1:]) if self.ard else float(np.exp(theta[1]))
        return SquaredExponential(float(np.exp(theta[0])), ell, self.variance_bounds, self.length_scale_bounds)

    def _ells(self, d: int) -> np.ndarray:
        if self.ard:
            return self.length_scale
        return np.full(d, self.length_scale)

    @staticmethod
    def _factor(z, ell, a, b, with_gradient, scale=1.0):
        """1-D factor ``scale (-1)^a l^{-(a+b)} He_{a+b}(z) g(z)`` and its derivative in log l."""
        n = a + b
        g = np.exp(-0.5 * z**2)
        He = _hermite_prob(n, z)
        f = scale * (-1) ** a * ell ** (-n) * He * g
        if not with_gradient:
            return f, None
        # d/dlog(l) of l^{-n} He_n(z) g(z) with dz/dlog(l) = -z, using He_n' = n He_{n-1}:
        dHe = n * _hermite_prob(n - 1, z) if n > 0 else np.zeros_like(z)
        df = scale * (-1) ** a * ell ** (-n) * g * (-n * He - z * dHe + z**2 * He)
        return f, df

    def __call__(self, X, Y=None, eval_gradient=False, dx=0, dy=0):
        """Kernel matrix of ``d^dx/dX^dx d^dy/dY^dy k(X, Y)``; gradient w.r.t. log hyperparameters.

        Per dimension, with ``z = (X - Y)/l`` and ``g = exp(-z^2/2)``:
        ``d^a_X d^b_Y exp(-z^2/2) = (-1)^a l^{-(a+b)} He_{a+b}(z) g``; the kernel of a
        multi-index ``(a_i), (b_i)`` is sigma^2 times the product of these factors.
        ``X``, ``Y``: ``(N,)`` or ``(N, d)``; ``dx``, ``dy``: an int (d = 1) or multi-indices.
        The gradient has one slice per entry of ``theta`` (variance, then length scale(s)).
        """
        X = _as_points(X, self.input_dim)
        Y = X if Y is None else _as_points(Y, X.shape[1])
        d = X.shape[1]
        a, b = multi_index(dx, d), multi_index(dy, d)
        ells = self._ells(d)
        if d == 1:       # the paper's kernel, same floating-point operations as before the ARD extension
            z = (X[:, 0, None] - Y[None, :, 0]) / ells[0]
            K, dK = self._factor(z, ells[0], a[0], b[0], eval_gradient, scale=self.variance)
            return (K, np.stack([K, dK], axis=-1)) if eval_gradient else K
        factors, dfactors = [], []
        for i in range(d):
            z = (X[:, i, None] - Y[None, :, i]) / ells[i]
            f, df = self._factor(z, ells[i], a[i], b[i], eval_gradient)
            factors.append(f)
            dfactors.append(df)
        K = self.variance * np.prod(factors, axis=0)
        if not eval_gradient:
            return K
        grads = [K]
        per_dim = []
        for i in range(d):
            others = [factors[j] for j in range(d) if j != i]
            rest = np.prod(others, axis=0) if others else 1.0
            per_dim.append(self.variance * rest * dfactors[i])
        if self.ard:
            grads.extend(per_dim)
        else:
            grads.append(np.sum(per_dim, axis=0))
        return K, np.stack(grads, axis=-1)

    def diag(self, X, d=0):
        """Prior variance of the d-th derivative: ``sigma^2 prod_i (2 a_i - 1)!! / l_i^(2 a_i)`` at every X."""
        X = _as_points(X, self.input_dim)
        a = multi_index(d, X.shape[1])
        ells = self._ells(X.shape[1])
        v = self.variance
        for ai, li in zip(a, ells):
            v *= float(np.prod(np.arange(2 * ai - 1, 0, -2))) / li ** (2 * ai)
        return np.full(X.shape[0], v)

    def spectral_density(self, omega, eval_gradient=False):
        """``S(omega) = sigma^2 (2 pi)^(d/2) prod_i l_i exp(-sum_i l_i^2 omega_i^2 / 2)`` and its gradient.

        ``omega``: ``(M,)`` frequencies for d = 1 (what :attr:`HilbertBasis.spectral_points` gives)
        or ``(M, d)`` frequency vectors (:attr:`TensorHilbertBasis.spectral_points`).  For one
        length scale and ``(M, d)`` vectors the kernel is the isotropic one in d dimensions.
        The gradient ``(M, n_theta)`` is with respect to the log hyperparameters.
        """
        omega = np.asarray(omega, dtype=float)
        vector = omega.ndim == 2
        if omega.ndim > 2:
            raise ValueError(f"omega must have shape (M,) or (M, d), got {omega.shape}")
        W = omega if vector else omega[..., None]
        d = W.shape[-1]
        if self.ard and d != self.length_scale.size:
            raise ValueError(f"omega has {d} dimension(s), the kernel has {self.length_scale.size}")
        ells = self._ells(d)
        if d == 1:       # the paper's 1-D density, same floating-point operations as before
            ell, om = ells[0], W[..., 0]
            S = self.variance * np.sqrt(2 * np.pi) * ell * np.exp(-0.5 * (ell * om) ** 2)
            if not eval_gradient:
                return S
            return S, np.stack([S, S * (1 - (ell * om) ** 2)], axis=-1)
        q = (W * ells) ** 2                                   # (M, d): l_i^2 omega_i^2
        S = self.variance * (2 * np.pi) ** (d / 2) * np.prod(ells) * np.exp(-0.5 * np.sum(q, axis=-1))
        if not eval_gradient:
            return S
        if self.ard:
            dl = S[..., None] * (1 - q)
            return S, np.concatenate([S[..., None], dl], axis=-1)
        return S, np.stack([S, S * (d - np.sum(q, axis=-1))], axis=-1)

    def __repr__(self):
        if self.ard:
            ls = ", ".join(f"{v:.4g}" for v in self.length_scale)
            return f"SquaredExponential(variance={self.variance:.4g}, length_scale=[{ls}])"
        return f"SquaredExponential(variance={self.variance:.4g}, length_scale={self.length_scale:.4g})"


class TrigKernel(Kernel):
    """A finite Fourier basis in every dimension of rho (angles in rad), as a kernel.

    The features (:class:`~lpvff.gp.basis.TrigBasis`) are all products over the d dimensions of
    ``1, cos(k rho_j), sin(k rho_j)``, ``k = 1..order``: ``M = (2 order + 1)^d`` of them, with
    independent Gaussian weights of variances ``s_m``.  The kernel is
    ``k(rho, rho') = sum_m s_m b_m(rho) b_m(rho')``; per dimension
    ``cos(kx) cos(ky) + sin(kx) sin(ky) = cos(k (x - y))``, so when cos and sin of an order share a
    variance it is stationary.  Three priors on the ``s_m``, each log-linear in the log
    hyperparameters (``log s = A theta``, which gives the gradients):

    ``prior="product"`` (default): one variance per order and dimension.  ``s_m = sigma^2 prod_j
    v_{j, k_j}`` with ``k_j`` the order of the factor in dimension j (``v_{j, 0} = 1``: the
    constant factor); hyperparameters ``variance`` (sigma^2) and ``ratio_<j>_<k>`` (relative
    variance of order k in dimension j), ``1 + d order`` of them.  The kernel is sigma^2 times the
    product over dimensions of ``1 + sum_k v_jk cos(k delta_j)``.

    ``prior="orders"``: one variance per combination of orders ``(k_1, ..., k_d)``,
    ``variance_<k_1>_..._<k_d>``; ``(order + 1)^d`` of them (stationary).

    ``prior="features"``: one variance per feature, ``variance_<m>`` (automatic relevance
    determination: the evidence may switch off single products, e.g. keep ``sin(rho_1) cos(rho_2)``
    and drop ``cos(rho_1) cos(rho_2)``).  Not stationary in general.

    The estimator fits the kernel in weight space (:meth:`feature_variances`), exactly, with any
    solver; ``__call__`` gives the same kernel (and its derivative kernels) from the features.
    """

    finite_rank = True
    PRIORS = ("product", "orders", "features")

    def __init__(self, order: int = 2, dim: int = 1, variance=1.0, ratios=None,
                 variance_bounds=(1e-12, 1e12), ratio_bounds=(1e-8, 1e4), prior: str = "product"):
        if isinstance(order, bool) or int(order) != order or not 1 <= int(order) <= MAX_TRIG_ORDER:
            raise ValueError(f"the trig kernel's order must be an integer from 1 to {MAX_TRIG_ORDER}, got {order!r}")
        if isinstance(dim, bool) or int(dim) != dim or int(dim) < 1:
            raise ValueError(f"the trig kernel needs a positive number of dimensions, got {dim!r}")
        if prior not in self.PRIORS:
            raise ValueError(f"the trig kernel's prior is one of {', '.join(self.PRIORS)}, got {prior!r}")
        self.order, self.dim, self.prior = int(order), int(dim), prior
        if (2 * self.order + 1) ** self.dim > MAX_TRIG_FEATURES:
            raise ValueError(f"a trig kernel of order {self.order} in {self.dim} dimensions has "
                             f"{(2 * self.order + 1) ** self.dim} features, more than {MAX_TRIG_FEATURES}")
        self.basis = TrigBasis(self.order, self.dim)
        self.variance_bounds = tuple(variance_bounds)
        self.ratio_bounds = tuple(ratio_bounds)
        orders = self.basis.orders                                  # (M, d)
        M = orders.shape[0]
        self.stationary = prior != "features"
        if prior == "product":
            r = np.ones((self.dim, self.order)) if ratios is None else np.asarray(ratios, dtype=float)
            self.ratios = np.broadcast_to(r, (self.dim, self.order)).astype(float).copy()
            self.variance = float(variance)
            hp = [Hyperparameter("variance", self.variance, self.variance_bounds)]
            hp += [Hyperparameter(f"ratio_{j + 1}_{k + 1}", float(self.ratios[j, k]), self.ratio_bounds)
                   for j in range(self.dim) for k in range(self.order)]
            A = np.zeros((M, len(hp)))
            A[:, 0] = 1
            for j in range(self.dim):
                has = orders[:, j] > 0
                A[np.flatnonzero(has), 1 + j * self.order + orders[has, j] - 1] = 1
        else:
            if prior == "orders":
                grid = np.meshgrid(*[np.arange(self.order + 1)] * self.dim, indexing="ij")
                groups = np.stack([x.ravel() for x in grid], axis=1)
                names = ["variance_" + "_".join(map(str, g)) for g in groups]
                member = np.ravel_multi_index(tuple(orders.T), (self.order + 1,) * self.dim)
            else:
                names = [f"variance_{m + 1}" for m in range(M)]
                member = np.arange(M)
            v = np.broadcast_to(np.asarray(variance, dtype=float), (len(names),)).astype(float).copy()
            self.variance, self.ratios = v, None
            hp = [Hyperparameter(n, float(x), self.variance_bounds) for n, x in zip(names, v)]
            A = np.zeros((M, len(hp)))
            A[np.arange(M), member] = 1
        self.hyperparameters = tuple(hp)
        self._A = A
        self.weights_variance = np.exp(A @ self.theta)              # s_m, (M,)

    @property
    def input_dim(self) -> int:
        return self.dim

    def clone_with_theta(self, theta):
        theta = np.asarray(theta, dtype=float)
        if self.prior == "product":
            return TrigKernel(self.order, self.dim, float(np.exp(theta[0])),
                              np.exp(theta[1:]).reshape(self.dim, self.order), self.variance_bounds,
                              self.ratio_bounds, "product")
        return TrigKernel(self.order, self.dim, np.exp(theta), None, self.variance_bounds, self.ratio_bounds,
                          self.prior)

    def feature_variances(self, basis=None, eval_gradient=False):
        """Prior variances ``s`` (M,) of the weights of the features (``basis``, if given, must be
        this kernel's :class:`~lpvff.gp.basis.TrigBasis`) and ``ds/dtheta`` (M, n_theta)."""
        if basis is not None and (getattr(basis, "order", None) != self.order or basis.dim != self.dim):
            raise ValueError(f"a trig basis of order {self.order} in {self.dim} dimension(s) is needed")
        s = self.weights_variance
        if not eval_gradient:
            return s
        return s, s[:, None] * self._A

    def __call__(self, X, Y=None, eval_gradient=False, dx=0, dy=0):
        """``d^dx/dX^dx d^dy/dY^dy k(X, Y) = B^(dx)(X) diag(s) B^(dy)(Y)^T`` (exact derivatives of the
        features) and its gradient in the log hyperparameters."""
        X = _as_points(X, self.dim)
        Y = X if Y is None else _as_points(Y, self.dim)
        a, b = multi_index(dx, self.dim), multi_index(dy, self.dim)
        BX, BY = self.basis(X, a), self.basis(Y, b)
        s = self.weights_variance
        K = (BX * s) @ BY.T
        if not eval_gradient:
            return K
        ds = s[:, None] * self._A
        return K, np.einsum("im,mt,jm->ijt", BX, ds, BY)

    def diag(self, X, d=0):
        """Prior variance of a derivative at each X: ``sum_m s_m (b_m^(d)(X))^2``."""
        X = _as_points(X, self.dim)
        B = self.basis(X, multi_index(d, self.dim))
        return (B**2) @ self.weights_variance

    def __repr__(self):
        v = ", ".join(f"{x:.3g}" for x in self.theta)
        return f"TrigKernel(order={self.order}, dim={self.dim}, prior={self.prior!r}, log_theta=[{v}])"


MAX_TRIG_ORDER = 12
"""Highest order of the trig kernel."""

MAX_TRIG_FEATURES = 4096
"""Most features (``(2 order + 1)^d``) a trig kernel may have (the weight-space solver's P x P algebra)."""


class SumKernel(Kernel):
    """``k = k_1 + k_2 + ...``: the parameter is the sum of independent functions, one per part.

    Hyperparameters are the parts', in order, named ``<label>_<name>`` with ``label`` the part's
    kind (``constant``, ``se``, ``trig``; with a number appended when a kind repeats); ``theta``
    and ``bounds`` concatenate the parts', and the gradient of a part's hyperparameter is that
    part's.  In weight space (:class:`~lpvff.gp.basis.SumBasis`) the features are the parts' side
    by side, with the parts' prior variances, so the marginal likelihood tunes all together.
    """

    def __init__(self, parts):
        parts = tuple(parts)
        if len(parts) < 1:
            raise ValueError("a sum kernel needs at least one part")
        if any(isinstance(p, SumKernel) or not isinstance(p, Kernel) for p in parts):
            raise ValueError("the parts of a sum kernel must be kernels that are not sums")
        self.parts = parts
        kinds = [kernel_kind(p) for p in parts]
        self.labels = tuple(k if kinds.count(k) == 1 else f"{k}{kinds[:i + 1].count(k)}"
                            for i, k in enumerate(kinds))
        self.hyperparameters = tuple(Hyperparameter(f"{lab}_{h.name}", h.value, h.bounds)
                                     for lab, p in zip(self.labels, parts) for h in p.hyperparameters)
        self.stationary = all(p.stationary for p in parts)
        self.finite_rank = all(getattr(p, "finite_rank", False) or isinstance(p, ConstantKernel) for p in parts)

    @property
    def input_dim(self):
        dims = {getattr(p, "input_dim", None) for p in self.parts} - {None}
        return dims.pop() if len(dims) == 1 else None

    def part_slices(self) -> list:
        """The slice of ``theta`` that belongs to each part."""
        out, i = [], 0
        for p in self.parts:
            n = len(p.hyperparameters)
            out.append(slice(i, i + n))
            i += n
        return out

    def part_index(self, part) -> int:
        """A part given by its position or its label (``"trig"``, ``"se"``, ...)."""
        if isinstance(part, (int, np.integer)) and not isinstance(part, bool):
            if not 0 <= int(part) < len(self.parts):
                raise ValueError(f"part {part} of a sum of {len(self.parts)} kernels")
            return int(part)
        if part in self.labels:
            return self.labels.index(part)
        raise ValueError(f"no part {part!r} in this sum kernel (parts: {', '.join(self.labels)})")

    def clone_with_theta(self, theta):
        theta = np.asarray(theta, dtype=float)
        return SumKernel([p.clone_with_theta(theta[s]) for p, s in zip(self.parts, self.part_slices())])

    def __call__(self, X, Y=None, eval_gradient=False, dx=0, dy=0):
        out = [p(X, Y, eval_gradient=eval_gradient, dx=dx, dy=dy) for p in self.parts]
        if not eval_gradient:
            return sum(out)
        return sum(K for K, _ in out), np.concatenate([g for _, g in out], axis=-1)

    def diag(self, X, d=0):
        return sum(p.diag(X, d) for p in self.parts)

    def __repr__(self):
        return " + ".join(repr(p) for p in self.parts)


def kernel_kind(kernel) -> str:
    """The spec's name of a kernel: ``constant``, ``se``, ``trig`` (``sum`` for a :class:`SumKernel`)."""
    for cls, name in ((ConstantKernel, "constant"), (SquaredExponential, "se"), (TrigKernel, "trig"),
                      (SumKernel, "sum")):
        if isinstance(kernel, cls):
            return name
    return type(kernel).__name__
