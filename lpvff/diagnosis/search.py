"""Closing the loop on measured data: find what the baseline feedforward model lacks.

:func:`diagnose` works in the force domain with the inverse model

    u(t) = sum_j theta_j phi_j(t)          (linear in the parameters)

whose baseline is the paper's structure ``u = theta_v y' + theta_a y''`` with constant
parameters. Candidate effects add regressor columns (or, for the delay, shift all of them in
time). Every model is fitted, and scored, by the one estimator of the package,
:class:`lpvff.gp.estimator.KernelEstimator`, with a :class:`~lpvff.gp.kernels.ConstantKernel` per
column: each parameter has a Gaussian prior whose variance, like the noise variance, is tuned
by type-II maximum likelihood, the parameters are the posterior means, and the score of a
model is its log marginal likelihood in physical units
(:meth:`~lpvff.gp.estimator.KernelEstimator.log_marginal_likelihood_physical`; models with
different columns for the same target on the same samples are comparable).

The evidence of a candidate comes from weight statistics, not from a refit on the samples: at
every step one QR factorisation of all fixed candidate columns and the target on the evidence
data gives ``R``; the R factor of any subset S of the columns with the target is the R factor
of ``R[:, S + target]`` (``||w - H_S a||^2 = ||z - R_S a||^2 + r0``), and
:meth:`~lpvff.gp.estimator.KernelEstimator.fit_r_factor` takes it from there.

Preprocessing (the inverse-model identification recipe of the EMPS benchmark):

1. zero-phase Butterworth low-pass (order 4, ``min(100 Hz, fs/10)``) of ``y``;
   derivatives by central differences at the full rate;
2. every candidate regressor is built at the full rate (signs, sin/cos, products);
3. *parallel filtering*: every column and ``u`` go through the same zero-phase
   Chebyshev-I low-pass (order 8, 0.05 dB, cutoff ``0.8 / q_fit`` of Nyquist, as
   MATLAB/SciPy ``decimate``), the edges are trimmed, and every ``q``-th sample
   is kept. A delay ``tau`` of the regressors is applied to the filtered columns (the
   filter commutes with a time shift): an index shift for whole samples, cubic
   interpolation of the band-limited filtered column in between.

Two values of ``q`` are used. ``q_fit = round(fs / 100)`` (10 at 1 kHz) gives the parameters and
the error metrics (the published convention). The evidence needs residuals that are close to
white, so its data are the same filtered signals thinned out to every ``q_evidence``-th sample,
``q_evidence`` the smallest of ``q_fit * (1, 2, 5, 10, 20)`` for which the least-squares
residual of the *richest* candidate model has lag-1 autocorrelation <= 0.1.

Decision rule: the best candidate is added when its evidence gain minus the search penalty
``log(number of grid points)`` exceeds ``THRESHOLD = 10`` nats. For a column that does
nothing, twice the gain is at most a chi-square variable with as many degrees of freedom as the
columns added, so ``P(gain > 10) <= P(chi2_2 > 20) = e^-10``; the union bound over a grid of N
trial values is removed by the ``log N`` penalty.

Two safeguards against a *systematic* remainder that no candidate describes:

* blocked cross-validation: the evidence data are cut into ``CV_FOLDS = 5`` contiguous blocks;
  the model with the candidate (its searched parameter chosen on the training blocks) must leave
  at most ``CV_MAX_RATIO = 0.5`` of the held-out residual energy of the model without it
  (least-squares fits on the training blocks: a check of prediction, not a second evidence);
* the stick regime: once a friction term is in the model, the evidence data with
  ``|velocity| < STICK_FRACTION * max|velocity|`` (2 %) are left out, and the parameters of
  models with friction are fitted on the moving samples (the error metrics stay on all samples).

Candidates and the terms of the feedforward model spec (``DiagnosisResult.spec()``; the format of
``identify --model``, ``"integrations": 2``, each force-domain column the second derivative of a
w-domain regressor):

=========================  ==========================  =================================================
effect                     force-domain column(s)      spec term (``regressor``, ``kernel``)
=========================  ==========================  =================================================
(baseline)                 ``y'``, ``y''``              ``integral`` / ``position``, constant
``coulomb_friction``       ``tanh(y'/eps)`` (0: sign)   ``coulomb``, constant (``"smoothing": eps``)
``force_offset``           ``1``                        ``offset``, constant
``asymmetric_friction``    ``y' [y'>0]``, ``[y'>0]``    ``viscous_positive`` / ``coulomb_positive``
                                                        (force ``y'`` resp. ``1`` while ``y' > 0``,
                                                        0 otherwise), constant
``jerk``                   ``y'''``                     ``velocity``, constant
``snap``                   ``d2/dt2 (theta_s(p) y'')``  ``acceleration``, kernel ``polynomial`` (new:
                                                        degree 2 in ``p = (y - center) / scale``)
``cogging``                ``sin, cos(2 pi y / P)``     ``cogging`` with ``"period": P``, constant
``delay``                  all columns at ``t + tau``   top-level ``"delay": tau`` (new key)
``position_dependent_      ``P_k(p)``, k = 1..4         ``legendre`` (Legendre polynomials of
force``                    (Legendre)                   ``p``, ``"degree": 4``), constant
=========================  ==========================  =================================================

The snap candidate is a quadratic ``theta_s`` (three constant-kernel columns), not yet a
squared-exponential kernel in rho: the estimator's weight-space features are ``phi_i(t) b_j(rho)``,
and the force-domain features ``d2/dt2 (b_j(rho) y'')`` need the chain rule in the estimator
(the lead's callable regressors). Cogging periods are searched on a grid uniform in 1/P down to
the shortest period still inside the fit band at low speed; on long records (more than
``LONG_RECORD`` samples) the grid, its refinement and cross-validation use the quasi-stationary
approximation of the filtered column (``sin(2 pi y / P)`` where the line ``|y'| / P`` is inside the
filter's pass band, 0 where it is not), and only the accepted period is filtered exactly.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, optimize, signal
from scipy.interpolate import CubicSpline

from lpvff.data.io import Record
from lpvff.errors import DataError, LpvffError
from lpvff.gp.estimator import KernelEstimator
from lpvff.gp.functions import Polynomial, constant
from lpvff.gp.kernels import ConstantKernel
from lpvff.identification.identify import STICK_FRACTION, identify
from lpvff.model.spec import FeedforwardModel, ModelSpec, Reference, Term

__all__ = [
    "diagnose", "DiagnosisResult", "Model", "evidence", "filtered_columns", "refit", "evaluate",
    "EFFECTS", "THRESHOLD", "PUBLISHED_EMPS", "ModelFeedforward", "plot_tracking",
]

#: Evidence threshold [nats] after the search penalty.
THRESHOLD = 10.0
#: The candidate effects, in the order they are tried.
EFFECTS = ("coulomb_friction", "force_offset", "asymmetric_friction", "jerk", "snap", "cogging", "delay",
           "position_dependent_force")
#: Degree of the Legendre expansion of a position-dependent force (constant excluded: that is the offset).
POSITION_DEGREE = 4
#: Records longer than this (samples) search the cogging period on quasi-stationary columns.
LONG_RECORD = 50_000
#: The published EMPS reference models (Janot, Gautier, Brunot 2019).
PUBLISHED_EMPS = {
    "symmetric": {"M": 95.1089, "Fv": 203.5034, "Fc": 20.3935, "offset": -3.1648,
                  "relative_error_estimation": 0.0408, "relative_error_validation": 0.0598},
    "asymmetric": {"M": 95.1540, "Fv+": 166.7061, "Fc+": 20.1440, "Fv-": 240.4236, "Fc-": 20.6277,
                   "relative_error_estimation": 0.0311},
}

_COLUMNS_OF = {
    "coulomb_friction": ("coulomb",),
    "force_offset": ("offset",),
    "asymmetric_friction": ("velocity_positive", "coulomb_positive"),
    "jerk": ("jerk",),
    "snap": ("snap", "snap_p", "snap_p2"),
    "cogging": ("cogging_sin", "cogging_cos"),
    "delay": (),
    "position_dependent_force": tuple(f"position_p{k}" for k in range(1, POSITION_DEGREE + 1)),
}
#: The spec term of each effect: (term name, regressor, kernel, force-domain columns).
_TERMS = {
    "baseline": [("velocity", "integral", "constant", ("velocity",)),
                 ("acceleration", "position", "constant", ("acceleration",))],
    "coulomb_friction": [("coulomb", "coulomb", "constant", ("coulomb",))],
    "force_offset": [("offset", "offset", "constant", ("offset",))],
    "asymmetric_friction": [("velocity_positive", "viscous_positive", "constant", ("velocity_positive",)),
                            ("coulomb_positive", "coulomb_positive", "constant", ("coulomb_positive",))],
    "jerk": [("jerk", "velocity", "constant", ("jerk",))],
    "snap": [("snap", "acceleration", "polynomial", ("snap", "snap_p", "snap_p2"))],
    "cogging": [("cogging", "cogging", "constant", ("cogging_sin", "cogging_cos"))],
    "delay": [],
    "position_dependent_force": [("position_force", "legendre", "constant",
                                  _COLUMNS_OF["position_dependent_force"])],
}
_LAG1_MAX = 0.1
_MAX_PERIODS = 1600         # cap of the cogging grid
_EVIDENCE_TOP = 10          # periods of least residual at which the cogging evidence is computed
_DELAY_TOP = 5              # delays of least residual at which the evidence is computed
_SCREEN_ROWS = 20_000       # rows of the evidence data used to screen the cogging grid on long records
_Q_MULTIPLES = (1, 2, 5, 10, 20)
_MIN_EVIDENCE_SAMPLES = 100


# --------------------------------------------------------------------------
# evidence: the KernelEstimator with a constant kernel per column
# --------------------------------------------------------------------------


def _estimator(names, R=None, n=None) -> KernelEstimator:
    """The constant-kernel estimator for columns ``names``; with the weight statistics ``R, n``
    its hyperparameters start at the least-squares values (prior variance theta_ls^2, noise the
    residual variance, in the estimator's normalised units): the optimiser then needs few steps."""
    if R is None:
        return KernelEstimator({nm: ConstantKernel(1.0) for nm in names}, n_restarts=0)
    p = len(names)
    rms = np.sqrt(np.sum(R**2, axis=0) / n)
    rms[rms == 0] = 1.0
    Rn = R / rms[None, :]
    a = np.linalg.lstsq(Rn[:, :p], Rn[:, p], rcond=None)[0]
    r2 = max(float(np.sum(Rn[:, p] ** 2) - np.sum((Rn[:, :p] @ a) ** 2)), 0.0) / n
    kernels = {nm: ConstantKernel(float(np.clip(a[j] ** 2, 1e-8, 1e8))) for j, nm in enumerate(names)}
    return KernelEstimator(kernels, noise_variance=float(np.clip(r2, 1e-11, 1.0)), n_restarts=0)


def _fitted(names, R, n) -> KernelEstimator:
    return _estimator(names, R, n).fit_r_factor(R, n)


def _r_of(X: np.ndarray, u: np.ndarray) -> np.ndarray:
    """R factor of ``[X | u]`` (the weight statistics of a design and its target)."""
    return linalg.qr(np.column_stack([X, u]), mode="r", check_finite=False)[0][:X.shape[1] + 1]


def evidence(X, u, names=None, return_estimator: bool = False):
    """Log marginal likelihood [nats, physical units of ``u``] of ``u = X theta + e`` by
    :class:`~lpvff.gp.estimator.KernelEstimator` with a constant kernel per column (prior
    variances and noise variance tuned by type-II maximum likelihood)."""
    X = np.asarray(X, dtype=float)
    names = list(names) if names is not None else [f"c{j}" for j in range(X.shape[1])]
    est = _fitted(names, _r_of(X, np.asarray(u, float)), X.shape[0])
    value = est.log_marginal_likelihood_physical()
    return (value, est) if return_estimator else value


class _Statistics:
    """One QR of all fixed candidate columns and the target on the evidence data; the evidence
    of any subset of the columns from it."""

    def __init__(self, names, X, u):
        self.names = list(names)
        self.index = {n: j for j, n in enumerate(self.names)}
        self.n = X.shape[0]
        self.R = _r_of(X, u)
        self._cache = {}

    def evidence(self, names) -> float:
        key = tuple(names)
        if key not in self._cache:
            cols = [self.index[n] for n in names] + [len(self.names)]
            est = _fitted(names, self.R[:, cols], self.n)
            self._cache[key] = est.log_marginal_likelihood_physical()
        return self._cache[key]


# --------------------------------------------------------------------------
# filtering and regressors
# --------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def _cheby_sos(q: int):
    return signal.cheby1(8, 0.05, 0.8 / q, output="sos")


@functools.lru_cache(maxsize=16)
def _cheby_zi(q: int):
    return signal.sosfilt_zi(_cheby_sos(q))


def _parallel_filter(X: np.ndarray, q: int) -> np.ndarray:
    """The decimation filter of ``decimate`` (zero phase), applied to the columns of X: SciPy's
    ``sosfiltfilt`` (odd extension, default pad length) with its initial conditions computed once."""
    if q <= 1:
        return X
    sos, zi = _cheby_sos(q), _cheby_zi(q)
    X = np.asarray(X, dtype=float)
    one = X.ndim == 1
    if one:
        X = X[:, None]
    edge = 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))
    if X.shape[0] <= edge:
        out = signal.sosfiltfilt(sos, X, axis=0)
        return out[:, 0] if one else out
    ext = np.concatenate([2 * X[:1] - X[edge:0:-1], X, 2 * X[-1:] - X[-2:-edge - 2:-1]], axis=0)
    z = zi[:, :, None]
    y, _ = signal.sosfilt(sos, ext, axis=0, zi=z * ext[:1][None, :, :])
    y = y[::-1]
    y, _ = signal.sosfilt(sos, y, axis=0, zi=z * y[:1][None, :, :])
    out = y[::-1][edge:-edge]
    return out[:, 0] if one else out


