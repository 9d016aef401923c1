"""Kernel-regularised identification of theta_i(rho) (paper Section 4, eq. 11-16).

The model is linear in functions of the scheduling variable,

    w_n = sum_i theta_i(rho_n) phi_i[n] + e_n,      e_n ~ N(0, sigma_n^2),

with regressors ``phi_i = psi_i y`` (eq. 14-15) and independent Gaussian-process
priors ``theta_i ~ GP(0, k_i)`` (a block-diagonal kernel, eq. 17-18).  The
regularised least-squares estimate (11) with ``gamma = sigma_n^2`` is the posterior
mean; the marginal likelihood of ``w`` tunes the hyperparameters.

Two solvers give the same posterior:

``exact``
    function space, paper eq. (16): the N x N Gram matrix
    ``G = sum_i D_i K_i D_i + sigma_n^2 I`` (``D_i = diag(phi_i)``) is factorised by
    Cholesky; O(N^3) time, O(N^2) memory.
``scalable``
    weight space: each squared-exponential theta_i is expanded in the first M
    Laplacian eigenfunctions of an interval that contains the data's rho
    (Solin & Sarkka, 2020), ``theta_i(rho) = sum_j a_ij phi_j(rho)`` with
    ``a_ij ~ N(0, S(sqrt(lambda_j)))``.  One QR factorisation of the N x P feature
    matrix (O(N P^2)) reduces every later evaluation of the marginal likelihood
    and its gradient to P x P algebra.

Constant parameters (:class:`~lpvff.gp.kernels.ConstantKernel`) are rank one and are
handled in weight space by both solvers, which keeps the Gram matrix of the
exact solver well conditioned.

Two extensions serve noisy data (book chapter 6): an ``operator`` applied to ``w`` and to
the weight-space features (the whitened instrumental-variable equations of :mod:`lpvff.identification.iv`),
and :func:`integrate_length_scale`, which mixes the posteriors over a grid of one kernel's
length scale instead of plugging in the most likely one.

Internally ``w`` and every regressor are scaled to unit RMS; hyperparameters
are reported in physical units.  The noise variance is bounded below at
``1e-12`` of ``mean(w^2)``: noise-free simulated data then behaves like data
with a residual of one part per million, which keeps the factorisations
well posed without costing accuracy (see the tests).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, optimize
from scipy.linalg import lapack

from lpvff.gp import functions
from lpvff.gp.basis import ConstantBasis, HilbertBasis, SumBasis, TensorHilbertBasis, TrigBasis
from lpvff.errors import SolverError
from lpvff.gp.functions import ParameterFunction
from lpvff.gp.kernels import ConstantKernel, Kernel, SquaredExponential, SumKernel, TrigKernel
from lpvff.gp.threads import available_cores, limited_blas, limits_blas

EXACT_MAX_N = 20000
"""Largest record the exact solver accepts (its Gram matrix alone is 8 N^2 bytes)."""

_CHUNK = 4096
"""Rows of the feature matrix evaluated and reduced at a time (weight-space fits)."""

HELD_OUT_RCOND = 1e-10
"""Smallest ratio of R's diagonal in :meth:`KernelEstimator.held_out_sse` solved by back substitution
(below it, the regularised problem is near singular and lstsq truncates it)."""

REDUCE_THREADS = None
"""Threads of :meth:`WeightStatistics.from_samples` (None: :func:`reduce_threads` decides)."""

MAX_REDUCE_THREADS = 4
"""At most this many threads reduce blocks at once (each holds one block of the feature matrix)."""


def reduce_threads() -> int:
    """Threads for the blocks of a reduction: :data:`REDUCE_THREADS` if set, else the cores this
    process may use, at most :data:`MAX_REDUCE_THREADS` (each block's QR runs single-threaded
    under :func:`~lpvff.gp.threads.limited_blas`, so the threads, not BLAS, use the cores)."""
    if REDUCE_THREADS is not None:
        return max(1, int(REDUCE_THREADS))
    return max(1, min(available_cores(), MAX_REDUCE_THREADS))


REDUCER = None
"""Where :meth:`WeightStatistics.reduce` runs: None (in process) or a function with the signature of
:meth:`WeightStatistics.from_samples` (:func:`lpvff.gp.distributed.reduction_on` sets it)."""


class WeightStatistics:
    """Sufficient statistics of a weight-space fit ``w = H a + e``: what the likelihood needs of the data.

    With ``[H | w] = Q [R z; 0 rho]`` (a QR factorisation), ``||w - H a||^2 = ||z - R a||^2 + r0``
    with ``r0 = ||w - Q Q^T w||^2``: the triangular ``R`` (K x P, K = min(n, P)), ``z = Q^T w``, ``r0``
    and the number of samples ``n`` fix the posterior and the marginal likelihood of every
    Gaussian prior on ``a``.  The statistics are built block by block (:meth:`update`), so a record
    larger than memory can be reduced from disk; two reductions of disjoint rows combine with
    :meth:`merge` (the order of the rows does not matter).  The blocks' triangular factors are
    combined pairwise, as a binary tree (like pairwise summation): the rounding error then grows
    with the logarithm of the number of blocks, not with the number itself, which matters for the
    ill-conditioned feature matrices of nearly noise-free records.  :meth:`subset` gives the statistics of a subset of the columns without the data.

    ``layout`` names the columns: ``(term, basis, slice)`` triples (``basis`` a
    :class:`~lpvff.gp.basis.HilbertBasis` or None for a single column), and ``sum_squares`` holds
    ``sum phi_i^2`` of each term's regressor and ``sum w^2`` (key ``"w"``), which the estimator
    uses for its internal normalisation; ``rho_range`` is the range of the scheduling variable seen.
    """

    def __init__(self, P: int, layout=(), sum_squares=None, rho_range=None):
        self.P = int(P)
        self.layout = tuple(layout)
        self.sum_squares = dict(sum_squares or {})
        self.rho_range = rho_range
        self.n = 0
        self._levels = []            # level i: the factor of 2^i blocks, or None
        self._combined = np.zeros((0, self.P + 1))

    @property
    def _Ra(self) -> np.ndarray:
        """The triangular factor of ``[H | w]`` (at most P + 1 rows)."""
        if self._combined is None:
            parts = [r for r in self._levels if r is not None]
            out = parts[0] if parts else np.zeros((0, self.P + 1))
            for r in parts[1:]:
                out = self._qr(np.vstack([r, out]))
            self._combined = out
        return self._combined

    @_Ra.setter
    def _Ra(self, value) -> None:
        self._levels, self._combined = [np.asarray(value, dtype=float)], np.asarray(value, dtype=float)

    def _qr(self, A) -> np.ndarray:
        qr, _, _, info = lapack.dgeqrf(np.asarray(A, order="F"), overwrite_a=1)
        if info != 0:
            raise SolverError(f"QR of the data failed (LAPACK dgeqrf info {info})")
        return np.triu(qr[:self.P + 1])

    # ------------------------------------------------------------ building
    def update(self, H_block, w_block) -> "WeightStatistics":
        """Add rows: ``H_block`` (m, P) and ``w_block`` (m,)."""
        H_block = np.asarray(H_block, dtype=float)
        w_block = np.asarray(w_block, dtype=float).reshape(-1)
        if H_block.ndim != 2 or H_block.shape != (w_block.size, self.P):
            raise ValueError(f"update needs H_block of shape (m, {self.P}) and w_block of shape (m,), "
                             f"got {H_block.shape} and {w_block.shape}")
        if w_block.size == 0:
            return self
        A = np.empty((w_block.size, self.P + 1), order="F")     # LAPACK's layout: no copy
        A[:, :self.P] = H_block
        A[:, self.P] = w_block
        return self._carry(self._qr(A), w_block.size)

    def _carry(self, carry, rows: int) -> "WeightStatistics":
        """Add the triangular factor ``carry`` of ``rows`` new rows."""
        for i, r in enumerate(self._levels):                   # binary-counter carry: merge equals
            if r is None:
                self._levels[i] = carry
                break
            carry = self._qr(np.vstack([r, carry]))
            self._levels[i] = None
        else:
            self._levels.append(carry)
        self._combined = None
        self.n += rows
        return self

    def add_sum_squares(self, name: str, x) -> None:
        x = np.asarray(x, dtype=float)
        self.sum_squares[name] = self.sum_squares.get(name, 0.0) + float(x @ x)

    def add_rho(self, rho) -> None:
        lo, hi = float(np.min(rho)), float(np.max(rho))
        self.rho_range = (lo, hi) if self.rho_range is None else (min(lo, self.rho_range[0]),
                                                                   max(hi, self.rho_range[1]))

    def merge(self, other: "WeightStatistics") -> "WeightStatistics":
        """The statistics of both sets of rows (same columns): what a parallel reduction combines."""
        if other.P != self.P:
            raise ValueError(f"cannot merge statistics of {other.P} and {self.P} columns")
        out = WeightStatistics(self.P, self.layout, self.sum_squares, self.rho_range)
        for k, v in other.sum_squares.items():
            out.sum_squares[k] = out.sum_squares.get(k, 0.0) + v
        if other.rho_range is not None:
            out.add_rho(other.rho_range)
        out._Ra = self._qr(np.vstack([self._Ra, other._Ra])) if other._Ra.shape[0] else self._Ra
        out.n = self.n + other.n
        return out

    # ------------------------------------------------------------ reading
    @property
    def K(self) -> int:
        return min(self._Ra.shape[0], self.P)

    @property
    def R(self) -> np.ndarray:
        return self._Ra[:self.K, :self.P]

    @property
    def z(self) -> np.ndarray:
        return self._Ra[:self.K, self.P]

    @property
    def r0(self) -> float:
        return float(self._Ra[self.P, self.P] ** 2) if self._Ra.shape[0] > self.P else 0.0

    def subset(self, columns, layout=()) -> "WeightStatistics":
        """Statistics of the columns ``columns`` (indices) of H alone: QR of ``[R[:, S] | z]``, plus r0."""
        cols = np.asarray(columns, dtype=int).reshape(-1)
        out = WeightStatistics(cols.size, layout, self.sum_squares, self.rho_range)
        A = np.column_stack([self.R[:, cols], self.z])
        Ra = linalg.qr(A, mode="r", check_finite=False)[0] if A.shape[0] else A
        Ra = Ra[:cols.size + 1]
        extra = self.r0
        if Ra.shape[0] > cols.size:
            extra += float(Ra[cols.size, cols.size] ** 2)
            Ra = Ra.copy()
            Ra[cols.size, cols.size] = np.sqrt(extra)
        elif extra > 0:
            Ra = np.vstack([Ra, np.zeros((1, cols.size + 1))])
            Ra[-1, -1] = np.sqrt(extra)
        out._Ra, out.n = Ra, self.n
        return out

    def scaled(self, column_scale, w_scale: float) -> "WeightStatistics":
        """Statistics of ``[H diag(1/column_scale) | w / w_scale]`` (column scaling keeps R triangular)."""
        out = WeightStatistics(self.P, self.layout, self.sum_squares, self.rho_range)
        d = np.concatenate([1 / np.asarray(column_scale, dtype=float), [1 / w_scale]])
        out._Ra, out.n = self._Ra * d[None, :], self.n
        return out

    @classmethod
    def reduce(cls, rho, regressors: dict, w, bases: dict, chunk: int = 4096) -> "WeightStatistics":
        """:meth:`from_samples`, or on the cluster that :mod:`lpvff.gp.distributed` installed as the
        reducer (the same statistics to round-off: the blocks merge in another order)."""
        if REDUCER is not None:
            return REDUCER(rho, regressors, w, bases, chunk)
        return cls.from_samples(rho, regressors, w, bases, chunk)

    @classmethod
    def from_samples(cls, rho, regressors: dict, w, bases: dict, chunk: int = 4096,
                     threads: int | None = None) -> "WeightStatistics":
        """Reduce samples block by block: each term's columns are ``phi`` (``bases[term]`` None) or
        ``phi * basis(rho)``.  The arrays may be memory-mapped (``np.load(..., mmap_mode="r")``): only
        a few blocks of ``chunk`` rows are in memory at a time.

        The blocks' own QR factors (nearly all of the work) are computed on ``threads`` threads
        (default :func:`reduce_threads`; LAPACK runs without the GIL), and combined in block order
        as :meth:`update` combines them: the statistics are bit-identical for every thread count.
        """
        layout, P = [], 0
        for name, basis in bases.items():
            m = 1 if basis is None else basis.M
            layout.append((name, basis, slice(P, P + m)))
            P += m
        st = cls(P, layout)
        N = len(w)

        def block(i):
            r = np.asarray(rho[i:i + chunk], dtype=float)
            m = r.size
            A = np.empty((m, P + 1), order="F")                 # [H | w] in LAPACK's layout
            sums = []
            for name, basis, sl in layout:
                phi = np.asarray(regressors[name][i:i + chunk], dtype=float)
                sums.append((name, float(phi @ phi)))
                if basis is None:
                    A[:, sl] = phi[:, None]
                else:
                    A[:, sl] = basis(r)
                    A[:, sl] *= phi[:, None]
            A[:, P] = np.asarray(w[i:i + chunk], dtype=float)
            sums.append(("w", float(A[:, P] @ A[:, P])))
            return st._qr(A), sums, (float(r.min()), float(r.max())), m

        def take(result):
            factor, sums, box, m = result
            for name, value in sums:
                st.sum_squares[name] = st.sum_squares.get(name, 0.0) + value
            st.add_rho(box)
            st._carry(factor, m)

        starts = range(0, N, chunk)
        n_threads = reduce_threads() if threads is None else max(1, int(threads))
        if n_threads == 1 or len(starts) < 2:
            for i in starts:
                take(block(i))
            return st
        from concurrent.futures import ThreadPoolExecutor

        # single-threaded BLAS under the threads (a threaded one on top of them is slower than either)
        with limited_blas(), ThreadPoolExecutor(n_threads) as pool:   # a bounded window of blocks in flight
            pending = []
            for i in starts:
                pending.append(pool.submit(block, i))
                if len(pending) > 2 * n_threads:
                    take(pending.pop(0).result())
            for f in pending:
                take(f.result())
        return st

    def __repr__(self):
        return f"WeightStatistics(n={self.n}, P={self.P}, r0={self.r0:.4g})"


def basis_for(rho, kernel, accuracy: float = 1.0):
    """The weight-space basis of a kernel on the data's rho.

    A stationary kernel (SE) gets a reduced-rank basis: a Hilbert basis on an interval for one
    scheduling variable, a tensor basis on a box (one length scale per dimension) for several.  A
    finite-rank kernel gets its own features, exactly: :class:`~lpvff.gp.basis.TrigBasis` for the trig
    kernel, :class:`~lpvff.gp.basis.ConstantBasis` for a constant part of a sum; a sum of kernels the
    parts' bases side by side (:class:`~lpvff.gp.basis.SumBasis`).
    """
    rho = np.asarray(rho, dtype=float)
    dim = 1 if rho.ndim == 1 else int(rho.shape[1])
    if isinstance(kernel, SumKernel):
        return SumBasis(tuple(basis_for(rho, p, accuracy) for p in kernel.parts))
    if isinstance(kernel, ConstantKernel):
        return ConstantBasis(dim)
    if isinstance(kernel, TrigKernel):
        if kernel.dim != dim:
            raise ValueError(f"the trig kernel has {kernel.dim} dimension(s), rho has {dim}")
        return TrigBasis(kernel.order, kernel.dim)
    if rho.ndim == 1:
        return HilbertBasis.for_data(rho, float(kernel.length_scale), accuracy=accuracy)
    return TensorHilbertBasis.for_data(rho, kernel.length_scales, accuracy=accuracy)


def weight_prior(kernel, basis):
    """Prior variances ``s`` (M,) of the weights of ``basis`` under ``kernel`` and ``ds/dtheta`` (M, n_theta).

    A stationary kernel weighs a reduced-rank basis by its spectral density; the trig kernel its
    features by their variances; a constant part its one feature by its variance; a sum of kernels
    its parts' features by the parts' priors (``ds`` block-diagonal in the parts' hyperparameters).
    """
    if isinstance(kernel, SumKernel):
        s, ds = np.zeros(basis.M), np.zeros((basis.M, len(kernel.theta)))
        for part, pb, cols, th in zip(kernel.parts, basis.parts, basis.slices, kernel.part_slices()):
            s[cols], ds[cols, th] = weight_prior(part, pb)
        return s, ds
    if isinstance(kernel, ConstantKernel):
        return np.full(basis.M, kernel.variance), np.full((basis.M, 1), kernel.variance)
    if isinstance(kernel, TrigKernel):
        return kernel.feature_variances(basis, eval_gradient=True)
    return kernel.spectral_density(basis.frequencies, eval_gradient=True)


def _basis_suits(basis, kernel, rho_range, accuracy) -> bool:
    """A reduced-rank basis suits the kernel's length scale(s) (exact bases always do)."""
    if isinstance(kernel, SumKernel):
        return all(_basis_suits(b, k, rho_range, accuracy) for b, k in zip(basis.parts, kernel.parts))
    if not isinstance(kernel, SquaredExponential):
        return True
    rr = np.asarray(rho_range, dtype=float)
    ell = kernel.length_scale if rr.ndim == 1 else kernel.length_scales
    want = basis_for(rr, kernel, accuracy)
    return bool(basis.adequate_for(rr, ell, accuracy) and basis.M <= 1.5 * want.M)


def _same_basis(a, b) -> bool:
    """Two bases (frozen dataclasses, possibly holding arrays or tuples of bases) are the same."""
    if a is None or b is None or type(a) is not type(b):
        return a is None and b is None
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, tuple) and x and dataclasses.is_dataclass(x[0]):
            if len(x) != len(y) or not all(_same_basis(p, q) for p, q in zip(x, y)):
                return False
        elif not np.array_equal(np.asarray(x), np.asarray(y)):
            return False
    return True


