"""Reduced-rank (Hilbert-space) bases for stationary kernels (Solin & Sarkka, 2020).

A stationary kernel on a bounded domain is approximated by the first M Laplacian
eigenfunctions of that domain, ``k(x, x') ~ sum_j S(sqrt(lambda_j)) phi_j(x) phi_j(x')``,
with ``S`` the kernel's spectral density.  A basis object has ``M`` functions, evaluates them
(and their derivatives) with ``basis(x, derivative)`` and gives the frequencies ``sqrt(lambda_j)``
at which the spectral density weighs them.

:class:`HilbertBasis` is the 1-D basis of an interval; :class:`TensorHilbertBasis` is its
d-dimensional version on a box: products of 1-D eigenfunctions, one per dimension.  Both
hand the kernel's spectral density its argument the same way, through ``spectral_points``
(``(M,)`` frequencies in 1-D, ``(M, d)`` frequency vectors in d dimensions), so that
``kernel.spectral_density(basis.spectral_points)`` are the prior variances of the weights.

Size of the tensor basis.  Per dimension the 1-D rule needs ``m_i ~ 1.75 c S_i / l_i + 2``
functions (``S_i`` half the data range, ``c`` the boundary factor, 1.5 to 3.2); the full grid
has ``prod_i m_i`` products.  Keeping only the products inside the ellipsoid
``sum_i (j_i / m_i)^2 <= 1`` (the level set of the SE spectral density at the 1-D cut-off)
keeps, for large m_i, the fraction ``pi^(d/2) / (2^d Gamma(d/2 + 1))`` of the grid (0.79, 0.52,
0.31, 0.16 for d = 2..5), and less for the small m_i of practice.  Counted by
:meth:`TensorHilbertBasis.for_data` (ellipse / grid) for ``l = S/2`` and ``l = S/4`` in every
dimension, at ``accuracy`` 1 and 2 (the estimator's default):

    l = S/2, acc. 1:  d=2: 41 / 64     d=3: 196 / 512      d=4: 804 / 4096      d=5: 2958 / 32768
    l = S/2, acc. 2:  d=2: 234 / 324   d=3: 2686 / 5832    d=4: 26707 / 104976
    l = S/4, acc. 1:  d=2: 119 / 169   d=3: 882 / 2028     d=4: 6708 / 28561
    l = S/4, acc. 2:  d=2: 746 / 992   d=3: 13547 / 27900

The weight-space solver costs O(N M^2) for its QR and O(M^3) per likelihood evaluation with an
M x M weight covariance (8 M^2 bytes).  Two dimensions are cheap (tens to several hundred
functions); three are the edge (1000-3000 functions: a 3000 x 3000 covariance is 72 MB and each
likelihood evaluation some seconds, workable only for long length scales or accuracy 1); four
and more are not practical with this basis unless the length scales are long compared with the
data range.  ``max_M`` (default 4096) truncates the basis to the functions of largest spectral
weight.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HilbertBasis:
    """Laplacian eigenfunctions on ``[center - half_width, center + half_width]`` (Dirichlet).

    ``phi_j(x) = sin(pi j (x - center + half_width) / (2 half_width)) / sqrt(half_width)``
    with eigenvalues ``lambda_j = (pi j / (2 half_width))^2``, j = 1..M.
    """

    center: float
    half_width: float
    M: int

    dim = 1

    @property
    def frequencies(self) -> np.ndarray:
        return np.pi * np.arange(1, self.M + 1) / (2 * self.half_width)

    @property
    def spectral_points(self) -> np.ndarray:
        """Where the spectral density weighs each function: the ``(M,)`` frequencies ``sqrt(lambda_j)``."""
        return self.frequencies

    def __call__(self, x, derivative: int = 0) -> np.ndarray:
        """``(x.size, M)`` values of ``d^derivative phi_j / dx^derivative`` (zero outside the domain).

        ``sin(j a)`` and ``cos(j a)`` come from one ``sin a, cos a`` pair by the angle-addition
        recurrence (a rotation per column: its round-off grows like ``j eps``, below 1e-13 for
        j <= 256), several times faster than evaluating ``M`` sines per sample.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        om = self.frequencies
        a = (x - self.center + self.half_width) * om[0]
        s1, c1 = np.sin(a), np.cos(a)
        d = derivative % 4
        sine = d in (0, 2)                      # the derivatives cycle sin, cos, -sin, -cos
        sign = (1.0, 1.0, -1.0, -1.0)[d]
        scale = sign / np.sqrt(self.half_width) * om**derivative
        # column by column into the (x.size, M) result: only the current (sin, cos) pair is kept
        out = np.empty((x.size, self.M), order="F")
        s, c = s1.copy(), c1.copy()
        s_next, c_next, tmp = np.empty(x.size), np.empty(x.size), np.empty(x.size)
        np.multiply(s if sine else c, scale[0], out=out[:, 0])
        for j in range(1, self.M):
            np.multiply(s, c1, out=s_next)
            np.multiply(c, s1, out=tmp)
            s_next += tmp
            np.multiply(c, c1, out=c_next)
            np.multiply(s, s1, out=tmp)
            c_next -= tmp
            s, s_next, c, c_next = s_next, s, c_next, c
            np.multiply(s if sine else c, scale[j], out=out[:, j])
        outside = np.abs(x - self.center) > self.half_width
        if outside.any():
            out[outside] = 0.0
        return out

    @classmethod
    def for_data(cls, rho, length_scale: float, *, boundary: float = 1.5, accuracy: float = 1.0,
                 min_M: int = 8, max_M: int = 256) -> "HilbertBasis":
        """Domain and size from the data's rho range and a length scale.

        Following the accuracy study of Riutort-Mayol et al. (2023): the boundary
        factor ``c = half_width / S`` (S = half the data range) is at least
        ``max(boundary, 3.2 l / S)`` and ``M >= 1.75 c S / l``.  ``accuracy > 1`` widens the
        domain by ``sqrt(accuracy)`` and multiplies M by ``accuracy`` (both error sources shrink).
        """
        lo, hi = float(np.min(rho)), float(np.max(rho))
        S = max((hi - lo) / 2, 1e-12)
        c = max(boundary, 3.2 * length_scale / S) * np.sqrt(max(accuracy, 1.0))
        M = int(np.ceil(accuracy * 1.75 * c * S / length_scale)) + 2
        return cls(center=(lo + hi) / 2, half_width=c * S, M=int(np.clip(M, min_M, max_M)))

    def adequate_for(self, rho, length_scale: float, accuracy: float = 1.0) -> bool:
        want = HilbertBasis.for_data(rho, length_scale, accuracy=accuracy, max_M=10**6)
        return self.half_width >= 0.8 * want.half_width and self.M >= 0.8 * min(want.M, 256)