def _lag1(x: np.ndarray) -> float:
    x = x - x.mean()
    return float(x[1:] @ x[:-1] / (x @ x))


def _raw_column(name, sig, eps=0.0, basis=(0.0, 1.0), period=None) -> np.ndarray:
    """One force-domain regressor column from the motion signals ``(pos, vel, acc, jerk, snap)``."""
    pos, vel, acc, jerk, snap = sig
    c0, sc = basis
    if name == "velocity":
        return vel
    if name == "acceleration":
        return acc
    if name == "coulomb":
        return np.sign(vel) if eps <= 0 else np.tanh(vel / eps)
    if name == "offset":
        return np.ones_like(vel)
    if name == "velocity_positive":
        return vel * (vel > 0)
    if name == "coulomb_positive":
        return (vel > 0).astype(float)
    if name == "jerk":
        return jerk
    # theta_snap(p) = s0 + s1 p + s2 p^2 (p the scaled position) in the force
    # u = d2/dt2 (theta_snap(p) y''): columns d2/dt2 (p^k y''), k = 0, 1, 2
    p, dp, ddp = (pos - c0) / sc, vel / sc, acc / sc
    if name == "snap":
        return snap
    if name == "snap_p":
        return p * snap + 2 * dp * jerk + ddp * acc
    if name == "snap_p2":
        return p**2 * snap + 4 * p * dp * jerk + (2 * dp**2 + 2 * p * ddp) * acc
    if name == "cogging_sin":
        return np.sin(2 * np.pi * pos / period)
    if name == "cogging_cos":
        return np.cos(2 * np.pi * pos / period)
    if name.startswith("position_p"):
        # f(p) = sum_k c_k P_k(p), Legendre polynomials of the scaled position p in [-1, 1]
        k = int(name[len("position_p"):])
        return np.polynomial.legendre.legval(p, np.eye(POSITION_DEGREE + 1)[k])
    raise LpvffError(f"unknown regressor column '{name}'")