def _finite_rank(kernel) -> bool:
    """The kernel is a finite sum of known features (constant, trig, or sums of them): weight space is exact."""
    return isinstance(kernel, ConstantKernel) or bool(getattr(kernel, "finite_rank", False))


@dataclass(frozen=True)
class SourceRegressor:
    """A term whose parameter acts before a linear map: its column is ``transform(theta(points) g)``.

    ``points`` (Ns,) or (Ns, d) are where theta is evaluated (they need not be the fitted rho),
    ``g`` (Ns,) the regressor it multiplies, ``transform`` a linear map of (Ns, k) arrays to the
    fitted rows (N, k), e.g. an n-fold integral in time, a filter and a decimation.  In weight space
    (a basis expansion of theta) the features are ``transform(basis(points) * g)``, linear in the
    weights; a constant parameter's column is ``transform(g)``.  Function space (the exact solver)
    is refused: its Gram matrix would be ``T D K D T^T`` with ``T`` of size N x Ns.
    """

    points: np.ndarray
    g: np.ndarray
    transform: object

    def column(self) -> np.ndarray:
        """The column of a constant parameter, ``transform(g)``."""
        return np.asarray(self.transform(np.asarray(self.g, dtype=float)[:, None]), dtype=float)[:, 0]

    def take(self, rows) -> "SourceRegressor":
        """The same term with only the fitted rows ``rows`` of its transform's output."""
        inner = self.transform
        return SourceRegressor(self.points, self.g, lambda A: np.asarray(inner(A))[rows])