@dataclass(frozen=True)
class TensorHilbertBasis:
    """Laplacian eigenfunctions of the box ``prod_i [center_i - half_width_i, center_i + half_width_i]``.

    Dirichlet boundary; each function is a product of 1-D ones (:class:`HilbertBasis`), one per
    dimension: ``phi_j(x) = prod_i phi_{j_i}(x_i)`` for a multi-index ``j = indices[m]`` of
    positive ints, with eigenvalue ``lambda_j = sum_i (pi j_i / (2 half_width_i))^2``.  The
    spectral density of a stationary kernel weighs ``phi_j`` at the frequency vector
    ``omega_j = (pi j_i / (2 half_width_i))_i`` (:attr:`spectral_points`, ``(M, d)``), so that
    ``k(x, x') ~ sum_j S(omega_j) phi_j(x) phi_j(x')``; for the separable SE kernel this is the
    product of the 1-D approximations restricted to the kept multi-indices.
    """

    centers: tuple
    half_widths: tuple
    indices: np.ndarray          # (M, d) positive ints

    def __post_init__(self):
        c = tuple(float(v) for v in np.atleast_1d(self.centers))
        h = tuple(float(v) for v in np.atleast_1d(self.half_widths))
        idx = np.asarray(self.indices, dtype=int)
        if idx.ndim == 1:
            idx = idx[:, None]
        if len(c) != len(h) or idx.ndim != 2 or idx.shape[1] != len(c):
            raise ValueError(f"centers ({len(c)}), half_widths ({len(h)}) and indices {idx.shape} disagree in dimension")
        if np.any(idx < 1) or np.any(np.asarray(h) <= 0):
            raise ValueError("basis multi-indices must be >= 1 and half widths > 0")
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "half_widths", h)
        object.__setattr__(self, "indices", idx)

    @property
    def dim(self) -> int:
        return len(self.centers)

    @property
    def M(self) -> int:
        return int(self.indices.shape[0])

    @property
    def spectral_points(self) -> np.ndarray:
        """Frequency vectors ``(M, d)`` at which the spectral density weighs each product."""
        return np.pi * self.indices / (2 * np.asarray(self.half_widths))[None, :]

    @property
    def frequencies(self) -> np.ndarray:
        """Alias of :attr:`spectral_points`, so that code written for the 1-D basis
        (``kernel.spectral_density(basis.frequencies)``) gets the right argument."""
        return self.spectral_points

    @property
    def eigenvalues(self) -> np.ndarray:
        """Laplacian eigenvalues ``lambda_j = |omega_j|^2``, shape (M,)."""
        return np.sum(self.spectral_points**2, axis=1)

    def factor(self, i: int) -> HilbertBasis:
        """The 1-D basis of dimension ``i`` that holds every index used there."""
        return HilbertBasis(self.centers[i], self.half_widths[i], int(self.indices[:, i].max()))

    def __call__(self, x, derivative=0) -> np.ndarray:
        """Basis functions (or their partial derivatives) at ``x`` of shape ``(N, d)``: ``(N, M)``.

        ``derivative`` is a multi-index of d orders (an int is accepted for d = 1, and 0 for any d).
        Outside the box every function is 0.
        """
        x = np.asarray(x, dtype=float)
        if x.ndim == 1 and self.dim == 1:
            x = x[:, None]
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"points must have shape (N, {self.dim}), got {x.shape}")
        orders = _orders(derivative, self.dim)
        out = np.ones((x.shape[0], self.M))
        for i in range(self.dim):
            one = self.factor(i)(x[:, i], orders[i])          # (N, m_i), column j-1 is index j
            out *= one[:, self.indices[:, i] - 1]
        return out

    @classmethod
    def for_data(cls, rho, length_scales, *, boundary: float = 1.5, accuracy: float = 1.0,
                 min_M: int = 8, max_M: int = 4096, selection: str = "ellipse") -> "TensorHilbertBasis":
        """Box and multi-indices from the data's rho ``(N, d)`` and one length scale per dimension.

        Per dimension the box and the number ``m_i`` of 1-D functions follow
        :meth:`HilbertBasis.for_data` (same ``boundary``, ``accuracy``, ``min_M`` and a cap of 256).
        ``selection="grid"`` keeps all ``prod m_i`` products; ``"ellipse"`` (default) those with
        ``sum_i (j_i / m_i)^2 <= 1``.  They are ordered by decreasing spectral weight of the SE
        kernel with these length scales (increasing ``sum_i (l_i omega_i)^2``); if more than
        ``max_M`` remain, the ``max_M`` of largest weight are kept.  For d = 1 this is exactly
        the 1-D basis of :meth:`HilbertBasis.for_data`.
        """
        rho = np.asarray(rho, dtype=float)
        if rho.ndim == 1:
            rho = rho[:, None]
        if rho.ndim != 2 or rho.shape[0] < 1:
            raise ValueError(f"rho must have shape (N, d), got {rho.shape}")
        d = rho.shape[1]
        ell = np.broadcast_to(np.asarray(length_scales, dtype=float).ravel(), (d,)) if np.size(length_scales) in (1, d) \
            else None
        if ell is None:
            raise ValueError(f"need one length scale per dimension ({d}), got {np.size(length_scales)}")
        if selection not in ("ellipse", "grid"):
            raise ValueError(f"selection must be 'ellipse' or 'grid', got {selection!r}")
        ones = [HilbertBasis.for_data(rho[:, i], float(ell[i]), boundary=boundary, accuracy=accuracy,
                                      min_M=min_M, max_M=256) for i in range(d)]
        m = np.array([b.M for b in ones])
        grids = np.meshgrid(*[np.arange(1, mi + 1) for mi in m], indexing="ij")
        idx = np.stack([g.ravel() for g in grids], axis=1)
        if selection == "ellipse":
            idx = idx[np.sum((idx / m[None, :]) ** 2, axis=1) <= 1 + 1e-12]
        hw = np.array([b.half_width for b in ones])
        q = np.sum((ell[None, :] * np.pi * idx / (2 * hw[None, :])) ** 2, axis=1)
        order = np.lexsort((*idx.T[::-1], q))          # by weight, ties by the multi-index
        idx = idx[order][:max_M]
        return cls(tuple(b.center for b in ones), tuple(hw), idx)

    def adequate_for(self, rho, length_scales, accuracy: float = 1.0) -> bool:
        """The box and the per-dimension resolution suit these length scales (as 1-D ``adequate_for``)."""
        rho = np.asarray(rho, dtype=float)
        rho = rho[:, None] if rho.ndim == 1 else rho
        ell = np.broadcast_to(np.asarray(length_scales, dtype=float).ravel(), (self.dim,))
        return all(self.factor(i).adequate_for(rho[:, i], float(ell[i]), accuracy) for i in range(self.dim))