def _names(effects) -> list:
    names = ["velocity", "acceleration"]
    for e in effects:
        if e not in _COLUMNS_OF:
            raise LpvffError(f"unknown effect '{e}'")
        names += list(_COLUMNS_OF[e])
    return names


def _columns(effects, period, pos, vel, acc, jerk, snap, eps=0.0, basis=(0.0, 1.0)) -> tuple[list[str], np.ndarray]:
    """Regressor columns of a model with ``effects`` from the motion signals; the Coulomb
    column is ``sign(vel)`` (``eps = 0``) or ``tanh(vel / eps)``."""
    names = _names(effects)
    sig = (pos, vel, acc, jerk, snap)
    return names, np.column_stack([_raw_column(n, sig, eps, basis, period) for n in names])


@dataclass(frozen=True, eq=False)
class Model:
    """A fitted force-domain model: effects, cogging period, delay, column names and parameters
    (the posterior means of the constant-kernel estimator)."""

    effects: tuple = ()
    period: float | None = None
    delay: float = 0.0
    names: tuple = ()
    theta: np.ndarray | None = None
    eps: float = 0.0
    basis: tuple = (0.0, 1.0)

    def evaluate(self, pos, vel, acc, jerk, snap) -> np.ndarray:
        """Model force from motion signals that are already shifted by the delay."""
        names, X = _columns(self.effects, self.period, pos, vel, acc, jerk, snap, self.eps, self.basis)
        return X @ self.theta

    def force_from_derivatives(self, R) -> np.ndarray:
        """Force from reference derivatives ``R = [r, r', r'', r''', r'''']`` (5, n); the delay
        is applied as a Taylor shift ``r^(k)(t + tau) = sum_j r^(k+j)(t) tau^j / j!``."""
        R = np.asarray(R, dtype=float)
        d = self.delay
        shifted = []
        for k in range(5):
            acc = np.zeros(R.shape[1])
            fact = 1.0
            for j in range(0, 5 - k):
                if j > 0:
                    fact *= j
                acc = acc + R[k + j] * d**j / fact
            shifted.append(acc)
        return self.evaluate(*shifted)

    def parameters(self) -> dict:
        """Every column's parameter by column name, plus the searched settings."""
        out = {n: float(v) for n, v in zip(self.names, self.theta)}
        if "cogging" in self.effects:
            out["period"] = float(self.period)
            out["cogging_amplitude"] = float(np.hypot(out["cogging_sin"], out["cogging_cos"]))
        if "delay" in self.effects:
            out["delay"] = float(self.delay)
        if "coulomb_friction" in self.effects:
            out["coulomb_smoothing"] = float(self.eps)
        if "position_dependent_force" in self.effects:
            # f(y) = sum_k position_pk * P_k((y - position_center) / position_scale)
            out["position_center"], out["position_scale"] = (float(b) for b in self.basis)
        return out

    def terms(self) -> list:
        """The model's terms in the feedforward model-spec format (see the module docstring)."""
        out = []
        for e in ("baseline",) + tuple(self.effects):
            for name, regressor, kernel, _ in _TERMS[e]:
                term = {"name": name, "regressor": regressor, "kernel": kernel}
                if e == "coulomb_friction":
                    term["smoothing"] = float(self.eps)
                elif e == "cogging":
                    term["period"] = float(self.period)
                elif e == "snap":
                    term.update(degree=2, center=float(self.basis[0]), scale=float(self.basis[1]))
                elif e == "position_dependent_force":
                    term.update(degree=POSITION_DEGREE, center=float(self.basis[0]), scale=float(self.basis[1]))
                out.append(term)
        return out

    def term_parameters(self) -> dict:
        """Fitted constant parameters by term name: a float, or a list for a term of several
        columns (cogging: [sin, cos]; snap: polynomial coefficients; position force: Legendre)."""
        theta = dict(zip(self.names, (float(v) for v in self.theta)))
        out = {}
        for e in ("baseline",) + tuple(self.effects):
            for name, _, _, cols in _TERMS[e]:
                vals = [theta[c] for c in cols]
                out[name] = vals[0] if len(vals) == 1 else vals
        return out

    def spec(self) -> dict:
        spec = {"terms": self.terms(), "integrations": 2}
        if "delay" in self.effects:
            spec["delay"] = float(self.delay)
        return spec

    def feedforward_model(self, rho_range) -> FeedforwardModel:
        """This model as a :class:`lpvff.model.spec.FeedforwardModel` (what ``diagnose --json`` writes as a
        model file): every parameter constant, except the snap candidate's quadratic in the position."""
        spec = ModelSpec.from_dict(self.spec(), "diagnosis")
        theta = dict(zip(self.names, (float(v) for v in self.theta)))
        params = {}
        for e in ("baseline",) + tuple(self.effects):
            for name, _, kernel, cols in _TERMS[e]:
                term = spec.term(name)
                if kernel == "polynomial":
                    params[name] = Polynomial(np.array([theta[c] for c in cols]), term.center, term.scale)
                else:
                    for col, c in zip(term.columns, cols):
                        params[col] = constant(theta[c])
        return FeedforwardModel(spec, params, tuple(float(r) for r in rho_range))


class ModelFeedforward:
    """Feedforward object for :func:`lpvff.systems.simulation.simulate` (``.force(R, P)``)."""

    def __init__(self, model: Model, name: str = ""):
        self.model = model
        self.name = name

    def force(self, R, P=None):
        return self.model.force_from_derivatives(R)


def _cubic_at(col: np.ndarray, rows: np.ndarray, shift: float) -> np.ndarray:
    """``col`` at the fractional positions ``rows + shift`` (4-point Lagrange interpolation;
    exact index shift for a whole number of samples)."""
    k = int(np.floor(shift))
    f = shift - k
    i = rows + k
    if abs(f) < 1e-12:
        return col[i]
    if f > 1 - 1e-12:
        return col[i + 1]
    a, b, c, d = col[i - 1], col[i], col[i + 1], col[i + 2]
    return (-f * (f - 1) * (f - 2) / 6 * a + (f + 1) * (f - 1) * (f - 2) / 2 * b
            - (f + 1) * f * (f - 2) / 2 * c + (f + 1) * f * (f - 1) / 6 * d)