# ---------------------------------------------------------------------- the estimator
@dataclass
class _Block:
    """One term's prior, in weight space (features H, prior variances s) or function space."""

    name: str
    kernel: Kernel
    scale: float                 # RMS of the raw regressor
    raw: np.ndarray | None       # the raw regressor phi_i (the caller's array, not copied)
    basis: HilbertBasis | None = None
    columns: slice | None = None  # columns in the weight-space feature matrix
    source: SourceRegressor | None = None   # theta before a linear map (features computed once per basis)
    features: np.ndarray | None = None

    @property
    def function_space(self) -> bool:
        return self.columns is None

    @property
    def regressor(self) -> np.ndarray:
        """Normalised regressor ``phi_i / scale`` (computed on use: no second copy of the data)."""
        if self.raw is None:
            raise ValueError("this estimator was fitted from statistics and holds no samples")
        return self.raw / self.scale


@dataclass
class KernelEstimator:
    """Kernel-regularised estimator of ``w = sum_i theta_i(rho) phi_i + e`` (paper eq. 16).

    Parameters
    ----------
    kernels : mapping term name -> :class:`~lpvff.gp.kernels.Kernel` (in normalised units:
        the prior of ``theta_i * rms(phi_i) / rms(w)``); length scales are in units of rho.
    noise_variance : initial noise variance, normalised (fraction of ``mean(w^2)``).
    solver : ``"exact"`` or ``"scalable"``.
    optimize : tune hyperparameters by maximising the log marginal likelihood.
    n_restarts : extra L-BFGS-B starts drawn log-uniformly inside the bounds.
    accuracy : scales the number of basis functions of the scalable solver.
    polish_iterations : L-BFGS-B iterations of the exact solver on its own likelihood after
        the reduced-rank warm start (each costs O(N^3)).
    warm_start : when True, a second :meth:`fit` starts its hyperparameter search from the last
        fit's ``kernels_`` and ``noise_variance_`` instead of the constructor's.
    operator : optional linear map ``A`` of ``(N, k)`` arrays to ``(K, k)`` arrays, applied to
        ``w`` and to every weight-space feature column ``phi_i(t) b_j(rho(t))`` before fitting:
        the model fitted is then ``A w = A H a + A e`` exactly, with ``A e`` white (for example
        the whitened instrumental-variable equations of :mod:`lpvff.identification.iv`).  The features must be
        in weight space: ``solver="scalable"`` or constant kernels only.

    Fitting never changes these arguments (scikit-learn's convention): what a fit learns is in
    attributes with a trailing underscore, ``kernels_`` and ``noise_variance_`` (the tuned
    hyperparameters), ``log_marginal_likelihood_value_``, the posterior and the data's scales.
    """

    kernels: dict
    noise_variance: float = 1e-4
    noise_variance_bounds: tuple = (1e-12, 10.0)
    solver: str = "exact"
    optimize: bool = True
    n_restarts: int = 2
    random_state: int = 0
    accuracy: float = 2.0
    polish_iterations: int = 10
    operator: object = None
    warm_start: bool = False
    # fitted state
    blocks: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self):
        if self.solver not in ("exact", "scalable"):
            raise ValueError(f"solver must be 'exact' or 'scalable', got {self.solver!r}")
        if not self.kernels:
            raise ValueError("at least one term is needed")

    # ----------------------------------------------------------------- set-up
    def _start(self):
        """Kernels and noise variance a fit starts from: the constructor's, or (``warm_start``) the last fit's."""
        if self.warm_start and hasattr(self, "kernels_"):
            return dict(self.kernels_), float(self.noise_variance_)
        return dict(self.kernels), float(self.noise_variance)

    def _setup(self, rho, regressors, w):
        start, self.noise_variance_ = self._start()
        self.kernels_ = start
        rho = np.asarray(rho, dtype=float)
        w = np.asarray(w, dtype=float)
        N = w.size
        if set(regressors) != set(self.kernels):
            raise ValueError(f"regressors {sorted(regressors)} do not match kernels {sorted(self.kernels)}")
        if self.solver == "exact" and N > EXACT_MAX_N and any(
                not _finite_rank(k) for k in self.kernels.values()):
            need = 8 * N**2 * 3 / 1e9
            raise SolverError(f"the exact solver needs O(N^2) memory (about {need:.0f} GB) and O(N^3) time "
                              f"for N={N}; it accepts N <= {EXACT_MAX_N}: use --solver scalable")
        if rho.ndim not in (1, 2) or w.shape != rho.shape[:1]:
            raise ValueError(f"w has shape {w.shape}, rho has shape {rho.shape}: one rho row per sample of w")
        if self.operator is not None:
            if self.solver != "scalable" and any(not _finite_rank(k) for k in self.kernels.values()):
                raise ValueError("an operator on the data needs weight-space features: use solver='scalable'")
            w = self._operate(w[:, None])[:, 0]
        self.rho_, self.N_ = rho, w.size
        self.w_scale_ = float(np.sqrt(np.mean(w**2))) or 1.0
        self.w_raw_ = w
        if rho.ndim == 1:
            self.rho_range_ = (float(rho.min()), float(rho.max()))
        else:          # one (low, high) row per scheduling dimension, as a (2, d) array
            self.rho_range_ = (rho.min(axis=0), rho.max(axis=0))
        self.blocks = []
        for name, kernel in start.items():
            source = regressors[name] if isinstance(regressors[name], SourceRegressor) else None
            if source is not None and self.solver != "scalable" and not isinstance(kernel, ConstantKernel):
                raise SolverError(f"term {name}: a rho-dependent parameter inside the integral is fitted in "
                                  "weight space only: use the scalable solver (--solver scalable)")
            phi = source.column() if source is not None else np.asarray(regressors[name], dtype=float)
            if phi.shape != rho.shape[:1]:
                raise ValueError(f"regressor {name} has shape {phi.shape}, expected {rho.shape[:1]}")
            seen = phi if self.operator is None else self._operate(phi[:, None])[:, 0]
            scale = float(np.sqrt(np.mean(seen**2)))
            if not scale > 0:
                raise ValueError(f"regressor {name} is identically zero: the data do not excite it")
            self.blocks.append(_Block(name, kernel, scale, phi, source=source))

    def _build_features(self):
        """Weight-space features for constant (and, scalable, SE) terms; statistics when all are weights.

        Every weight-space term gets its columns (``b.columns``) and, for a stationary kernel under
        the scalable solver, its basis; :meth:`_features` evaluates them.  When every term is in
        weight space the data are reduced block by block to :class:`WeightStatistics` (``stats_``)
        and the N x P feature matrix is never held whole; otherwise (the exact solver with
        function-space terms, N <= EXACT_MAX_N) it is kept as ``H_``.
        """
        P = 0
        for b in self.blocks:
            if isinstance(b.kernel, ConstantKernel):
                b.columns, b.basis = slice(P, P + 1), None
                P += 1
            elif self.solver == "scalable" or _finite_rank(b.kernel):
                if not b.kernel.stationary and not _finite_rank(b.kernel):
                    raise ValueError(f"the scalable solver needs a stationary kernel for term {b.name}")
                b.basis = basis_for(self.rho_ if b.source is None else b.source.points, b.kernel, self.accuracy)
                if b.source is not None:
                    pts, g = np.asarray(b.source.points, dtype=float), np.asarray(b.source.g, dtype=float)
                    b.features = np.asarray(b.source.transform(b.basis(pts) * g[:, None]), dtype=float)
                b.columns = slice(P, P + b.basis.M)
                P += b.basis.M
            else:
                b.columns, b.basis = None, None
        self.P_ = P
        self.all_weights_ = all(not b.function_space for b in self.blocks)
        layout = [(b.name, b.basis, b.columns) for b in self.blocks if not b.function_space]
        if not self.all_weights_ or self.operator is not None:
            self.H_ = self._features()
            if self.all_weights_:
                st = WeightStatistics(P, layout)
                w = self.w_
                for i in range(0, self.N_, _CHUNK):
                    st.update(self.H_[i:i + _CHUNK], w[i:i + _CHUNK])
                self._use_statistics(st)
        elif REDUCER is not None:
            self.H_ = None
            st = WeightStatistics.reduce(self.rho_, {b.name: b.raw / b.scale for b in self.blocks},
                                         self.w_raw_ / self.w_scale_, {b.name: b.basis for b in self.blocks},
                                         _CHUNK)
            self._use_statistics(st)
        else:
            self.H_ = None
            st = WeightStatistics(P, layout)
            for i in range(0, self.N_, _CHUNK):
                rows = slice(i, i + _CHUNK)
                st.update(self._features(rows), self.w_raw_[rows] / self.w_scale_)
            self._use_statistics(st)

    @property
    def w_(self) -> np.ndarray:
        """Normalised (and operated) data ``w / rms(w)`` (computed on use)."""
        if self.w_raw_ is None:
            raise ValueError("this estimator was fitted from statistics and holds no samples")
        return self.w_raw_ / self.w_scale_

    def _attach_samples(self, rho, regressors: dict, w) -> None:
        """Give an estimator fitted from statistics its samples (references, not copies), for
        ``predict_data``, ``predict_for`` and ``residual_``."""
        self.rho_ = np.asarray(rho, dtype=float)
        self.w_raw_ = np.asarray(w, dtype=float)
        for b in self.blocks:
            b.raw = np.asarray(regressors[b.name], dtype=float)

    def _use_statistics(self, st):
        self.stats_ = st
        self.R_, self.z_, self.r0_ = st.R, st.z, st.r0

    def _features(self, rows=slice(None)) -> np.ndarray:
        """Normalised weight-space feature columns at the fitted samples ``rows`` (operated, if any)."""
        if self.rho_ is None or any(b.raw is None for b in self.blocks):
            raise ValueError("this estimator was fitted from statistics and holds no samples")
        rho = self.rho_[rows]
        H = np.empty((rho.shape[0], self.P_), order="F")
        for b in self.blocks:
            if b.function_space:
                continue
            phi = b.raw[rows] / b.scale
            if b.features is not None:
                H[:, b.columns] = b.features[rows] / b.scale
            elif b.basis is None:
                H[:, b.columns] = phi[:, None]
            else:
                H[:, b.columns] = b.basis(rho)
                H[:, b.columns] *= phi[:, None]
        if self.operator is not None:
            if rows != slice(None):
                raise ValueError("operated features exist only for all samples at once")
            H = self._operate(H)
        return H

    def _operate(self, A):
        out = np.asarray(self.operator(A), dtype=float)
        if out.ndim != 2 or out.shape[1] != A.shape[1]:
            raise ValueError(f"the operator must map (N, k) arrays to (K, k) arrays, got {out.shape} from {A.shape}")
        return out

    # -------------------------------------------------------- hyperparameters
    def _theta(self):
        th = [b.kernel.theta for b in self.blocks] + [np.log([self.noise_variance_])]
        return np.concatenate(th)

    def _bounds(self):
        bd = [b.kernel.bounds for b in self.blocks] + [np.log([self.noise_variance_bounds])]
        return np.vstack(bd)

    def _unpack(self, theta):
        kernels, i = [], 0
        for b in self.blocks:
            n = len(b.kernel.theta)
            kernels.append(b.kernel.clone_with_theta(theta[i:i + n]))
            i += n
        return kernels, float(np.exp(theta[i]))

    def _prior_weights(self, kernels, eval_gradient):
        """Prior variances s (P,) of the weights and ds/dtheta (P, n_theta_kernels)."""
        s = np.zeros(self.P_)
        n_th = sum(len(k.theta) for k in kernels)
        ds = np.zeros((self.P_, n_th))
        i = 0
        for b, k in zip(self.blocks, kernels):
            n = len(k.theta)
            if not b.function_space:
                if b.basis is None:
                    s[b.columns] = k.variance
                    ds[b.columns, i] = k.variance
                else:
                    s[b.columns], ds[b.columns, i:i + n] = weight_prior(k, b.basis)
            i += n
        return s, ds

    # -------------------------------------------------- marginal likelihood
    def log_marginal_likelihood(self, theta=None, eval_gradient=False):
        """Log marginal likelihood of the normalised data (and its gradient in log hyperparameters)."""
        theta = self._theta() if theta is None else np.asarray(theta, dtype=float)
        if self.all_weights_:
            return self._lml_weights(theta, eval_gradient)
        return self._lml_exact(theta, eval_gradient)

    def _lml_weights(self, theta, eval_gradient):
        kernels, sn2 = self._unpack(theta)
        s, ds = self._prior_weights(kernels, eval_gradient)
        N = self.N_
        R, z = self.R_, self.z_                 # H = Q R, R is (K, P) with K = min(N, P)
        K = R.shape[0]
        Hs = R * np.sqrt(s)[None, :]
        # C = sn2 I + Hs Hs^T = Lt^T Lt, from a QR of [Hs^T; sqrt(sn2) I] (no squaring of the condition)
        Lt = np.linalg.qr(np.vstack([Hs.T, np.sqrt(sn2) * np.eye(K)]), mode="r")
        logdetC = 2 * np.sum(np.log(np.abs(np.diag(Lt))))
        a = linalg.cho_solve((Lt, False), z)
        fit = z @ a + self.r0_ / sn2
        lml = -0.5 * fit - 0.5 * ((N - K) * np.log(sn2) + logdetC) - 0.5 * N * np.log(2 * np.pi)
        if not eval_gradient:
            return lml
        Ha = R.T @ a                                    # H^T alpha
        T = linalg.solve_triangular(Lt, R, trans="T")   # Lt^-T R
        diag_HGH = np.sum(T**2, axis=0)                 # diag(H^T G^-1 H)
        dl_ds = 0.5 * (Ha**2 - diag_HGH)
        Ci = linalg.cho_solve((Lt, False), np.eye(K))
        tr_Gi = (N - K) / sn2 + np.trace(Ci)
        dl_dsn2 = 0.5 * (a @ a + self.r0_ / sn2**2 - tr_Gi)
        grad = np.concatenate([ds.T @ dl_ds, [dl_dsn2 * sn2]])
        return lml, grad

    def _gram0(self, kernels, sn2, eval_gradient):
        """Function-space part ``G0 = sum_f D K D + sn2 I`` and its derivatives."""
        G0 = np.zeros((self.N_, self.N_))
        dG = []
        for b, k in zip(self.blocks, kernels):
            if b.function_space:
                D = b.regressor
                if eval_gradient:
                    K, dK = k(self.rho_, eval_gradient=True)
                    dG.append((b, D, dK))
                else:
                    K = k(self.rho_)
                G0 += D[:, None] * K * D[None, :]
        G0[np.diag_indices_from(G0)] += sn2
        return G0, dG

    @staticmethod
    def _cholesky(G):
        """Upper Cholesky factor (the upper variant is several times faster in OpenBLAS here)."""
        jitter = 0.0
        scale = np.mean(np.diag(G))
        for _ in range(8):
            try:
                return linalg.cholesky(G + jitter * np.eye(len(G)) if jitter else G, lower=False,
                                       check_finite=False)
            except linalg.LinAlgError:
                jitter = scale * 1e-12 if jitter == 0 else jitter * 100
        raise SolverError("Gram matrix is not positive definite even with jitter")

    def _exact_factors(self, theta, eval_gradient=False):
        kernels, sn2 = self._unpack(theta)
        s, ds = self._prior_weights(kernels, eval_gradient)
        G0, dG = self._gram0(kernels, sn2, eval_gradient)
        L0 = self._cholesky(G0)
        Hs = self.H_ * np.sqrt(s)[None, :]
        G0iHs = linalg.cho_solve((L0, False), Hs)
        Bp = np.eye(self.P_) + Hs.T @ G0iHs
        LB = linalg.cholesky(Bp, lower=False)
        G0iw = linalg.cho_solve((L0, False), self.w_)
        what = Hs.T @ G0iw
        alpha = G0iw - G0iHs @ linalg.cho_solve((LB, False), what)
        return dict(kernels=kernels, sn2=sn2, s=s, ds=ds, dG=dG, L0=L0, Hs=Hs, G0iHs=G0iHs,
                    LB=LB, alpha=alpha)

    def _lml_exact(self, theta, eval_gradient):
        f = self._exact_factors(theta, eval_gradient)
        N = self.N_
        fit = self.w_ @ f["alpha"]
        logdet = 2 * np.sum(np.log(np.diag(f["L0"]))) + 2 * np.sum(np.log(np.diag(f["LB"])))
        lml = -0.5 * fit - 0.5 * logdet - 0.5 * N * np.log(2 * np.pi)
        if not eval_gradient:
            return lml
        alpha = f["alpha"]
        Gi = linalg.cho_solve((f["L0"], False), np.eye(N))
        Gi -= f["G0iHs"] @ linalg.cho_solve((f["LB"], False), f["G0iHs"].T)
        grad = []
        i = 0
        dG_iter = iter(f["dG"])
        for b, k in zip(self.blocks, f["kernels"]):
            n = len(k.theta)
            if b.function_space:
                _, D, dK = next(dG_iter)
                Da = D * alpha
                DGiD = D[:, None] * Gi * D[None, :]
                for j in range(n):
                    grad.append(0.5 * (Da @ dK[:, :, j] @ Da - np.sum(DGiD * dK[:, :, j])))
            else:
                H = self.H_[:, b.columns]
                Ha = H.T @ alpha
                HGH = np.einsum("ij,ij->j", H, Gi @ H)
                dl_ds = 0.5 * (Ha**2 - HGH)
                grad.extend(f["ds"][b.columns, i:i + n].T @ dl_ds)
            i += n
        grad.append(0.5 * (alpha @ alpha - np.trace(Gi)) * f["sn2"])
        return lml, np.asarray(grad)

    # -------------------------------------------------------------------- fit
    @limits_blas
    def fit(self, rho, regressors: dict, w) -> "KernelEstimator":
        """Estimate theta_i(rho) from data (and tune hyperparameters when ``optimize``)."""
        self._setup(rho, regressors, w)
        self._build_features()
        self.basis_note_ = None
        theta0 = self._theta()
        if self.optimize and self.solver == "exact" and not self.all_weights_:
            # warm start: tune on the reduced-rank likelihood (cheap), then polish on the exact one
            warm = KernelEstimator(dict(self.kernels_), self.noise_variance_,
                                   self.noise_variance_bounds, solver="scalable", optimize=True,
                                   n_restarts=self.n_restarts, random_state=self.random_state,
                                   accuracy=max(self.accuracy, 2.0))
            warm.fit(rho, regressors, w)
            self._apply(warm._theta())
            theta0 = self._optimize(self._theta(), restarts=0, maxiter=self.polish_iterations)
            self._apply(theta0)
        elif self.optimize:
            theta0 = self._optimize(theta0)
            for _ in range(3):
                self._apply(theta0)
                if self.solver != "scalable" or self._basis_adequate():
                    break
                before = [b.basis for b in self.blocks]
                self._build_features()       # length scale moved: refit the basis, re-tune from here
                if all(_same_basis(a, b.basis) for a, b in zip(before, self.blocks)):
                    # the basis the tuned length scale asks for is the one in use (at its cap):
                    # tuning again would repeat the same optimisation
                    self.basis_note_ = "the basis is at its cap and not adequate for the tuned length scale"
                    break
                theta0 = self._optimize(self._theta(), restarts=0)
        else:
            self._apply(theta0)
        self._posterior()
        return self

    @limits_blas
    def fit_statistics(self, stats: WeightStatistics) -> "KernelEstimator":
        """Fit from :class:`WeightStatistics` of the raw data instead of the samples.

        ``stats`` must reduce ``[H | w]`` with ``H``'s columns the raw regressors (a constant
        kernel's term) and ``phi_i * basis(rho)`` (a stationary kernel's term, ``solver="scalable"``),
        as :meth:`WeightStatistics.from_samples` builds them, and hold the sums of squares of every
        regressor and of ``w``.  The posterior, the log marginal likelihood and the tuned
        hyperparameters are those of :meth:`fit` on the samples with the same bases (to round-off);
        the bases are the statistics', so they cannot be refitted when the length scale moves:
        ``basis_note_`` then says so.  Prediction works as after :meth:`fit`;
        ``predict_data``, ``predict_for`` and ``residual_`` need the samples and are not available.
        """
        if self.operator is not None:
            raise ValueError("fit_statistics: apply the operator to the data before reducing them")
        layout = {name: (basis, sl) for name, basis, sl in stats.layout}
        if set(layout) != set(self.kernels):
            raise ValueError(f"statistics of terms {sorted(layout)} do not match kernels {sorted(self.kernels)}")
        n = int(stats.n)
        if n < 1:
            raise ValueError("the statistics hold no samples")
        missing = [k for k in list(self.kernels) + ["w"] if k not in stats.sum_squares]
        if missing:
            raise ValueError(f"the statistics lack the sums of squares of {missing}")
        start, self.noise_variance_ = self._start()
        self.kernels_ = start
        self.rho_, self.N_, self.w_raw_, self.H_ = None, n, None, None
        self.w_scale_ = float(np.sqrt(stats.sum_squares["w"] / n)) or 1.0
        self.rho_range_ = tuple(stats.rho_range) if stats.rho_range is not None else None
        self.blocks = []
        col_scale = np.ones(stats.P)
        for name, kernel in start.items():
            basis, sl = layout[name]
            if (basis is None) != isinstance(kernel, ConstantKernel):
                raise ValueError(f"term {name}: a constant kernel needs one raw column, a stationary one a basis")
            scale = float(np.sqrt(stats.sum_squares[name] / n))
            if not scale > 0:
                raise ValueError(f"regressor {name} is identically zero: the data do not excite it")
            self.blocks.append(_Block(name, kernel, scale, None, basis, sl))
            col_scale[sl] = scale
        self.P_, self.all_weights_ = stats.P, True
        self._use_statistics(stats.scaled(col_scale, self.w_scale_))
        self.basis_note_ = None
        theta = self._optimize(self._theta()) if self.optimize else self._theta()
        self._apply(theta)
        if self.optimize and self.solver == "scalable" and self.rho_range_ is not None and not self._basis_adequate():
            self.basis_note_ = "the statistics' basis is not adequate for the tuned length scale"
        self._posterior()
        return self

    def fit_r_factor(self, R, n: int) -> "KernelEstimator":
        """Fit constant-parameter terms from an R factor of their raw data (a thin :meth:`fit_statistics`).

        ``R`` is an R factor of ``[phi_1 ... phi_P | w] = Q R``, or a column subset of one (columns in the
        order of ``kernels``, ``w`` last; at most ``P + 1`` rows), ``n`` the number of samples. Every term
        must have a :class:`~lpvff.gp.kernels.ConstantKernel`; the sums of squares are the column norms of ``R``.
        """
        R = np.asarray(R, dtype=float)
        names = list(self.kernels)
        P = len(names)
        if R.ndim != 2 or R.shape[1] != P + 1:
            raise ValueError(f"R must have {P + 1} columns (the terms, then w), got shape {R.shape}")
        if any(not isinstance(k, ConstantKernel) for k in self.kernels.values()):
            raise ValueError("fit_r_factor needs a ConstantKernel for every term")
        norms2 = np.sum(R**2, axis=0)
        stats = WeightStatistics(P, [(name, None, slice(j, j + 1)) for j, name in enumerate(names)],
                                 {**{name: float(norms2[j]) for j, name in enumerate(names)}, "w": float(norms2[P])})
        # a column subset of a triangular factor is not triangular: factor it again
        stats._Ra, stats.n = (stats._qr(R) if R.shape[0] > 1 else R), int(n)
        return self.fit_statistics(stats)

    def _basis_adequate(self):
        """The basis suits the tuned length scale: wide and rich enough, and not needlessly large."""
        for b in self.blocks:
            if b.basis is None:
                continue
            rr = (self.rho_range_ if b.source is None else
                  (np.min(b.source.points, axis=0), np.max(b.source.points, axis=0)))
            if not _basis_suits(b.basis, b.kernel, rr, self.accuracy):
                return False
        return True

    def _optimize(self, theta0, restarts=None, maxiter=15000):
        bounds = self._bounds()
        restarts = self.n_restarts if restarts is None else restarts

        def obj(th):
            try:
                lml, g = self.log_marginal_likelihood(th, eval_gradient=True)
            except (linalg.LinAlgError, SolverError):
                return 1e25, np.zeros_like(th)
            if not np.isfinite(lml):
                return 1e25, np.zeros_like(th)
            return -lml, -g

        rng = np.random.default_rng(self.random_state)
        starts = [np.clip(theta0, bounds[:, 0], bounds[:, 1])]
        for _ in range(restarts):
            starts.append(rng.uniform(bounds[:, 0], bounds[:, 1]))
        best = None
        for th in starts:
            res = optimize.minimize(obj, th, jac=True, method="L-BFGS-B", bounds=bounds,
                                    options={"maxiter": maxiter})
            if best is None or res.fun < best.fun:
                best = res
        return best.x

    def _apply(self, theta):
        kernels, sn2 = self._unpack(theta)
        for b, k in zip(self.blocks, kernels):
            b.kernel = k
        self.kernels_ = {b.name: b.kernel for b in self.blocks}
        self.noise_variance_ = sn2

    def _posterior(self):
        theta = self._theta()
        self.log_marginal_likelihood_value_ = float(self.log_marginal_likelihood(theta))
        kernels, sn2 = self._unpack(theta)
        s, _ = self._prior_weights(kernels, False)
        sq = np.sqrt(s)
        if self.all_weights_:
            Hs = self.R_ * sq[None, :]
            Lt = np.linalg.qr(np.vstack([Hs, np.sqrt(sn2) * np.eye(self.P_)]), mode="r")
            v = linalg.cho_solve((Lt, False), Hs.T @ self.z_)
            self.weight_mean_ = sq * v
            Bi = linalg.cho_solve((Lt, False), np.eye(self.P_))
            self.weight_cov_ = sn2 * sq[:, None] * Bi * sq[None, :]
            self.alpha_ = None
        else:
            f = self._exact_factors(theta)
            self.factors_ = f
            # weights by generalised least squares in P dimensions (Woodbury), then
            # alpha = G0^-1 (w - H m): avoids H^T alpha with alpha of size 1/sigma^2
            self.weight_mean_ = sq * linalg.cho_solve((f["LB"], False), f["Hs"].T @ linalg.cho_solve((f["L0"], False), self.w_))
            self.alpha_ = linalg.cho_solve((f["L0"], False), self.w_ - self.H_ @ self.weight_mean_)
            f["alpha"] = self.alpha_
            Bi = linalg.cho_solve((f["LB"], False), np.eye(self.P_))
            self.weight_cov_ = sq[:, None] * Bi * sq[None, :]

    @property
    def residual_(self) -> np.ndarray:
        """Residual ``w - fitted w`` at the fitted samples, physical units (computed on demand)."""
        return (self.w_ - self.predict_data()) * self.w_scale_

    # --------------------------------------------------------------- predict
    def _block(self, name) -> _Block:
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(f"unknown term {name!r}; terms are {[b.name for b in self.blocks]}")

    def feature_matrix(self, name: str, rho_star, derivative=0, part=None) -> np.ndarray:
        """``F`` (n*, P) with ``F @ weight_mean_`` the posterior mean of ``d^derivative theta_name`` at
        ``rho_star`` in physical units (weight-space terms): the term's features in its columns, scaled.

        ``part`` (a sum kernel's part: its position or label, ``"trig"``, ``"se"``, ...) keeps only that
        part's columns.  The rows of several terms add: ``F`` of a sum of parameters is the sum of their
        ``F`` (``Identification.theta_sum``), and its band is ``sqrt(diag(F weight_cov_ F^T))``.
        """
        b = self._block(name)
        if b.function_space:
            raise ValueError(f"term {name!r} is fitted in function space (exact solver): it has no weights")
        rho_star = np.atleast_1d(np.asarray(rho_star, dtype=float))
        F = np.zeros((rho_star.shape[0], self.P_))
        if b.basis is None:
            F[:, b.columns] = 0.0 if np.any(derivative) else 1.0
        else:
            F[:, b.columns] = b.basis(rho_star, derivative)
        if part is not None:
            if not isinstance(b.kernel, SumKernel):
                raise ValueError(f"term {name!r} has no parts: its kernel is not a sum")
            keep = b.basis.slices[b.kernel.part_index(part)]
            cols = np.arange(b.columns.start, b.columns.stop)
            drop = np.ones(cols.size, bool)
            drop[keep] = False
            F[:, cols[drop]] = 0.0
        return F * (self.w_scale_ / b.scale)

    @limits_blas
    def predict(self, name: str, rho_star, derivative: int = 0, return_std: bool = False, part=None):
        """Posterior mean (and standard deviation) of ``d^derivative theta_name / d rho^derivative``.

        ``part``: for a sum kernel, the posterior of one of its parts (position or label) alone.
        """
        b = self._block(name)
        rho_star = np.atleast_1d(np.asarray(rho_star, dtype=float))
        unit = self.w_scale_ / b.scale
        if not b.function_space:
            F = self.feature_matrix(name, rho_star, derivative, part)[:, b.columns]
            m = F @ self.weight_mean_[b.columns]
            if not return_std:
                return m
            C = self.weight_cov_[b.columns, b.columns]
            var = np.sum((F @ C) * F, axis=1)       # diag(F C F^T) by one matrix product
            return m, np.sqrt(np.maximum(var, 0))
        k = b.kernel
        if part is not None:
            if not isinstance(k, SumKernel):
                raise ValueError(f"term {name!r} has no parts: its kernel is not a sum")
            k = k.parts[k.part_index(part)]
        Ks = k(rho_star, self.rho_, dx=derivative)            # (n*, N)
        m = Ks @ (b.regressor * self.alpha_)
        if not return_std:
            return m * unit
        f = self.factors_
        V = (b.regressor[:, None] * Ks.T)                       # D K(rho, rho*)
        G0iV = linalg.cho_solve((f["L0"], False), V)
        corr = f["G0iHs"].T @ V
        quad = np.sum(V * G0iV, axis=0) - np.sum(corr * linalg.cho_solve((f["LB"], False), corr), axis=0)
        prior = np.array([k(np.array([x]), dx=derivative, dy=derivative)[0, 0] for x in rho_star])
        return m * unit, np.sqrt(np.maximum(prior - quad, 0)) * unit

    def predict_for(self, w, name: str, rho_star) -> np.ndarray:
        """Posterior mean of ``theta_name`` had the data been ``w``: same regressors and hyperparameters.

        The posterior mean is linear in ``w``; this applies the fitted smoother to another
        target (weight-space features only, i.e. the scalable solver or constant kernels).
        With a noise-free target ``w = sum_i theta_i phi_i`` built from the true parameters
        it isolates the bias that the prior (regularisation) alone causes (book chapter 6).
        """
        if not self.all_weights_:
            raise ValueError("predict_for needs weight-space features (solver='scalable')")
        w = np.asarray(w, dtype=float)
        if self.operator is not None:
            if w.shape != self.rho_.shape:
                raise ValueError(f"w must have the {self.rho_.size} samples of the fit, got shape {w.shape}")
            w = self._operate(w[:, None])[:, 0]
        w = w / self.w_scale_
        if w.shape != (self.N_,):
            raise ValueError(f"w must have the {self.N_} samples of the fit, got shape {w.shape}")
        kernels, sn2 = self._unpack(self._theta())
        s, _ = self._prior_weights(kernels, False)
        # (H^T H + sn2 S^-1) a = H^T w, by least squares on the stacked system (no squaring)
        H = self.H_ if self.H_ is not None else self._features()
        A = np.vstack([H, np.diag(np.sqrt(sn2 / s))])
        a = np.linalg.lstsq(A, np.concatenate([w, np.zeros(self.P_)]), rcond=None)[0]
        b = self._block(name)
        rho_star = np.atleast_1d(np.asarray(rho_star, dtype=float))
        F = np.ones((rho_star.shape[0], 1)) if b.basis is None else b.basis(rho_star)
        return F @ a[b.columns] * self.w_scale_ / b.scale

    def linear_smoother(self) -> tuple:
        """``(H, A)`` with the posterior mean of the weights ``a = A H^T w`` (normalised units: ``w``
        over ``w_scale_``, the features of :meth:`feature_matrix` over each term's scale): ``H`` the
        normalised features at the fitted samples (operated, if any), ``A`` the weights' posterior
        covariance over the noise variance.  What another noise in ``w`` does to the estimate
        (:mod:`lpvff.identification.rounding`).  Weight-space fits only."""
        if not self.all_weights_:
            raise ValueError("a linear smoother in weight space needs solver='scalable' (or constant kernels)")
        _, sn2 = self._unpack(self._theta())
        return (self.H_ if self.H_ is not None else self._features()), self.weight_cov_ / sn2

    def predict_data(self) -> np.ndarray:
        """Fitted normalised w at the data points."""
        if self.H_ is None:
            n = self.w_.size          # the attached samples' (of a fit from statistics: not N_)
            out = np.zeros(n)
            for i in range(0, n, _CHUNK):
                out[i:i + _CHUNK] = self._features(slice(i, i + _CHUNK)) @ self.weight_mean_
            return out
        out = np.zeros(self.N_)
        for b in self.blocks:
            if not b.function_space:
                out += self.H_[:, b.columns] @ self.weight_mean_[b.columns]
            else:
                K = b.kernel(self.rho_)
                out += b.regressor * (K @ (b.regressor * self.alpha_))
        return out

    @limits_blas
    def held_out_sse(self, folds: int = 5) -> float:
        """Blocked cross-validation: held-out residual energy of the posterior mean (physical units).

        The fitted rows are cut into ``folds`` contiguous blocks; for each, the posterior mean of the
        weights with the tuned hyperparameters is computed from the other blocks and its residual on the
        held-out block summed.  Weight-space fits with their samples only (``solver="scalable"`` or
        constant kernels, after :meth:`fit`).
        """
        if not self.all_weights_:
            raise ValueError("held_out_sse needs weight-space features (solver='scalable')")
        H = self.H_ if self.H_ is not None else self._features()
        w = self.w_
        kernels, sn2 = self._unpack(self._theta())
        s, _ = self._prior_weights(kernels, False)
        reg = np.diag(np.sqrt(sn2 / np.maximum(s, 1e-300)))
        edges = np.linspace(0, w.size, int(folds) + 1).astype(int)
        sse = 0.0
        P = self.P_
        # each block's rows [H_b, w_b] reduced once by QR to P + 1 rows (R_b and Q_b^T w_b): the
        # regularised least squares [H; reg] coef = [w; 0] of the other blocks is then the one of
        # their stacked reductions, a small problem (no squaring of the condition, as a Gram would)
        parts = [np.column_stack([H[a:b], w[a:b]]) for a, b in zip(edges[:-1], edges[1:])]
        reduced = [np.linalg.qr(Ab, mode="r") if Ab.shape[0] > P + 1 else Ab for Ab in parts]
        prior = np.column_stack([reg, np.zeros(P)])
        for j, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            A = np.vstack([r for i, r in enumerate(reduced) if i != j] + [prior])
            R = np.linalg.qr(A, mode="r")
            d = np.abs(np.diag(R[:P, :P]))
            if d.min() > HELD_OUT_RCOND * d.max():
                coef = linalg.solve_triangular(R[:P, :P], R[:P, P])
            else:                                    # near singular: lstsq truncates it
                coef = np.linalg.lstsq(A[:, :P], A[:, P], rcond=None)[0]
            sse += float(np.sum((w[a:b] - H[a:b] @ coef) ** 2))
        return sse * self.w_scale_**2

    # ----------------------------------------------------------------- report
    def hyperparameters(self) -> dict:
        """Tuned hyperparameters in physical units (variances of theta_i, length scales in rho)."""
        out = {}
        for b in self.blocks:
            unit = (self.w_scale_ / b.scale) ** 2
            for h in b.kernel.hyperparameters:
                val = h.value * unit if "variance" in h.name.split("_") else h.value
                out[f"{b.name}_{h.name}"] = float(val)
            if b.basis is not None:
                out[f"{b.name}_basis_functions"] = int(b.basis.M)
        out["noise_variance"] = float(self.noise_variance_ * self.w_scale_**2)
        return out

    def log_marginal_likelihood_physical(self) -> float:
        """Log marginal likelihood of the data in physical units of w."""
        return float(self.log_marginal_likelihood_value_ - self.N_ * np.log(self.w_scale_))

    def parameter_function(self, name: str) -> ParameterFunction:
        """The posterior mean of ``theta_name`` as a :class:`~lpvff.gp.functions.ParameterFunction`.

        Constant kernels give a constant, weight-space terms their basis weights, function-space
        terms (exact solver) the representer ``sum_n c_n k(rho, rho_n)``; all in physical units,
        so ``parameter_function(name)(rho, d)`` equals ``predict(name, rho, d)``.
        """
        b = self._block(name)
        unit = self.w_scale_ / b.scale
        if not b.function_space:
            if b.basis is None:
                return functions.constant(float(self.weight_mean_[b.columns][0] * unit),
                                          1 if np.ndim(self.rho_) == 1 or b.source is not None
                                          else int(np.shape(self.rho_)[1]))
            return functions.BasisExpansion(b.basis, self.weight_mean_[b.columns] * unit)
        return functions.Representer(b.kernel, np.array(self.rho_, copy=True), b.regressor * self.alpha_ * unit)