def _orders(derivative, d: int) -> tuple:
    if np.ndim(derivative) == 0:
        k = int(derivative)
        if k < 0 or k != derivative or (d > 1 and k != 0):
            raise ValueError(f"a derivative of a basis in {d} dimension(s) needs a multi-index of {d} "
                             f"non-negative orders, got {derivative!r}")
        return (k,) * d if d == 1 else (0,) * d
    orders = tuple(int(a) for a in derivative)
    if len(orders) != d or any(a < 0 for a in orders):
        raise ValueError(f"a derivative multi-index for {d} dimension(s) must be {d} non-negative ints, got {derivative!r}")
    return orders


@dataclass(frozen=True)
class TrigBasis:
    """The features of the trig kernel (:class:`~lpvff.gp.kernels.TrigKernel`): all products over the
    ``dim`` dimensions of ``1, cos(k x_j), sin(k x_j)``, ``k = 1..order``; ``(2 order + 1)^dim`` of them.

    Column m is the product of the 1-D factors ``codes[m, j]``: code 0 is the constant, ``2k - 1``
    is ``cos(k x)``, ``2k`` is ``sin(k x)``.  Not windowed: the functions are periodic in every angle
    and valid everywhere, which is what lets a trig term extrapolate beyond the data's poses.
    Derivatives are exact: ``d^n/dx^n cos(k x) = k^n cos(k x + n pi/2)``, likewise for sin.
    """

    order: int
    dim: int = 1

    @property
    def codes(self) -> np.ndarray:
        """(M, dim) factor codes, the first dimension varying slowest."""
        g = np.meshgrid(*[np.arange(2 * self.order + 1)] * self.dim, indexing="ij")
        return np.stack([a.ravel() for a in g], axis=1)

    @property
    def orders(self) -> np.ndarray:
        """(M, dim) order k of each factor (0 for the constant)."""
        return (self.codes + 1) // 2

    @property
    def M(self) -> int:
        return (2 * self.order + 1) ** self.dim

    def _factors(self, x, n: int) -> np.ndarray:
        """(N, 2 order + 1) values of the n-th derivatives of ``1, cos x, sin x, cos 2x, ...``."""
        out = np.empty((x.size, 2 * self.order + 1))
        out[:, 0] = 1.0 if n == 0 else 0.0
        for k in range(1, self.order + 1):
            out[:, 2 * k - 1] = k**n * np.cos(k * x + n * np.pi / 2)
            out[:, 2 * k] = k**n * np.sin(k * x + n * np.pi / 2)
        return out

    def __call__(self, x, derivative=0) -> np.ndarray:
        """Features (or their partial derivatives) at ``x``: (N,) for dim 1, else (N, dim); (N, M)."""
        x = np.asarray(x, dtype=float)
        if x.ndim <= 1 and self.dim == 1:
            x = x.reshape(-1, 1)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"points must have shape (N, {self.dim}), got {x.shape}")
        orders = _orders(derivative, self.dim)
        codes = self.codes
        out = np.ones((x.shape[0], self.M))
        for j in range(self.dim):
            out *= self._factors(x[:, j], orders[j])[:, codes[:, j]]
        return out


