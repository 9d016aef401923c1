"""Parameter functions theta(rho): what an identified feedforward term multiplies its regressor by.

The kernel estimator's posterior mean of a parameter is one of four shapes, each a
:class:`ParameterFunction` that evaluates ``theta``, its gradient and Hessian in rho exactly
(the chain rule of ``u_ff = d^n/dt^n w_ff`` needs them) and writes itself to plain JSON:

``Constant``      ``theta(rho) = c``  (the all-ones kernel).
``BasisExpansion`` ``theta(rho) = sum_j a_j b_j(rho)``  (weight space: Hilbert basis weights, the trig
                  kernel's Fourier features, or the parts of a sum of kernels side by side).
``Representer``   ``theta(rho) = sum_n c_n k(rho, rho_n)``  (exact solver, representer theorem, eq. 16).
``Mixture``       ``theta(rho) = sum_k p_k theta_k(rho)``  (a length scale integrated out).

Model files carry these dictionaries; :func:`from_dict` rebuilds them and refuses anything
malformed with one line (a model file is data from somebody else: nothing in it is executed).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lpvff.gp.basis import ConstantBasis, HilbertBasis, SumBasis, TensorHilbertBasis, TrigBasis
from lpvff.errors import LpvffError
from lpvff.gp.kernels import MAX_TRIG_FEATURES, MAX_TRIG_ORDER, ConstantKernel, SquaredExponential, SumKernel, TrigKernel

MAX_ARRAY = 2_000_000
"""Largest array a model file may hold (numbers); a larger one is refused, not allocated."""


def _as_rho(rho, dim: int) -> np.ndarray:
    """rho as an (N, dim) array (a 1-D array is one dimension)."""
    rho = np.asarray(rho, dtype=float)
    if rho.ndim == 0:
        rho = rho[None]
    if rho.ndim == 1:
        rho = rho[:, None] if dim == 1 else rho[None, :]
    if rho.ndim != 2 or rho.shape[1] != dim:
        raise LpvffError(f"rho has shape {rho.shape}; this parameter is a function of {dim} scheduling variable(s)")
    return rho


def _unit(dim: int, *axes: int) -> tuple:
    idx = [0] * dim
    for a in axes:
        idx[a] += 1
    return tuple(idx)


class ParameterFunction:
    """``theta(rho)`` with exact derivatives; ``dim`` scheduling variables."""

    dim: int = 1
    is_constant: bool = False

    def derivative(self, rho, index) -> np.ndarray:
        """``d^|index| theta / d rho^index`` at ``rho`` (N,) or (N, dim); ``index`` an int (dim 1) or a tuple."""
        raise NotImplementedError

    def __call__(self, rho, derivative=0) -> np.ndarray:
        if isinstance(derivative, (int, np.integer)):
            if self.dim != 1 and derivative != 0:
                raise LpvffError("for several scheduling variables give the derivative as a tuple of orders")
            derivative = (int(derivative),) if self.dim == 1 else (0,) * self.dim
        return self.derivative(rho, tuple(derivative))

    def jet(self, rho):
        """``(theta, gradient (N, dim), Hessian (N, dim, dim))`` at rho (subclasses may do it in one pass)."""
        R = _as_rho(rho, self.dim)
        d = self.dim
        value = self.derivative(R, (0,) * d)
        grad = np.stack([self.derivative(R, _unit(d, i)) for i in range(d)], axis=1)
        hess = np.empty((R.shape[0], d, d))
        for i in range(d):
            for j in range(i, d):
                hess[:, i, j] = hess[:, j, i] = self.derivative(R, _unit(d, i, j))
        return value, grad, hess

    def time_derivatives(self, rho, drho, ddrho):
        """``theta(rho(t))`` and its first two time derivatives (chain rule).

        ``d/dt theta = grad . rho'``; ``d2/dt2 theta = rho'^T H rho' + grad . rho''``.
        """
        value, grad, hess = self.jet(rho)
        v1 = _as_rho(drho, self.dim)
        v2 = _as_rho(ddrho, self.dim)
        first = np.einsum("ni,ni->n", grad, v1)
        second = np.einsum("ni,nij,nj->n", v1, hess, v1) + np.einsum("ni,ni->n", grad, v2)
        return value, first, second

    def frozen(self, rho_bar) -> "Constant":
        """The constant ``theta(rho_bar)`` (LTI approximation)."""
        r = np.atleast_1d(np.asarray(rho_bar, dtype=float)).reshape(1, -1)
        return Constant(float(self(r if self.dim > 1 else r[:, 0])[0]), self.dim)

    def to_dict(self) -> dict:
        raise NotImplementedError


@dataclass(frozen=True)
class Constant(ParameterFunction):
    value: float
    dim: int = 1
    is_constant = True

    def derivative(self, rho, index):
        R = _as_rho(rho, self.dim)
        return np.full(R.shape[0], self.value if sum(index) == 0 else 0.0)

    def to_dict(self):
        return {"kind": "constant", "value": float(self.value), "dim": int(self.dim)}


@dataclass(frozen=True)
class BasisExpansion(ParameterFunction):
    """``theta(rho) = B(rho) a`` for a reduced-rank basis (``basis(x, derivative)`` -> (N, M))."""

    basis: object
    weights: np.ndarray

    @property
    def dim(self) -> int:
        return int(getattr(self.basis, "dim", 1))

    def derivative(self, rho, index):
        R = _as_rho(rho, self.dim)
        if self.dim == 1:
            B = self.basis(R[:, 0], int(index[0]))
        else:
            B = self.basis(R, tuple(index))
        return B @ self.weights

    def to_dict(self):
        return {"kind": "basis", "basis": basis_to_dict(self.basis), "weights": np.asarray(self.weights).tolist()}


@dataclass(frozen=True)
class Representer(ParameterFunction):
    """``theta(rho) = sum_n c_n k(rho, rho_n)`` (the representer theorem, paper eq. 16)."""

    kernel: object
    points: np.ndarray
    coefficients: np.ndarray

    @property
    def dim(self) -> int:
        p = np.asarray(self.points)
        return 1 if p.ndim == 1 else int(p.shape[1])

    def derivative(self, rho, index):
        R = _as_rho(rho, self.dim)
        X = R[:, 0] if self.dim == 1 else R
        dx = int(index[0]) if self.dim == 1 else tuple(index)
        return self.kernel(X, self.points, dx=dx) @ self.coefficients

    def jet(self, rho):
        """One pass for theta, theta', theta'' (one scheduling variable, SE kernel): the three derivative
        kernels share ``z = (rho - rho_n) / l`` and ``exp(-z^2 / 2)``; rows in blocks (bounded memory)."""
        if self.dim != 1 or not isinstance(self.kernel, SquaredExponential):
            return super().jet(rho)
        R = _as_rho(rho, 1)[:, 0]
        ell = float(self.kernel.length_scale)
        c = np.asarray(self.coefficients, dtype=float) * float(self.kernel.variance)
        pts = np.asarray(self.points, dtype=float)
        out = np.empty((3, R.size))
        for i in range(0, R.size, 2048):
            z = (R[i:i + 2048, None] - pts[None, :]) / ell
            g = np.exp(-0.5 * z * z)
            gc = g * c
            out[0, i:i + 2048] = gc.sum(axis=1)
            zgc = z * gc
            out[1, i:i + 2048] = -zgc.sum(axis=1) / ell
            out[2, i:i + 2048] = ((z * zgc).sum(axis=1) - out[0, i:i + 2048]) / ell**2
        return out[0], out[1][:, None], out[2][:, None, None]

    def to_dict(self):
        return {"kind": "representer", "kernel": kernel_to_dict(self.kernel),
                "points": np.asarray(self.points).tolist(), "coefficients": np.asarray(self.coefficients).tolist()}


@dataclass(frozen=True)
class Mixture(ParameterFunction):
    """``sum_k p_k theta_k(rho)``: the posterior mean with a hyperparameter integrated out."""

    probabilities: np.ndarray
    components: tuple

    @property
    def dim(self) -> int:
        return self.components[0].dim

    @property
    def is_constant(self) -> bool:
        return all(c.is_constant for c in self.components)

    def derivative(self, rho, index):
        return sum(p * c.derivative(rho, index) for p, c in zip(self.probabilities, self.components))

    def jet(self, rho):
        parts = [c.jet(rho) for c in self.components]
        return tuple(sum(p * part[k] for p, part in zip(self.probabilities, parts)) for k in range(3))

    def to_dict(self):
        return {"kind": "mixture", "probabilities": np.asarray(self.probabilities).tolist(),
                "components": [c.to_dict() for c in self.components]}


@dataclass(frozen=True)
class Polynomial(ParameterFunction):
    """``theta(rho) = sum_k a_k p^k`` with ``p = (rho - center) / scale`` (one scheduling variable)."""

    coefficients: np.ndarray
    center: float = 0.0
    scale: float = 1.0

    def derivative(self, rho, index):
        p = (_as_rho(rho, 1)[:, 0] - self.center) / self.scale
        poly = np.polynomial.Polynomial(np.asarray(self.coefficients, dtype=float))
        return poly.deriv(int(index[0]))(p) / self.scale ** int(index[0]) if index[0] else poly(p)

    def to_dict(self):
        return {"kind": "polynomial", "coefficients": np.asarray(self.coefficients).tolist(),
                "center": float(self.center), "scale": float(self.scale)}


@dataclass(frozen=True)
class Analytic(ParameterFunction):
    """A known function of one scheduling variable, ``fn(rho, k)`` = k-th derivative (e.g. a plant's true
    parameter).  Not written to model files."""

    fn: object
    label: str = ""

    def derivative(self, rho, index):
        R = _as_rho(rho, 1)
        return np.asarray(self.fn(R[:, 0], int(index[0])), dtype=float)

    def to_dict(self):
        raise LpvffError(f"the analytic parameter {self.label or self.fn!r} cannot be written to a model file")


# ------------------------------------------------------------------ JSON round trip
def basis_to_dict(basis) -> dict:
    if isinstance(basis, HilbertBasis):
        return {"type": "hilbert", "center": float(basis.center), "half_width": float(basis.half_width),
                "M": int(basis.M)}
    if isinstance(basis, TensorHilbertBasis):
        return {"type": "tensor_hilbert", "centers": list(basis.centers), "half_widths": list(basis.half_widths),
                "indices": np.asarray(basis.indices).tolist()}
    if isinstance(basis, TrigBasis):
        return {"type": "trig", "order": int(basis.order), "dim": int(basis.dim)}
    if isinstance(basis, ConstantBasis):
        return {"type": "constant", "dim": int(basis.dim)}
    if isinstance(basis, SumBasis):
        return {"type": "sum", "parts": [basis_to_dict(p) for p in basis.parts]}
    raise LpvffError(f"cannot write a basis of type {type(basis).__name__}")


def kernel_to_dict(kernel) -> dict:
    if isinstance(kernel, SquaredExponential):
        ell = np.atleast_1d(np.asarray(kernel.length_scale, dtype=float))
        return {"type": "se", "variance": float(kernel.variance),
                "length_scale": ell.tolist() if ell.size > 1 else float(ell[0])}
    if isinstance(kernel, TrigKernel):
        return {"type": "trig", "order": int(kernel.order), "dim": int(kernel.dim),
                "feature_variances": kernel.weights_variance.tolist()}
    if isinstance(kernel, ConstantKernel):
        return {"type": "constant", "variance": float(kernel.variance)}
    if isinstance(kernel, SumKernel):
        return {"type": "sum", "parts": [kernel_to_dict(p) for p in kernel.parts]}
    raise LpvffError(f"cannot write a kernel of type {type(kernel).__name__}")


def _number(d, key, where, positive=False, integer=False):
    if key not in d:
        raise LpvffError(f"{where}: missing key '{key}'")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise LpvffError(f"{where}.{key}: expected a number, got {type(v).__name__}")
    if not np.isfinite(v):
        raise LpvffError(f"{where}.{key}: {v} is not a finite number")
    if positive and not v > 0:
        raise LpvffError(f"{where}.{key}: must be positive, got {v}")
    if integer and (float(v) != int(v) or v < 1):
        raise LpvffError(f"{where}.{key}: must be a positive integer, got {v}")
    return int(v) if integer else float(v)


def _array(d, key, where, shape_tail=None):
    if key not in d:
        raise LpvffError(f"{where}: missing key '{key}'")
    v = d[key]
    if not isinstance(v, list):
        raise LpvffError(f"{where}.{key}: expected a list of numbers, got {type(v).__name__}")
    if len(v) > MAX_ARRAY:
        raise LpvffError(f"{where}.{key}: {len(v)} entries is more than a model file may hold ({MAX_ARRAY})")
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise LpvffError(f"{where}.{key}: not a rectangular list of numbers") from None
    if a.size > MAX_ARRAY:
        raise LpvffError(f"{where}.{key}: {a.size} numbers is more than a model file may hold ({MAX_ARRAY})")
    if not np.all(np.isfinite(a)):
        raise LpvffError(f"{where}.{key}: holds NaN or infinite values")
    return a


def _kind(d, where):
    if not isinstance(d, dict):
        raise LpvffError(f"{where}: expected an object, got {type(d).__name__}")
    return d.get("kind", d.get("type"))


def basis_from_dict(d, where="basis"):
    kind = _kind(d, where)
    if kind == "hilbert":
        M = _number(d, "M", where, integer=True)
        if M > 100_000:
            raise LpvffError(f"{where}.M: {M} basis functions is more than a model file may hold")
        return HilbertBasis(_number(d, "center", where), _number(d, "half_width", where, positive=True), M)
    from_dict = _BASIS_READERS.get(kind)
    if from_dict is None:
        raise LpvffError(f"{where}: unknown basis type {kind!r}")
    return from_dict(d, where)


def _trig_size(d, where):
    order = _number(d, "order", where, integer=True)
    dim = _number(d, "dim", where, integer=True)
    if order > MAX_TRIG_ORDER or dim > 6 or (2 * order + 1) ** dim > MAX_TRIG_FEATURES:
        raise LpvffError(f"{where}: a trig basis of order {order} in {dim} dimension(s) is larger than a model "
                         f"file may hold (order <= {MAX_TRIG_ORDER}, at most {MAX_TRIG_FEATURES} features)")
    return order, dim


def _parts(d, where):
    parts = d.get("parts")
    if not isinstance(parts, list) or not 1 <= len(parts) <= 8:
        raise LpvffError(f"{where}.parts: expected a list of 1 to 8 parts")
    if any(_kind(p, f"{where}.parts[{i}]") == "sum" for i, p in enumerate(parts)):
        raise LpvffError(f"{where}.parts: a part of a sum cannot itself be a sum")
    return parts


def _sum_basis_from_dict(d, where):
    parts = tuple(basis_from_dict(p, f"{where}.parts[{i}]") for i, p in enumerate(_parts(d, where)))
    if len({int(getattr(p, "dim", 1)) for p in parts}) != 1:
        raise LpvffError(f"{where}.parts: the parts depend on different numbers of scheduling variables")
    return SumBasis(parts)


def kernel_from_dict(d, where="kernel"):
    kind = _kind(d, where)
    if kind == "trig":
        order, dim = _trig_size(d, where)
        v = _array(d, "feature_variances", where)
        if v.shape != ((2 * order + 1) ** dim,) or not np.all(v > 0):
            raise LpvffError(f"{where}.feature_variances: expected {(2 * order + 1) ** dim} positive numbers")
        return TrigKernel(order, dim, v, None, (float(v.min()), float(v.max())), prior="features")
    if kind == "constant":
        var = _number(d, "variance", where, positive=True)
        return ConstantKernel(var, (var, var))
    if kind == "sum":
        parts = [kernel_from_dict(p, f"{where}.parts[{i}]") for i, p in enumerate(_parts(d, where))]
        return SumKernel(parts)
    if kind != "se":
        raise LpvffError(f"{where}: unknown kernel type {kind!r}")
    var = _number(d, "variance", where, positive=True)
    ell = d.get("length_scale")
    if isinstance(ell, list):
        ells = _array(d, "length_scale", where)
        if ells.ndim != 1 or not np.all(ells > 0):
            raise LpvffError(f"{where}.length_scale: expected positive numbers")
        return SquaredExponential(var, ells, (var, var), (float(ells.min()), float(ells.max())))
    ell = _number(d, "length_scale", where, positive=True)
    return SquaredExponential(var, ell, (var, var), (ell, ell))


def _tensor_from_dict(d, where):
    c = _array(d, "centers", where)
    h = _array(d, "half_widths", where)
    idx = _array(d, "indices", where)
    if c.ndim != 1 or not 1 <= c.size <= 6 or h.shape != c.shape:
        raise LpvffError(f"{where}: centers and half_widths must be lists of 1 to 6 numbers of equal length")
    if idx.ndim != 2 or idx.shape[1] != c.size or idx.shape[0] > 100_000:
        raise LpvffError(f"{where}.indices: expected at most 100000 rows of {c.size} positive integers")
    if np.any(idx < 1) or np.any(idx != np.round(idx)) or np.any(h <= 0):
        raise LpvffError(f"{where}: indices must be positive integers and half widths positive")
    return TensorHilbertBasis(tuple(c), tuple(h), idx.astype(int))


_BASIS_READERS: dict = {"tensor_hilbert": _tensor_from_dict,
                        "trig": lambda d, where: TrigBasis(*_trig_size(d, where)),
                        "constant": lambda d, where: ConstantBasis(_number(d, "dim", where, integer=True)),
                        "sum": _sum_basis_from_dict}
"""Readers of further basis types (``type`` -> ``reader(dict, where)``)."""


def from_dict(d, where="parameter", dim: int | None = None) -> ParameterFunction:
    """Rebuild a :class:`ParameterFunction` from its JSON dictionary (validated; one-line errors)."""
    kind = _kind(d, where)
    if kind == "constant":
        pdim = int(_number(d, "dim", where, integer=True)) if "dim" in d else (dim or 1)
        out = Constant(_number(d, "value", where), pdim)
    elif kind == "basis":
        basis = basis_from_dict(d.get("basis"), f"{where}.basis")
        w = _array(d, "weights", where)
        if w.shape != (basis.M,):
            raise LpvffError(f"{where}.weights: {w.size} weights for a basis of {basis.M} functions")
        out = BasisExpansion(basis, w)
    elif kind == "representer":
        kernel = kernel_from_dict(d.get("kernel"), f"{where}.kernel")
        pts = _array(d, "points", where)
        c = _array(d, "coefficients", where)
        if pts.ndim not in (1, 2) or c.ndim != 1 or pts.shape[0] != c.size:
            raise LpvffError(f"{where}: {pts.shape[0] if pts.ndim else 0} points but {c.size} coefficients")
        out = Representer(kernel, pts, c)
    elif kind == "polynomial":
        a = _array(d, "coefficients", where)
        if a.ndim != 1 or not 1 <= a.size <= 13:
            raise LpvffError(f"{where}.coefficients: expected 1 to 13 numbers")
        out = Polynomial(a, _number(d, "center", where), _number(d, "scale", where, positive=True))
    elif kind == "mixture":
        p = _array(d, "probabilities", where)
        comps = d.get("components")
        if not isinstance(comps, list) or len(comps) != p.size or p.size == 0:
            raise LpvffError(f"{where}: a mixture needs as many components as probabilities")
        if np.any(p < 0) or abs(p.sum() - 1) > 1e-6:
            raise LpvffError(f"{where}.probabilities: must be non-negative and sum to 1")
        parts = tuple(from_dict(c, f"{where}.components[{i}]", dim) for i, c in enumerate(comps))
        if len({c.dim for c in parts}) != 1:
            raise LpvffError(f"{where}: components depend on different numbers of scheduling variables")
        out = Mixture(p, parts)
    else:
        raise LpvffError(f"{where}: unknown parameter kind {kind!r}")
    if dim is not None and out.dim != dim:
        raise LpvffError(f"{where}: a function of {out.dim} scheduling variable(s), the model has {dim}")
    return out


def constant(value: float, dim: int = 1) -> Constant:
    return Constant(float(value), int(dim))


def mixture(probabilities: Sequence[float], components: Sequence[ParameterFunction]) -> ParameterFunction:
    p = np.asarray(probabilities, dtype=float)
    keep = p > 1e-12
    comps = tuple(c for c, k in zip(components, keep) if k)
    p = p[keep] / p[keep].sum()
    return comps[0] if len(comps) == 1 else Mixture(p, comps)