class _Prepared:
    """A record filtered and differentiated at the full rate; its parallel-filtered regressor
    columns (full rate, computed once each) sampled at the rows of any decimation and delay."""

    def __init__(self, record: Record, cutoff: float | None = None):
        if record.u is None or record.y is None:
            raise DataError(f"{record.source or 'record'}: diagnose needs columns u and y")
        if record.n < 500:
            raise DataError(f"{record.source or 'record'}: diagnose needs at least 500 samples, got {record.n}")
        self.record = record
        self.t = record.t
        self.N = record.n
        self.Ts = record.Ts
        self.fs = 1 / self.Ts
        self.cutoff = float(cutoff or min(100.0, self.fs / 10))
        sos = signal.butter(4, self.cutoff, fs=self.fs, output="sos")
        yf = signal.sosfiltfilt(sos, np.asarray(record.y, float))
        sig = [yf]
        for _ in range(4):
            sig.append(np.gradient(sig[-1], self.Ts))
        self.signals = sig                      # pos, vel, acc, jerk, snap
        self.basis = (float(np.mean(yf)), float(max(np.ptp(yf) / 2, 1e-12)))
        self.u = np.asarray(record.u, float)
        self.q_fit = max(1, int(round(self.fs / 100)))
        # delays searched: +-20 samples, and at least +-25 ms at fast sampling
        self.max_shift = int(min(max(20, np.ceil(0.025 / self.Ts)), 100))
        self.long = self.N > LONG_RECORD
        self._filtered = {}
        self._cog = {}
        self._cog_screen = {}
        self.ev_rows = None                     # rows of the evidence data in use (None: all)
        self.fit_rows = None                    # rows of the q_fit data for friction models (None: all)

    # ---- rows and filtered columns
    def trim(self, q: int = 0) -> int:
        return max(50, 10 * self.q_fit) + self.max_shift + 2

    def rows(self, q: int) -> np.ndarray:
        m = self.trim(q)
        return np.arange(m, self.N - m, q)

    def decimated_time(self, q):
        return self.t[self.rows(q)]

    def filtered(self, name: str, eps: float = 0.0, period: float | None = None) -> np.ndarray:
        """The parallel-filtered column at the full rate (cached)."""
        key = (name, eps if name == "coulomb" else 0.0, period if name.startswith("cogging") else None)
        store = self._cog if key[2] is not None else self._filtered
        if key not in store:
            if key[2] is not None and len(store) > 32:
                store.clear()
            if key[2] is not None:           # sin and cos of a period: one filter call
                ph = (2 * np.pi / period) * self.signals[0]
                F = _parallel_filter(np.column_stack([np.sin(ph), np.cos(ph)]), self.q_fit)
                store[("cogging_sin", 0.0, period)] = np.ascontiguousarray(F[:, 0])
                store[("cogging_cos", 0.0, period)] = np.ascontiguousarray(F[:, 1])
                return store[key]
            if name == "u":
                col = self.u
            else:
                col = _raw_column(name, self.signals, eps, self.basis, period)
            store[key] = _parallel_filter(col, self.q_fit)
        return store[key]

    def prefilter(self, names, eps_values=(0.0,)):
        """Filter several fixed columns in one call (faster than one by one)."""
        todo = [(n, e) for n in names for e in (eps_values if n == "coulomb" else (0.0,))
                if (n, e if n == "coulomb" else 0.0, None) not in self._filtered]
        width = 8 if self.N <= LONG_RECORD else 2      # columns per filter call (its temporaries)
        for i in range(0, len(todo), width):
            chunk = todo[i:i + width]
            X = np.column_stack([self.u if n == "u" else _raw_column(n, self.signals, e, self.basis)
                                 for n, e in chunk])
            F = _parallel_filter(X, self.q_fit)
            for j, (n, e) in enumerate(chunk):
                self._filtered[(n, e if n == "coulomb" else 0.0, None)] = np.ascontiguousarray(F[:, j])

    def target(self, q: int) -> np.ndarray:
        return self.filtered("u")[self.rows(q)]

    def design(self, names, q, tau=0.0, eps=0.0, period=None, rows=None) -> np.ndarray:
        """Filtered columns ``names`` at the rows of decimation ``q`` (a subset ``rows`` of them),
        evaluated at ``t + tau``."""
        r = self.rows(q)
        if rows is not None:
            r = r[rows]
        shift = tau / self.Ts
        return np.column_stack([_cubic_at(self.filtered(n, eps, period), r, shift) for n in names])

    def motion(self, q, tau=0.0):
        """Butterworth-filtered position and velocity at the rows of decimation ``q`` (for plots,
        the stick rows and the quasi-stationary cogging columns)."""
        r = self.rows(q)
        return tuple(_cubic_at(s, r, tau / self.Ts) for s in self.signals[:2])

    def cogging_screen(self, grid, q, tau=0.0) -> np.ndarray:
        """Exactly filtered cogging columns of every grid period at the rows of decimation ``q``,
        shape (rows, 2, periods); kept between the steps of the search when small."""
        key = (q, float(tau), grid.size, float(grid[0]), float(grid[-1]))
        if key in self._cog_screen:
            return self._cog_screen[key]
        r = self.rows(q)
        out = np.empty((r.size, 2, grid.size))
        shift = tau / self.Ts
        for i, P in enumerate(grid):
            ph = (2 * np.pi / P) * self.signals[0]
            F = _parallel_filter(np.column_stack([np.sin(ph), np.cos(ph)]), self.q_fit)
            out[:, 0, i], out[:, 1, i] = _cubic_at(F[:, 0], r, shift), _cubic_at(F[:, 1], r, shift)
        if out.size <= 4_000_000:
            self._cog_screen = {key: out}
        return out

    def cogging_approx(self, period, pos, speed) -> np.ndarray:
        """Quasi-stationary filtered cogging columns at samples with position ``pos`` and speed
        ``|vel|``: the line at ``|vel| / P`` outside the filter's pass band is 0."""
        keep = speed < period * 0.8 * self.fs / (2 * self.q_fit)
        ph = (2 * np.pi / period) * pos
        return np.column_stack([np.sin(ph) * keep, np.cos(ph) * keep])


def _fit(prep: _Prepared, effects, period, tau, q=None, eps=0.0) -> Model:
    q = q or prep.q_fit
    names = _names(effects)
    rows = None
    if prep.fit_rows is not None and q == prep.q_fit and any(e in _FRICTION for e in effects):
        rows = prep.fit_rows                     # friction models: parameters from the moving samples
    X = prep.design(names, q, tau, eps, period, rows)
    u = prep.target(q) if rows is None else prep.target(q)[rows]
    est = _fitted(names, _r_of(X, u), X.shape[0])
    theta = np.array([float(est.predict(n, [0.0])[0]) for n in names])
    return Model(tuple(effects), period, tau, tuple(names), theta, eps, prep.basis)


def _residual(prep: _Prepared, model: Model) -> np.ndarray:
    q = prep.q_fit
    X = prep.design(list(model.names), q, model.delay, model.eps, model.period)
    return prep.target(q) - X @ model.theta


def _metrics(prep: _Prepared, model: Model) -> dict:
    res = _residual(prep, model)
    u = prep.target(prep.q_fit)
    return {"rms": float(np.sqrt(np.mean(res**2))),
            "relative_error": float(np.linalg.norm(res) / np.linalg.norm(u))}


def _independent(X_new: np.ndarray, X_old: np.ndarray) -> bool:
    """True if some new column is not (numerically) in the span of the old ones."""
    Q, _ = np.linalg.qr(X_old / np.linalg.norm(X_old, axis=0))
    for c in X_new.T:
        c = c / np.linalg.norm(c)
        if np.linalg.norm(c - Q @ (Q.T @ c)) > 1e-6:
            return True
    return False


def _period_grid(prep: _Prepared) -> np.ndarray:
    """Cogging periods, uniform in wavenumber with spacing 1 / (4 * stroke) (single-move records have
    sidelobes about 1 / stroke apart)."""
    pos, vel = prep.signals[:2]
    stroke = float(np.ptp(pos))
    moving = np.abs(vel) > 0.05 * np.max(np.abs(vel))
    f_band = 0.8 * prep.fs / (2 * prep.q_fit)
    # the shortest period whose force line is inside the fit band for the slowest tenth of the
    # moving samples (a cogging line shows where the axis moves slowly)
    p_min = max(float(np.quantile(np.abs(vel[moving]), 0.1)) / f_band, stroke / 1000)
    k = np.arange(1 / stroke, 1 / p_min, 1 / (4 * stroke))
    return 1 / k[:_MAX_PERIODS]


def _delay_grid(prep: _Prepared) -> np.ndarray:
    return prep.Ts * np.arange(-prep.max_shift, prep.max_shift + 0.5, 1.0)


_RICH = [e for e in EFFECTS if e not in ("cogging", "delay", "position_dependent_force")]


def _choose_q_evidence(prep: _Prepared) -> tuple[int, dict]:
    lags = {}
    names = _names(_RICH)
    for mult in _Q_MULTIPLES:
        q = prep.q_fit * mult
        n = len(prep.rows(q))
        if n < _MIN_EVIDENCE_SAMPLES and lags:
            break
        X = prep.design(names, q)
        u = prep.target(q)
        res = u - X @ np.linalg.lstsq(X, u, rcond=None)[0]
        lags[q] = _lag1(res)
        if lags[q] <= _LAG1_MAX:
            return q, lags
    return max(lags), lags


_EPS_GRID = (0.0, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2)   # Coulomb smoothing, relative to max |velocity|


def _refine(ev_of, xs, i, to_param):
    """Maximise ``ev_of(to_param(x))`` within one grid step of ``xs[i]`` (bounded Brent);
    returns (parameter, evidence). The search penalty stays log(grid size): the grid
    spacing is the resolution the data support."""
    lo = xs[max(i - 1, 0)]
    hi = xs[min(i + 1, len(xs) - 1)]
    best_x, best_ev = xs[i], ev_of(to_param(xs[i]))
    if lo != hi:
        sol = optimize.minimize_scalar(lambda x: -ev_of(to_param(x)), bounds=(min(lo, hi), max(lo, hi)),
                                       method="bounded", options={"xatol": abs(hi - lo) * 1e-3, "maxiter": 30})
        if -sol.fun > best_ev:
            best_x, best_ev = sol.x, -sol.fun
    return float(to_param(best_x)), float(best_ev)