@dataclass(frozen=True)
class ConstantBasis:
    """The one feature of a constant parameter (a part of a :class:`SumBasis`): 1, derivatives 0."""

    dim: int = 1

    M = 1

    def __call__(self, x, derivative=0) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        n = 1 if x.ndim == 0 else x.shape[0]
        zero = any(_orders(derivative, self.dim))
        return np.full((n, 1), 0.0 if zero else 1.0)


@dataclass(frozen=True)
class SumBasis:
    """The features of a sum of kernels: the parts' bases side by side (part i in columns ``slices[i]``)."""

    parts: tuple

    def __post_init__(self):
        object.__setattr__(self, "parts", tuple(self.parts))
        dims = {int(getattr(p, "dim", 1)) for p in self.parts}
        if not self.parts or len(dims) != 1:
            raise ValueError("a sum basis needs parts of one and the same dimension")

    @property
    def dim(self) -> int:
        return int(getattr(self.parts[0], "dim", 1))

    @property
    def M(self) -> int:
        return int(sum(p.M for p in self.parts))

    @property
    def slices(self) -> list:
        out, i = [], 0
        for p in self.parts:
            out.append(slice(i, i + p.M))
            i += p.M
        return out

    def __call__(self, x, derivative=0) -> np.ndarray:
        return np.hstack([p(x, derivative) for p in self.parts])