# --------------------------------------------------- hyperparameter uncertainty
@dataclass
class LengthScaleMixture:
    """Posterior of the parameters with one term's length scale integrated out (see :func:`integrate_length_scale`).

    A mixture of the Gaussian posteriors of ``components`` (one per grid length scale)
    with ``weights`` proportional to their marginal likelihoods; mean and standard
    deviation by the laws of total expectation and variance.
    """

    term: str
    length_scales: np.ndarray
    log_marginal_likelihoods: np.ndarray
    weights: np.ndarray
    components: list = field(repr=False)
    bases: list = field(default_factory=list, repr=False)   # the Hilbert bases that served the grid
    capped: bool = False     # a grid length scale wanted more basis functions than GRID_MAX_BASIS

    def _active(self):
        return [(wk, c) for wk, c in zip(self.weights, self.components) if wk > 1e-12]

    @property
    def active_components(self) -> list:
        """The components that carry weight (the others do not enter the mixture's mean and band)."""
        return [c for _, c in self._active()]

    @limits_blas
    def predict(self, name: str, rho_star, derivative: int = 0, return_std: bool = False):
        """Mixture mean (and standard deviation) of ``d^derivative theta_name / d rho^derivative``."""
        parts = [(wk, c.predict(name, rho_star, derivative, True)) for wk, c in self._active()]
        total = sum(wk for wk, _ in parts)
        mean = sum(wk * m for wk, (m, _) in parts) / total
        if not return_std:
            return mean
        var = sum(wk * (s**2 + (m - mean) ** 2) for wk, (m, s) in parts) / total
        return mean, np.sqrt(var)

    def predict_for(self, w, name: str, rho_star) -> np.ndarray:
        """Mixture of the components' smoothers applied to another target ``w`` (weights kept)."""
        parts = [(wk, c.predict_for(w, name, rho_star)) for wk, c in self._active()]
        return sum(wk * m for wk, m in parts) / sum(wk for wk, _ in parts)

    def parameter_function(self, name: str) -> ParameterFunction:
        """The mixture's posterior mean of ``theta_name`` (a :class:`~lpvff.gp.functions.Mixture`)."""
        active = self._active()
        return functions.mixture([wk for wk, _ in active], [c.parameter_function(name) for _, c in active])

    @property
    def effective_components(self) -> float:
        """``1 / sum(weights^2)``: about 1 when the data pin the length scale down."""
        return float(1 / np.sum(self.weights**2))