# Once a friction term is in the model, samples slower than STICK_FRACTION of the peak velocity
# (the stick/creep regime) are left out of the evidence, as identify leaves them out of the fit.
_FRICTION = ("coulomb_friction", "asymmetric_friction")


def _moving_rows(prep, q):
    vel = prep.motion(q)[1]
    return np.abs(vel) >= STICK_FRACTION * np.max(np.abs(prep.signals[1]))


CV_FOLDS = 5
#: An added effect must explain at least half of the held-out residual energy (blocked CV).
CV_MAX_RATIO = 0.5


def _searched(candidate, st) -> dict:
    """The searched parameter of a candidate's best trial (for the candidates table)."""
    if candidate == "cogging" and st.get("period"):
        return {"period": float(st["period"])}
    if candidate == "delay":
        return {"delay": float(st["tau"])}
    if candidate == "coulomb_friction":
        return {"coulomb_smoothing": float(st["eps"])}
    return {}


def _folds(n: int, k: int = CV_FOLDS):
    edges = np.linspace(0, n, k + 1).astype(int)
    for i in range(k):
        test = np.zeros(n, bool)
        test[edges[i]:edges[i + 1]] = True
        yield test


def _lsq_sse(X, u, train, test):
    theta = np.linalg.lstsq(X[train], u[train], rcond=None)[0]
    r = u[test] - X[test] @ theta
    return float(r @ r), float(np.sum((u[train] - X[train] @ theta) ** 2))


def _cv_sse(designs, u) -> float:
    """Blocked cross-validation: for each of ``CV_FOLDS`` contiguous blocks, the design (among
    ``designs``, the grid of a searched parameter) with the least training residual is fitted on
    the other blocks and its residual energy on the held-out block is summed."""
    total = 0.0
    for test in _folds(len(u)):
        best = None
        for X in designs:
            held, train = _lsq_sse(X, u, ~test, test)
            if best is None or train < best[1]:
                best = (held, train)
        total += best[0]
    return total


def _cv_refined(design_of, x0, dx, u) -> float:
    """Blocked CV of a model with one continuous searched parameter: on each fold the parameter
    is chosen in ``[x0 - dx, x0 + dx]`` by the training residual (bounded Brent)."""
    cache = {}

    def fold_fit(x, test):
        if x not in cache:
            cache[x] = design_of(x)
        return _lsq_sse(cache[x], u, ~test, test)

    total = 0.0
    for test in _folds(len(u)):
        sol = optimize.minimize_scalar(lambda x: fold_fit(x, test)[1], bounds=(x0 - dx, x0 + dx),
                                       method="bounded", options={"xatol": dx * 1e-3, "maxiter": 25})
        total += fold_fit(float(sol.x), test)[0]
    return total


class _Step:
    """The evidence data of one step of the search: rows, target, and the weight statistics of
    the current model's columns with every fixed candidate's columns."""

    def __init__(self, prep: _Prepared, effects, st, q_ev, candidates):
        self.prep, self.effects, self.st, self.q = prep, list(effects), st, q_ev
        self.u = prep.target(q_ev) if prep.ev_rows is None else prep.target(q_ev)[prep.ev_rows]
        self.base = _names(effects)
        extra = []
        for c in candidates:
            if c in ("cogging", "delay"):
                continue
            for n in _COLUMNS_OF[c]:
                if n not in self.base and n not in extra and n != "coulomb":
                    extra.append(n)
        # the Coulomb column of every smoothing on the grid (one column per trial value)
        vmax = float(np.max(np.abs(prep.signals[1])))
        self.eps_trials = [e * vmax for e in _EPS_GRID] if "coulomb_friction" in candidates else []
        self.cols = {n: (n, st["eps"]) for n in self.base + extra}
        for e in self.eps_trials:
            self.cols[f"coulomb@{e!r}"] = ("coulomb", e)
        names = list(self.cols)
        X = np.column_stack([self.column(*self.cols[n]) for n in names])
        self.X = dict(zip(names, X.T))
        self.stats = _Statistics(names, X, self.u)

    def column(self, name, eps):
        st, prep = self.st, self.prep
        return prep.design([name], self.q, st["tau"], eps, st["period"], prep.ev_rows)[:, 0]

    def keys(self, effects, eps) -> list:
        out = []
        for n in _names(effects):
            if n == "coulomb" and "coulomb_friction" not in self.effects:
                out.append(f"coulomb@{eps!r}")
            else:
                out.append(n)
        return out

    def matrix(self, keys) -> np.ndarray:
        return np.column_stack([self.X[k] for k in keys])

    def base_evidence(self) -> float:
        return self.stats.evidence(self.base)


def _score(step: _Step, candidate):
    """Best evidence gain of ``candidate`` added to the model of ``step``; returns (gain, search
    penalty, new settings, cross-validation ratio): the ratio is the blocked-CV residual energy
    with the candidate (its searched parameter chosen on the training blocks) over that without it."""
    prep, st, q_ev, u, effects = step.prep, step.st, step.q, step.u, step.effects
    base_ev = step.base_evidence()
    X0 = step.matrix(step.base)
    cv0 = _cv_sse([X0], u)
    names0 = list(step.base)
    if candidate == "cogging":
        grid = _period_grid(prep)
        if grid.size == 0:
            return -np.inf, 0.0, st, np.inf
        approx = prep.long
        names1 = names0 + ["cogging_sin", "cogging_cos"]
        screen = np.arange(len(u)) if len(u) <= _SCREEN_ROWS else np.linspace(0, len(u) - 1, _SCREEN_ROWS).astype(int)
        if approx:
            pos_ev, vel_ev = prep.motion(q_ev, st["tau"])
            if prep.ev_rows is not None:
                pos_ev, vel_ev = pos_ev[prep.ev_rows], vel_ev[prep.ev_rows]
            speed_ev = np.abs(vel_ev)

        def cog(P, sub=None):
            if approx:
                return (prep.cogging_approx(P, pos_ev, speed_ev) if sub is None
                        else prep.cogging_approx(P, pos_ev[sub], speed_ev[sub]))
            C = prep.design(["cogging_sin", "cogging_cos"], q_ev, st["tau"], period=P, rows=prep.ev_rows)
            return C if sub is None else C[sub]

        def design_of(P):
            return np.hstack([X0, cog(P)])

        def ev_of(P):
            return evidence(design_of(P), u, names1)

        # screen: residual energy of every grid period by projection on the current model
        Q0, _ = np.linalg.qr(X0[screen])
        r = u[screen] - Q0 @ (Q0.T @ u[screen])
        sse = np.empty(grid.size)
        if not approx:
            S = prep.cogging_screen(grid, q_ev, st["tau"])
            S = (S if prep.ev_rows is None else S[prep.ev_rows])[screen]
        for i, P in enumerate(grid):
            C = cog(P, screen) if approx else S[:, :, i]
            C = C - Q0 @ (Q0.T @ C)
            b = C.T @ r
            G = C.T @ C
            try:
                sse[i] = r @ r - b @ np.linalg.solve(G, b)
            except np.linalg.LinAlgError:
                sse[i] = r @ r
        top = np.argsort(sse)[:_EVIDENCE_TOP]
        evs = np.full(grid.size, -np.inf)
        evs[top] = [ev_of(grid[i]) for i in top]
        P_best, ev_best = _refine(ev_of, 1 / grid, int(np.argmax(evs)), lambda k: 1 / k)
        # cross-validation: on each fold the period is refined near the best grid period by the
        # training residual (the grid is too coarse to keep the phase over held-out positions)
        dk = abs(1 / grid[0] - 1 / grid[1]) if grid.size > 1 else 0.5 / float(np.ptp(prep.signals[0]))
        cv1 = _cv_refined(lambda k: design_of(1 / k), 1 / P_best, dk, u)
        return ev_best - base_ev, float(np.log(grid.size)), dict(st, period=P_best), cv1 / cv0
    if candidate == "delay":
        grid = _delay_grid(prep)

        def design_at(d):
            return prep.design(names0, q_ev, float(d), st["eps"], st["period"], prep.ev_rows)

        # the evidence at the shifts of least residual (the residual from each shift's QR)
        sse = np.array([_r_of(design_at(d), u)[-1, -1] ** 2 for d in grid])
        top = np.argsort(sse)[:_DELAY_TOP]
        evs = np.full(grid.size, -np.inf)
        evs[top] = [evidence(design_at(grid[i]), u, names0) for i in top]
        d_best, ev_best = _refine(lambda d: evidence(design_at(d), u, names0), grid, int(np.argmax(evs)),
                                  lambda x: x)
        cv1 = _cv_refined(design_at, d_best, prep.Ts, u)
        return ev_best - base_ev, float(np.log(grid.size)), dict(st, tau=float(d_best)), cv1 / cv0
    trials = [st]
    if candidate == "coulomb_friction":
        trials = [dict(st, eps=e) for e in step.eps_trials]
    best = (-np.inf, st)
    designs = []
    for trial in trials:
        keys = step.keys(effects + [candidate], trial["eps"])
        X1 = step.matrix(keys)
        if not _independent(X1[:, X0.shape[1]:], X0):
            continue
        designs.append(X1)
        ev = step.stats.evidence(keys)
        if ev > best[0]:
            best = (ev, trial)
    ratio = _cv_sse(designs, u) / cv0 if designs else np.inf
    return best[0] - base_ev, float(np.log(len(trials))), best[1], ratio


# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DiagnosisResult:
    """Outcome of :func:`diagnose` (immutable; every field set at construction).

    ``to_dict()`` is the command line's JSON; ``spec()`` the feedforward model spec of the final
    model (the ``identify --model`` format, ``"integrations": 2``) and ``parameters()`` its fitted
    constant parameters by term name.
    """

    baseline: Model
    final: Model
    step_models: tuple
    steps: tuple
    before: dict
    after: dict
    q_fit: int
    q_evidence: int
    lag1: dict
    cutoff: float
    baseline_terms: tuple
    baseline_snap_evidence: float
    rho_range: tuple = (0.0, 1.0)   # of the record's rho: the range of the model file
    validation: dict | None = None
    candidates: tuple = ()
    _prep: _Prepared | None = field(default=None, repr=False, compare=False)

    @property
    def effects(self) -> list:
        return [s["effect"] for s in self.steps]

    def spec(self) -> dict:
        """The final model as a feedforward model spec (JSON-able dict)."""
        return self.final.spec()

    def parameters(self) -> dict:
        """Fitted constant parameters of the final model by term name (lists for multi-column terms)."""
        return self.final.term_parameters()

    def model(self) -> FeedforwardModel:
        """The final model as a :class:`lpvff.model.spec.FeedforwardModel` (``lpvff.load_model`` reads it back)."""
        return self.final.feedforward_model(self.rho_range)

    def to_dict(self) -> dict:
        out = {
            "effect": self.effects[0] if self.effects else "none",
            "effects": list(self.effects),
            "steps": [dict(s) for s in self.steps],
            "rms_before": self.before["rms"], "rms_after": self.after["rms"],
            "relative_error_before": self.before["relative_error"],
            "relative_error_after": self.after["relative_error"],
            "baseline_terms": list(self.baseline_terms),
            "baseline_snap_evidence": self.baseline_snap_evidence,
            "baseline_parameters": self.baseline.parameters(),
            "final_parameters": self.final.parameters(),
            "model": self.model().to_dict(),
            "model_parameters": self.parameters(),
            "settings": {"lowpass_cutoff_hz": self.cutoff, "q_fit": self.q_fit,
                         "q_evidence": self.q_evidence, "threshold_nats": THRESHOLD,
                         "cv_folds": CV_FOLDS, "cv_max_ratio": CV_MAX_RATIO, "stick_fraction": STICK_FRACTION,
                         "lag1_by_q": {str(k): v for k, v in self.lag1.items()},
                         "evidence": "KernelEstimator, constant kernel per column"},
            "candidates": [dict(c) for c in self.candidates],
        }
        if self.validation is not None:
            out["validation"] = dict(self.validation)
        return out

    def simulation_feedforwards(self):
        """(before, after) objects with ``.force(R, P)`` for :func:`lpvff.systems.simulation.simulate`."""
        return ModelFeedforward(self.baseline, "baseline"), ModelFeedforward(self.final, "diagnosed")

    def feedforward(self, reference: Record):
        """``(t, u_ff_before, u_ff_after)`` for a reference record (t, r, rho)."""
        t = np.asarray(reference.t, float)
        if t.size < 10:
            raise DataError("the reference needs at least 10 samples")
        Ts = float((t[-1] - t[0]) / (t.size - 1))
        fs = 1 / Ts
        cutoff = min(self.cutoff, 0.4 * fs)
        r = signal.sosfiltfilt(signal.butter(4, cutoff, fs=fs, output="sos"), reference.r) if t.size > 30 else reference.r
        sig = [np.asarray(r, float)]
        for _ in range(4):
            sig.append(np.gradient(sig[-1], Ts))

        def apply(model: Model):
            if model.delay:
                tt = np.clip(t + model.delay, t[0], t[-1])
                s = [CubicSpline(t, x)(tt) for x in sig]
            else:
                s = sig
            return model.evaluate(*s)

        return t, apply(self.baseline), apply(self.final)

    def residuals(self):
        """(t, position, velocity, residual_before, residual_after) on the q_fit data."""
        prep = self._prep
        t = prep.decimated_time(prep.q_fit)
        pos, vel = prep.motion(prep.q_fit)
        return t, pos, vel, _residual(prep, self.baseline), _residual(prep, self.final)

    def step_residuals(self, record: Record | None = None):
        """(t, [residual of the baseline, after step 1, ...]) on the q_fit data of the diagnosed
        record, or of another ``record`` with the same parameters."""
        prep = self._prep if record is None else _Prepared(record, self.cutoff)
        models = [self.baseline] + list(self.step_models)
        return prep.decimated_time(prep.q_fit), [_residual(prep, m) for m in models]

    def plot_steps(self, validation: Record | None = None):
        """Figure: residual of the baseline and after each step vs time (one row per model); with
        ``validation``, a second column shows the same models applied to it."""
        from matplotlib.figure import Figure

        t, res = self.step_residuals()
        labels = ["baseline"] + [f"+ {e}" for e in self.effects]
        cols = 2 if validation is not None else 1
        fig = Figure(figsize=(10, 1.6 * len(res) + 0.6))
        ax = fig.subplots(len(res), cols, sharex=True, sharey=True, squeeze=False)
        vres = []
        if validation is not None:
            tv, vres = self.step_residuals(validation)
        for i, r in enumerate(res):
            ax[i, 0].plot(t, r, lw=0.5, color="C0")
            ax[i, 0].set_ylabel("res. [N]")
            ax[i, 0].text(0.01, 0.85, f"{labels[i]}: rms {np.sqrt(np.mean(r**2)):.3g} N",
                          transform=ax[i, 0].transAxes, fontsize=8)
            if vres:
                ax[i, 1].plot(tv, vres[i], lw=0.5, color="C1")
                ax[i, 1].text(0.01, 0.85, f"validation: rms {np.sqrt(np.mean(vres[i]**2)):.3g} N",
                              transform=ax[i, 1].transAxes, fontsize=8)
        for c in range(cols):
            ax[-1, c].set_xlabel("time [s]")
        ax[0, 0].set_title("estimation data")
        if vres:
            ax[0, 1].set_title("validation data (parameters from estimation)")
        fig.tight_layout()
        return fig

    def plot(self):
        """Figure: residual before/after vs time, velocity, position and its spectrum."""
        from matplotlib.figure import Figure

        t, pos, vel, rb, ra = self.residuals()
        fig = Figure(figsize=(10, 6.5))
        ax = fig.subplots(2, 2)
        lab_b = "baseline"
        lab_a = "with " + (", ".join(self.effects) if self.effects else "no added effect")
        ax[0, 0].plot(t, rb, lw=0.6, label=lab_b)
        ax[0, 0].plot(t, ra, lw=0.6, label=lab_a)
        ax[0, 0].set(xlabel="time [s]", ylabel="force residual [N]")
        ax[0, 0].legend(fontsize=7)
        ax[0, 1].plot(vel, rb, ".", ms=1.5)
        ax[0, 1].plot(vel, ra, ".", ms=1.5)
        ax[0, 1].set(xlabel="velocity [m/s]", ylabel="force residual [N]")
        ax[1, 0].plot(pos, rb, ".", ms=1.5)
        ax[1, 0].plot(pos, ra, ".", ms=1.5)
        ax[1, 0].set(xlabel="position [m]", ylabel="force residual [N]")
        fs = 1 / (t[1] - t[0])
        for r in (rb, ra):
            f, p = signal.welch(r, fs=fs, nperseg=min(256, len(r)))
            ax[1, 1].semilogy(f[1:], p[1:])
        ax[1, 1].set(xlabel="frequency [Hz]", ylabel="PSD [N$^2$/Hz]")
        fig.tight_layout()
        return fig


# --------------------------------------------------------------------------
# the diagnosis
# --------------------------------------------------------------------------


def diagnose(record: Record, validation: Record | None = None, *, threshold: float = THRESHOLD,
             effects=EFFECTS, max_steps: int = 6, cutoff: float | None = None) -> DiagnosisResult:
    """Identify the baseline inverse model on ``record``, then add, one at a time, the candidate
    effect with the largest evidence gain while that gain minus its search penalty exceeds
    ``threshold`` nats. Parameters from ``record`` are applied unchanged to ``validation``."""
    for e in effects:
        if e not in _COLUMNS_OF:
            raise LpvffError(f"unknown effect '{e}' (known: {', '.join(EFFECTS)})")
    prep = _Prepared(record, cutoff)
    if np.ptp(prep.signals[0]) <= 0:
        raise DataError(f"{record.source or 'record'}: the position y does not move")
    vmax = float(np.max(np.abs(prep.signals[1])))
    prep.prefilter(["u"] + _names(list(_COLUMNS_OF)[:5] + ["position_dependent_force"]),
                   eps_values=[e * vmax for e in _EPS_GRID])
    q_ev, lags = _choose_q_evidence(prep)
    st = {"period": None, "tau": 0.0, "eps": 0.0}
    # the paper's structure: velocity + acceleration, plus the snap term when the evidence supports it
    base_effects = []
    step0 = _Step(prep, [], st, q_ev, ["snap"])
    snap_gain = step0.stats.evidence(_names(["snap"])) - step0.base_evidence()
    if snap_gain > threshold:
        base_effects = ["snap"]
    current = list(base_effects)
    baseline = _fit(prep, current, None, 0.0)
    before = _metrics(prep, baseline)
    steps, table, history, step_models = [], [], [], []
    model = baseline
    candidates = [e for e in effects if e not in current]
    for _ in range(max_steps):
        todo = [c for c in candidates if c not in current]
        if not todo:
            break
        step = _Step(prep, current, st, q_ev, todo)
        scores = {c: _score(step, c) for c in todo}
        table.append({c: {"gain": float(sc[0]) if np.isfinite(sc[0]) else None, "penalty": sc[1],
                          "cv_ratio": float(sc[3]) if np.isfinite(sc[3]) else None,
                          **_searched(c, sc[2])}
                      for c, sc in scores.items()})
        # candidates that pass the evidence threshold, best first; the first one that also lowers
        # the held-out (blocked cross-validation) residual is added
        ranked = sorted((c for c in scores if np.isfinite(scores[c][0]) and scores[c][0] - scores[c][1] > threshold),
                        key=lambda c: scores[c][0] - scores[c][1], reverse=True)
        passing = [c for c in ranked if scores[c][3] <= CV_MAX_RATIO]
        if not passing:
            break
        best = passing[0]
        gain, penalty, st_new, cv_ratio = scores[best]
        current = current + [best]
        st = st_new
        if best in _FRICTION and prep.ev_rows is None:
            rows = _moving_rows(prep, q_ev)
            if rows.sum() >= max(_MIN_EVIDENCE_SAMPLES // 2, 10 * CV_FOLDS):   # else: too little motion to exclude rest
                prep.ev_rows = rows
                prep.fit_rows = _moving_rows(prep, prep.q_fit)
        model = _fit(prep, current, st["period"], st["tau"], eps=st["eps"])
        history.append((list(current), dict(st)))
        step_models.append(model)
        m = _metrics(prep, model)
        steps.append({"effect": best, "evidence": float(gain), "search_penalty": penalty,
                      "cv_ratio": float(cv_ratio),
                      "parameters": model.parameters(), "rms": m["rms"],
                      "relative_error": m["relative_error"]})
    # models fitted before the stick rows were set are refitted as the final data define them
    step_models = [_fit(prep, eff, stk["period"], stk["tau"], eps=stk["eps"]) for eff, stk in history]
    after = _metrics(prep, model)
    val = None
    if validation is not None:
        vprep = _Prepared(validation, prep.cutoff)
        vb, va = _metrics(vprep, baseline), _metrics(vprep, model)
        val = {"rms_before": vb["rms"], "rms_after": va["rms"],
               "relative_error_before": vb["relative_error"], "relative_error_after": va["relative_error"]}
        for s, mk in zip(steps, step_models):
            mv = _metrics(vprep, mk)
            s["validation_relative_error"] = mv["relative_error"]
            s["validation_rms"] = mv["rms"]
    return DiagnosisResult(baseline, model, tuple(step_models), tuple(steps), before, after, prep.q_fit, q_ev,
                           lags, prep.cutoff, tuple(["velocity", "acceleration"] + (["snap"] if base_effects else [])),
                           float(snap_gain), (float(np.min(record.rho)), float(np.max(record.rho))),
                           val, tuple(table), prep)


def refit(record: Record, effects, period=None, delay=0.0, cutoff=None, q=None, eps=0.0):
    """Fit a given model structure to ``record`` (the constant-kernel estimator on the q_fit
    data); returns (Model, metrics)."""
    prep = _Prepared(record, cutoff)
    model = _fit(prep, list(effects), period, delay, q, eps)
    return model, _metrics(prep, model)


def filtered_columns(record: Record, names=("velocity", "acceleration"), q: int | None = None, cutoff=None,
                     eps: float = 0.0, period: float | None = None) -> dict:
    """The data the diagnosis fits, for reading the residual by hand: the parallel-filtered force
    ``u`` and regressor columns ``names`` (force domain: ``velocity``, ``acceleration``, ``coulomb``,
    ``offset``, ``jerk``, ``cogging_sin``, ...) at every ``q``-th sample (default ``q_fit``), with
    the time ``t`` and the low-passed measured position ``y`` and its derivative ``dy`` there."""
    prep = _Prepared(record, cutoff)
    q = q or prep.q_fit
    pos, vel = prep.motion(q)
    out = {"t": prep.decimated_time(q), "y": pos, "dy": vel, "u": prep.target(q), "q": q}
    X = prep.design(list(names), q, 0.0, eps, period)
    out.update({n: X[:, j] for j, n in enumerate(names)})
    return out


def evaluate(record: Record, model: Model, cutoff=None) -> dict:
    """rms and relative error of a fitted ``model`` on another ``record``."""
    return _metrics(_Prepared(record, cutoff), model)


# --------------------------------------------------------------------------
# EMPS data
# --------------------------------------------------------------------------


def plot_tracking(t, errors: dict):
    """Figure: closed-loop tracking errors ``{label: e(t)}`` [m] in one panel."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.2))
    ax = fig.subplots()
    for label, e in errors.items():
        ax.plot(t, 1e6 * np.asarray(e), lw=0.8, label=f"{label} (rms {np.sqrt(np.mean(np.square(e))):.3g} m)")
    ax.set(xlabel="time [s]", ylabel="tracking error [um]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------
# the search on a declared model (diagnose --model SPEC)
# --------------------------------------------------------------------------

#: Candidate periods tried per cogging step: the strongest lines of the residual against position.
SPEC_COGGING_LINES = 3


@dataclass(frozen=True)
class SpecDiagnosis:
    """Outcome of :func:`diagnose_spec`: the declared baseline, the terms added, the final model."""

    baseline: object                 # lpvff.identification.identify.Identification of the declared spec
    final: object                    # ... of the spec with the added terms
    steps: tuple
    before: dict
    after: dict
    validation: dict | None
    candidates: tuple
    noise_model: str

    @property
    def effects(self) -> list:
        return [s["effect"] for s in self.steps]

    def model(self) -> FeedforwardModel:
        return self.final.model

    def to_dict(self) -> dict:
        out = {"effect": self.effects[0] if self.effects else "none", "effects": list(self.effects),
               "steps": [dict(s) for s in self.steps],
               "rms_before": self.before["rms"], "rms_after": self.after["rms"],
               "relative_error_before": self.before["relative_error"],
               "relative_error_after": self.after["relative_error"],
               "baseline_terms": [t.name for t in self.baseline.spec.terms],
               "settings": {"threshold_nats": THRESHOLD, "noise_model": self.noise_model,
                            "search": "declared model (--model): evidence of the one KernelEstimator, "
                                      "every sample, cogging periods from the residual's lines against position"},
               "candidates": list(self.candidates),
               "model": self.model().to_dict(),
               "model_parameters": {c: float(self.final.theta(c, self.final.rho[:1])[0])
                                    for t in self.final.spec.terms if t.kernel == "constant" for c in t.columns}}
        if self.validation is not None:
            out["validation"] = dict(self.validation)
        return out

    def feedforward(self, reference: Record):
        """``(t, u_ff_before, u_ff_after)`` for a reference record (t, r, rho)."""
        ref = Reference.from_samples(reference.t, reference.r, reference.rho)
        return ref.t, self.baseline.model.force(ref)["u_ff"], self.final.model.force(ref)["u_ff"]


def _force_residual(model: FeedforwardModel, record: Record) -> np.ndarray:
    """``u`` minus the model's force on the record's *measured* motion (the inverse model), one
    experiment at a time (nothing is differentiated across a boundary)."""
    parts = []
    for part in (record.experiments() if record.experiment is not None else [record]):
        ref = Reference.from_samples(part.t, part.y, part.rho)
        parts.append(np.asarray(part.u, float) - model.force(ref)["u_ff"])
    return np.concatenate(parts)


def _model_error(model: FeedforwardModel, record: Record) -> dict:
    res = _force_residual(model, record)
    return {"rms": float(np.sqrt(np.mean(res**2))),
            "relative_error": float(np.linalg.norm(res) / np.linalg.norm(record.u))}


def _cogging_lines(res, y, k: int) -> list:
    """The ``k`` strongest periods of a force residual as a function of position (binned means, FFT)."""
    pos = np.asarray(y, float)
    lo, hi = float(pos.min()), float(pos.max())
    nb = 8192
    bins = np.clip(((pos - lo) / max(hi - lo, 1e-300) * nb).astype(int), 0, nb - 1)
    sums = np.bincount(bins, weights=res, minlength=nb)
    counts = np.bincount(bins, minlength=nb)
    prof = np.where(counts > 0, sums / np.maximum(counts, 1), 0.0)
    power = np.abs(np.fft.rfft(prof - prof.mean())) ** 2
    power[:3] = 0.0                                   # the record's own stroke, not a periodic force
    top = np.argsort(power)[::-1][:k]
    return [float((hi - lo) / m) for m in top if m > 0]


def diagnose_spec(record: Record, spec: ModelSpec, validation: Record | None = None, *,
                  threshold: float = THRESHOLD, max_steps: int = 3, method: str = "raw") -> SpecDiagnosis:
    """Extend a declared model by the effects its evidence supports (``diagnose --model SPEC``).

    The baseline is ``spec`` fitted by :func:`lpvff.identification.identify.identify` (every sample,
    ``method``, the spec's noise model held fixed for every candidate, so that the evidences are of
    the same data).  Candidates are terms: ``coulomb`` and ``offset`` (when the spec has none) and
    ``cogging`` at the :data:`SPEC_COGGING_LINES` strongest periods of the residual against position.
    A candidate is added when its gain in log marginal likelihood minus the search penalty
    ``log(number of trials)`` exceeds ``threshold`` nats and the model's force on the measured motion
    fits the record better with it (else it is listed in ``candidates`` as rejected, with why); then
    the search repeats.  Errors are of the
    model's force on the measured motion (inverse model), on ``record`` and on ``validation``.
    """
    noise = spec.noise_model
    kw = dict(experiment=record.experiment, method=method, noise_model=noise, stick_fraction=0.0)

    def fit(s):
        return identify(record.t, record.u, record.y, record.rho, spec=s, **kw)

    current, ident = spec, fit(spec)
    baseline = ident
    steps, table = [], []
    for _ in range(max_steps):
        lml0 = ident.estimator.log_marginal_likelihood_physical()
        names = {t.regressor for t in current.terms}
        trials = []
        if "coulomb" not in names:
            trials.append(("coulomb_friction", Term("coulomb", "coulomb")))
        if "offset" not in names:
            trials.append(("force_offset", Term("offset", "offset")))
        if "cogging" not in names:
            res = _force_residual(ident.model, record)
            for period in _cogging_lines(res, record.y, SPEC_COGGING_LINES):
                trials.append(("cogging", Term("cogging", "cogging", period=period)))
        if not trials:
            break
        scored = []
        for effect, term in trials:
            try:
                cand = fit(current.with_terms(term))
            except LpvffError:
                continue
            gain = cand.estimator.log_marginal_likelihood_physical() - lml0
            scored.append((gain, effect, term, cand))
            table.append({"effect": effect, "gain": float(gain),
                          **({"period": float(term.period)} if term.period else {})})
        if not scored:
            break
        penalty = float(np.log(len(trials)))
        gain, effect, term, cand = max(scored, key=lambda s: s[0])
        if not gain - penalty > threshold:
            break
        # a consistency check the evidence cannot make: the force the extended model predicts from the
        # measured motion must fit the record better (a term the w domain cannot carry, e.g. a ripple
        # above the Nyquist frequency that integration attenuates, gains evidence and loses force)
        m = _model_error(cand.model, record)
        m0 = _model_error(ident.model, record)
        if not m["relative_error"] < m0["relative_error"]:
            table.append({"effect": effect, "rejected": "the force error on the record rises from "
                          f"{m0['relative_error']:.4g} to {m['relative_error']:.4g} with it",
                          "gain": float(gain), **({"period": float(term.period)} if term.period else {})})
            break
        current, ident = current.with_terms(term), cand
        params = {c: float(ident.theta(c, ident.rho[:1])[0]) for c in term.columns}
        if term.period:
            params["period"] = float(term.period)
        steps.append({"effect": effect, "evidence": float(gain), "search_penalty": penalty, "parameters": params,
                      "rms": m["rms"], "relative_error": m["relative_error"]})
    if steps:
        # the evidences compare fits on every sample; the reported model is refitted the way identify
        # fits the found spec (a friction term leaves the stick phase out, as identify does)
        ident = identify(record.t, record.u, record.y, record.rho, spec=current, experiment=record.experiment,
                         method=method, noise_model=noise)
        for step in steps:
            cols = [c for c in current.columns if c in step["parameters"]]
            step["parameters"].update({c: float(ident.theta(c, ident.rho[:1])[0]) for c in cols})
    before, after = _model_error(baseline.model, record), _model_error(ident.model, record)
    val = None
    if validation is not None:
        vb, va = _model_error(baseline.model, validation), _model_error(ident.model, validation)
        val = {"rms_before": vb["rms"], "rms_after": va["rms"],
               "relative_error_before": vb["relative_error"], "relative_error_after": va["relative_error"]}
    return SpecDiagnosis(baseline, ident, tuple(steps), before, after, val, tuple(table), noise)