GRID_MAX_BASIS = 256
"""Largest number of basis functions of one shared basis of :func:`integrate_length_scale`."""

GRID_CHEAP_BASIS = 64
"""A grid point may use up to this many functions of a shared basis (or 1.5 times its own rule's
number, if more): the optimiser's steps cost O(M^3), so a shared basis must not make them much dearer."""


def _length_scale_groups(rho_range, ells, accuracy: float, cap: int = GRID_MAX_BASIS):
    """Split a sorted length-scale grid into runs that one Hilbert basis serves.

    The Laplacian eigenfunctions of a domain do not depend on the length scale: a basis whose domain
    is as wide as the rule of :meth:`HilbertBasis.for_data` asks for the run's largest length scale
    serves every length scale ``l`` of the run with its first ``M(l) = ceil(M_rule(l) L / L_rule(l))``
    functions (``L`` the half width: at least the rule's frequency cut-off ``pi M / 2L``, in a domain
    at least as wide as the rule's).  Where the rule's domain does not depend on ``l`` (short length
    scales) this is exactly the rule's basis; where it grows with ``l`` a wider domain needs more
    functions, so a run grows only while its smallest length scale needs at most
    ``max(GRID_CHEAP_BASIS, 1.5 M_rule)`` functions, and never more than ``cap``.  Returns ``[(indices, basis, [M(l) per index])]`` and whether a length scale needed
    more than ``cap`` functions (it then gets ``cap``, as :meth:`HilbertBasis.for_data` would give it).
    """
    rr = np.asarray(rho_range, dtype=float)
    own = [HilbertBasis.for_data(rr, float(l), accuracy=accuracy, max_M=10**6) for l in ells]

    def need(k, L):      # the rule's functions of length scale k, stretched to the half width L
        return int(np.ceil(own[k].M * L / own[k].half_width * (1 - 1e-12)))

    groups, capped, i = [], False, 0
    while i < len(ells):
        j = i
        allowed = min(cap, max(GRID_CHEAP_BASIS, int(1.5 * own[i].M)))
        while j + 1 < len(ells) and need(i, own[j + 1].half_width) <= allowed:
            j += 1
        L = own[j].half_width
        Ms = [int(np.clip(need(k, L), 8, cap)) for k in range(i, j + 1)]
        capped |= need(i, L) > cap
        groups.append((list(range(i, j + 1)), HilbertBasis(own[j].center, L, max(Ms)), Ms))
        i = j + 1
    return groups, capped


@limits_blas
def integrate_length_scale(estimator: KernelEstimator, rho, regressors: dict, w, term: str,
                           n_grid: int = 25, one_pass: bool = True) -> LengthScaleMixture:
    """Integrate the length scale of ``term``'s squared-exponential kernel out of the posterior.

    The marginal-likelihood ("empirical Bayes") estimate plugs in the single most likely
    length scale; when the data pin it down poorly (a parameter excited only in parts of
    the rho range) the plugged-in posterior band is too narrow, because records whose
    likelihood prefers another length scale interpolate differently (Rasmussen and
    Williams 2006, Sec. 5.2).  Here ``log l`` gets a flat prior on ``n_grid`` equally
    spaced points spanning the kernel's length-scale bounds; at each point the other
    hyperparameters are re-tuned by marginal likelihood (a profile, starting from
    ``estimator``'s), and the posteriors are mixed with weights proportional to the
    marginal likelihoods.  ``estimator`` must be fitted; ``rho, regressors, w`` are its data.

    With ``one_pass`` (the default; scalable solver, no operator) the data are read once per
    shared basis (:func:`_length_scale_groups`: a few bases serve the whole grid) and reduced to
    :class:`WeightStatistics`; every grid point and every optimiser step is then algebra in the
    basis size, independent of N.  ``one_pass=False`` refits on the samples at every grid point
    (the former method, kept for comparison).  The mixture's ``bases`` and ``capped`` say which
    bases served the grid and whether a length scale wanted more than ``GRID_MAX_BASIS`` functions.
    """
    kernels = {b.name: b.kernel for b in estimator.blocks}
    if term not in kernels or not isinstance(kernels[term], SquaredExponential):
        raise ValueError(f"term {term!r} has no squared-exponential kernel to integrate over")
    if n_grid < 2:
        raise ValueError(f"n_grid must be at least 2, got {n_grid}")
    k0 = kernels[term]
    lo, hi = k0.length_scale_bounds
    ells = np.exp(np.linspace(np.log(lo), np.log(hi), int(n_grid)))

    def estimator_for(ell):
        ks = dict(kernels)
        ks[term] = SquaredExponential(k0.variance, float(ell), k0.variance_bounds, (float(ell), float(ell)))
        return KernelEstimator(ks, estimator.noise_variance_, estimator.noise_variance_bounds,
                               solver=estimator.solver, n_restarts=0, random_state=estimator.random_state,
                               accuracy=estimator.accuracy, polish_iterations=estimator.polish_iterations,
                               operator=estimator.operator)

    comps, lml, bases, capped = [None] * ells.size, np.zeros(ells.size), [], False
    if one_pass and estimator.solver == "scalable" and estimator.operator is None:
        groups, capped = _length_scale_groups(estimator.rho_range_, ells, estimator.accuracy)
        for idx, basis, Ms in groups:
            bases.append(basis)
            st = WeightStatistics.reduce(
                rho, regressors, w, {b.name: (basis if b.name == term else b.basis) for b in estimator.blocks})
            for k, M in zip(idx, Ms):
                cols, layout, P = [], [], 0
                for name, bs, sl in st.layout:
                    m = M if name == term else sl.stop - sl.start
                    cols.append(np.arange(sl.start, sl.start + m))
                    layout.append((name, HilbertBasis(bs.center, bs.half_width, m) if name == term else bs,
                                   slice(P, P + m)))
                    P += m
                est = estimator_for(ells[k]).fit_statistics(st.subset(np.concatenate(cols), layout))
                est._attach_samples(rho, regressors, w)
                comps[k], lml[k] = est, est.log_marginal_likelihood_value_
    else:
        for k, ell in enumerate(ells):
            est = estimator_for(ell).fit(rho, regressors, w)
            comps[k], lml[k] = est, est.log_marginal_likelihood_value_
            if est._block(term).basis is not None:
                bases.append(est._block(term).basis)
    wts = np.exp(lml - lml.max())
    return LengthScaleMixture(term, ells, lml, wts / wts.sum(), comps, bases=bases, capped=bool(capped))
