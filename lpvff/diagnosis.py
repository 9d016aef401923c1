"""Closing the loop on measured data: find what the baseline feedforward model lacks.

:func:`diagnose` works in the force domain with the inverse model

    u(t) = sum_j theta_j phi_j(t)          (linear in the parameters)

whose baseline is the paper's structure ``u = theta_v y' + theta_a y''`` with
constant parameters. Candidate effects add regressor columns (or, for the delay,
shift all of them in time) and are scored by the gain in the log marginal
likelihood (evidence) of a Bayesian linear model whose prior variances and noise
variance are tuned by type-II maximum likelihood (:func:`log_evidence`).

Preprocessing (the inverse-model identification recipe of the EMPS benchmark):

1. zero-phase Butterworth low-pass (order 4, ``min(100 Hz, fs/10)``) of ``y``;
   derivatives by central differences at the full rate;
2. every candidate regressor is built at the full rate (signs, sin/cos, products);
3. *parallel filtering*: every column and ``u`` go through the same zero-phase
   Chebyshev-I low-pass (order 8, 0.05 dB, cutoff ``0.8 / q_fit`` of Nyquist, as
   MATLAB/SciPy ``decimate``), the edges are trimmed, and every ``q``-th sample
   is kept.

Two values of ``q`` are used. ``q_fit = round(fs / 100)`` (10 at 1 kHz) gives
the parameters and the error metrics (the published convention). The evidence
needs residuals that are close to white, so its data are the same filtered
signals thinned out to every ``q_evidence``-th sample, ``q_evidence`` the
smallest of ``q_fit * (1, 2, 5, 10, 20)`` for which the residual of the
*richest* candidate model has lag-1 autocorrelation <= 0.1 (an evidence computed
on correlated residuals counts every sample as independent information and
grows with the sampling rate).

Decision rule: the best candidate is added when its evidence gain minus the
search penalty ``log(number of grid points)`` exceeds ``THRESHOLD = 10`` nats.
For a column that does nothing, twice the ARD evidence gain is at most a
chi-square variable with as many degrees of freedom as the columns added, so
``P(gain > 10) <= P(chi2_2 > 20) = e^-10``; the union bound over a grid of N
trial values is removed by the ``log N`` penalty. The rule thus accepts a
spurious effect with probability ~1e-4 per step when the residual is white.

Two safeguards against a *systematic* remainder that no candidate describes (the evidence
trusts its white-noise model and passes such remainders to whichever column fits them):

* blocked cross-validation: the evidence data are cut into ``CV_FOLDS = 5`` contiguous blocks;
  the model with the candidate (its searched parameter -- period, delay, smoothing -- chosen
  on the training blocks, refined continuously for period and delay) must leave at most
  ``CV_MAX_RATIO = 0.5`` of the held-out residual energy of the model without it. Among the
  candidates above the evidence threshold, the best one that passes is added;
* the stick regime: once a friction term is in the model, the evidence data with
  ``|velocity| < STICK_FRACTION * max|velocity|`` (2 %) are left out, because at rest the
  friction force is set by the loop, not by a function of the velocity; the parameters of
  models with friction are then fitted on the moving samples too (the error metrics stay on
  all samples).

Candidates: Coulomb friction (``tanh(v / eps)``, eps on a grid), force offset, asymmetric
friction, jerk, the paper's snap term with a quadratic ``theta_snap(position)``, cogging (period
searched on a grid uniform in 1/P down to the shortest period still inside the fit band at low
speed), a delay of all regressors (+-20 samples, at least +-25 ms), and a smooth
position-dependent force (Legendre polynomials of degree 1..4 of the scaled position).
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, signal
from scipy.interpolate import CubicSpline

from lpvff.dataio import Record
from lpvff.errors import DataError, LpvffError

__all__ = [
    "diagnose", "DiagnosisResult", "Model", "log_evidence", "load_emps", "emps_paths",
    "EFFECTS", "THRESHOLD", "PUBLISHED_EMPS", "ModelFeedforward",
]

#: Evidence threshold [nats] after the search penalty.
THRESHOLD = 10.0
#: The candidate effects, in the order they are tried.
EFFECTS = ("coulomb_friction", "force_offset", "asymmetric_friction", "jerk", "snap", "cogging", "delay",
           "position_dependent_force")
#: Degree of the Legendre expansion of a position-dependent force (constant excluded: that is the offset).
POSITION_DEGREE = 4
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
    "position_dependent_force": tuple(f"position_p{k}" for k in range(1, 5)),
}
_LAG1_MAX = 0.1
_MAX_PERIODS = 1600         # cap of the cogging grid (cost: one decimation of the record per period)
_EVIDENCE_TOP = 10          # periods of least residual at which the cogging evidence is computed
_Q_MULTIPLES = (1, 2, 5, 10, 20)
_MIN_EVIDENCE_SAMPLES = 100


# --------------------------------------------------------------------------
# evidence of a Bayesian linear model
# --------------------------------------------------------------------------


def log_evidence(Phi, y, return_details: bool = False):
    """Type-II ML log marginal likelihood of ``y = Phi theta + e`` [nats].

    ``theta_i ~ N(0, v_i)``, ``e ~ N(0, s2 I)``; ``v_i`` and ``s2`` maximise the
    evidence (automatic relevance determination). ``y`` and the columns are scaled
    to unit RMS first (the scaling of ``y`` only adds a constant, the same for every
    model of the same target). Cost O(n p^2) once, then O(p^3) per iteration.
    """
    Phi = np.asarray(Phi, dtype=float)
    y = np.asarray(y, dtype=float)
    n, p = Phi.shape
    ys = y / np.sqrt(np.mean(y**2))
    scale = np.sqrt(np.mean(Phi**2, axis=0))
    scale[scale == 0] = 1.0
    X = Phi / scale
    G = X.T @ X
    b = X.T @ ys
    yy = float(ys @ ys)

    def loglik(s2, v):
        A = G / s2 + np.diag(1 / v)
        L = np.linalg.cholesky(A)
        mu = np.linalg.solve(A, b) / s2
        logdetA = 2 * np.sum(np.log(np.diag(L)))
        return -0.5 * (n * np.log(s2) + np.sum(np.log(v)) + logdetA + yy / s2 - b @ mu / s2
                       + n * np.log(2 * np.pi))

    # fixed-point (MacKay / Tipping) updates of the prior precisions and the noise precision
    theta_ls = np.linalg.lstsq(X, ys, rcond=None)[0]
    res = ys - X @ theta_ls
    s2 = max(float(res @ res) / n, 1e-12)
    v = np.clip(theta_ls**2, 1e-8, 1e4)
    v_min, v_max = 1e-14, 1e6
    for _ in range(500):
        A = G / s2 + np.diag(1 / v)
        Sigma = np.linalg.inv(A)
        mu = Sigma @ b / s2
        gamma = np.clip(1 - np.diag(Sigma) / v, 0, 1)
        v_new = np.clip(mu**2 / np.maximum(gamma, 1e-300), v_min, v_max)
        res2 = yy - 2 * b @ mu + mu @ G @ mu
        s2_new = max(res2 / max(n - gamma.sum(), 1.0), 1e-14)
        done = np.all(np.abs(np.log(v_new / v)) < 1e-6) and abs(np.log(s2_new / s2)) < 1e-8
        v, s2 = v_new, s2_new
        if done:
            break
    best_ll = loglik(s2, v)
    value = float(best_ll - n * np.log(np.sqrt(np.mean(y**2))))
    if return_details:
        return value, {"noise_variance": float(s2), "prior_variances": v}
    return value


# --------------------------------------------------------------------------
# filtering and regressors
# --------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def _cheby_sos(q: int):
    return signal.cheby1(8, 0.05, 0.8 / q, output="sos")


def _parallel_filter(X: np.ndarray, q: int) -> np.ndarray:
    """The decimation filter of ``decimate`` (zero phase), applied to the columns of X."""
    if q <= 1:
        return X
    return signal.sosfiltfilt(_cheby_sos(q), X, axis=0)


def _lag1(x: np.ndarray) -> float:
    x = x - x.mean()
    return float(x[1:] @ x[:-1] / (x @ x))


def _columns(effects, period, pos, vel, acc, jerk, snap, eps=0.0, basis=(0.0, 1.0)) -> tuple[list[str], np.ndarray]:
    """Regressor columns of a model with ``effects`` from the motion signals; the Coulomb
    column is ``sign(vel)`` (``eps = 0``) or ``tanh(vel / eps)``."""
    cols = {"velocity": vel, "acceleration": acc}
    for e in effects:
        if e == "coulomb_friction":
            cols["coulomb"] = np.sign(vel) if eps <= 0 else np.tanh(vel / eps)
        elif e == "force_offset":
            cols["offset"] = np.ones_like(vel)
        elif e == "asymmetric_friction":
            cols["velocity_positive"] = vel * (vel > 0)
            cols["coulomb_positive"] = (vel > 0).astype(float)
        elif e == "jerk":
            cols["jerk"] = jerk
        elif e == "snap":
            # theta_snap(p) = s0 + s1 p + s2 p^2 (p the scaled position) in the force
            # u = d2/dt2 (theta_snap(p) y''): columns d2/dt2 (p^k y''), k = 0, 1, 2
            c0, sc = basis
            p, dp, ddp = (pos - c0) / sc, vel / sc, acc / sc
            cols["snap"] = snap
            cols["snap_p"] = p * snap + 2 * dp * jerk + ddp * acc
            cols["snap_p2"] = p**2 * snap + 4 * p * dp * jerk + (2 * dp**2 + 2 * p * ddp) * acc
        elif e == "cogging":
            cols["cogging_sin"] = np.sin(2 * np.pi * pos / period)
            cols["cogging_cos"] = np.cos(2 * np.pi * pos / period)
        elif e == "position_dependent_force":
            # f(p) = sum_k c_k P_k(p), Legendre polynomials of the scaled position p in [-1, 1]
            c0, sc = basis
            p = (pos - c0) / sc
            for k in range(1, POSITION_DEGREE + 1):
                cols[f"position_p{k}"] = np.polynomial.legendre.legval(p, np.eye(POSITION_DEGREE + 1)[k])
        elif e != "delay":
            raise LpvffError(f"unknown effect '{e}'")
    return list(cols), np.column_stack(list(cols.values()))


@dataclass
class Model:
    """A fitted force-domain model: effects, cogging period, delay and parameters."""

    effects: tuple = ()
    period: float | None = None
    delay: float = 0.0
    names: list = field(default_factory=list)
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


class ModelFeedforward:
    """Feedforward object for :func:`lpvff.simulation.simulate` (``.force(R, P)``)."""

    def __init__(self, model: Model, name: str = ""):
        self.model = model
        self.name = name

    def force(self, R, P=None):
        return self.model.force_from_derivatives(R)


class _Prepared:
    """A record filtered and differentiated at the full rate, ready for any model."""

    def __init__(self, record: Record, cutoff: float | None = None):
        if record.u is None or record.y is None:
            raise DataError(f"{record.source or 'record'}: diagnose needs columns u and y")
        if record.n < 500:
            raise DataError(f"{record.source or 'record'}: diagnose needs at least 500 samples, got {record.n}")
        self.record = record
        self.t = record.t
        self.Ts = record.Ts
        self.fs = 1 / self.Ts
        self.cutoff = float(cutoff or min(100.0, self.fs / 10))
        sos = signal.butter(4, self.cutoff, fs=self.fs, output="sos")
        yf = signal.sosfiltfilt(sos, record.y)
        sig = [yf]
        for _ in range(4):
            sig.append(np.gradient(sig[-1], self.Ts))
        self.signals = sig                      # pos, vel, acc, jerk, snap
        self.basis = (float(np.mean(yf)), float(max(np.ptp(yf) / 2, 1e-12)))
        self.u = np.asarray(record.u, float)
        self._splines = None
        self.q_fit = max(1, int(round(self.fs / 100)))
        # delays searched: +-20 samples, and at least +-25 ms at fast sampling
        self.max_shift = int(min(max(20, np.ceil(0.025 / self.Ts)), 100))
        self._cache = {}
        self.ev_rows = None                     # rows of the evidence data in use (None: all)
        self.fit_rows = None                    # rows of the q_fit data for friction models (None: all)

    def shifted(self, tau: float):
        if tau == 0:
            return self.signals
        if self._splines is None:
            self._splines = [CubicSpline(self.t, s) for s in self.signals]
        tt = np.clip(self.t + tau, self.t[0], self.t[-1])
        return [s(tt) for s in self._splines]

    def trim(self, q: int) -> int:
        return max(50, 10 * self.q_fit) + self.max_shift + 2

    def _decimate(self, X, q):
        """Parallel filter with the q_fit decimation filter, trim, keep every q-th sample
        (q a multiple of q_fit: the evidence data are the fit data thinned out)."""
        Xf = _parallel_filter(X, self.q_fit)
        m = self.trim(q)
        return Xf[m:len(Xf) - m:q]

    def target(self, q: int) -> np.ndarray:
        key = ("u", q)
        if key not in self._cache:
            self._cache[key] = self._decimate(self.u[:, None], q)[:, 0]
        return self._cache[key]

    def decimated_time(self, q):
        m = self.trim(q)
        return self.t[m:len(self.t) - m:q]

    def design(self, effects, period, tau, q, eps=0.0):
        names, X = _columns(effects, period, *self.shifted(tau), eps=eps, basis=self.basis)
        return names, self._decimate(X, q)

    def motion(self, q, tau=0.0):
        """Decimated (unfiltered-by-Chebyshev) position and velocity for plots."""
        m = self.trim(q)
        pos, vel = self.shifted(tau)[:2]
        return pos[m:len(pos) - m:q], vel[m:len(vel) - m:q]


def _fit(prep: _Prepared, effects, period, tau, q=None, eps=0.0) -> Model:
    q = q or prep.q_fit
    names, X = prep.design(effects, period, tau, q, eps)
    u = prep.target(q)
    if prep.fit_rows is not None and q == prep.q_fit and any(e in _FRICTION for e in effects):
        X, u = X[prep.fit_rows], u[prep.fit_rows]      # friction models: parameters from the moving samples
    theta = np.linalg.lstsq(X, u, rcond=None)[0]
    return Model(tuple(effects), period, tau, names, theta, eps, prep.basis)


def _metrics(prep: _Prepared, model: Model) -> dict:
    q = prep.q_fit
    names, X = prep.design(model.effects, model.period, model.delay, q, model.eps)
    u = prep.target(q)
    res = u - X @ model.theta
    return {"rms": float(np.sqrt(np.mean(res**2))),
            "relative_error": float(np.linalg.norm(res) / np.linalg.norm(u))}


def _residual(prep: _Prepared, model: Model):
    q = prep.q_fit
    names, X = prep.design(model.effects, model.period, model.delay, q, model.eps)
    u = prep.target(q)
    return u - X @ model.theta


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


def _choose_q_evidence(prep: _Prepared) -> tuple[int, dict]:
    rich = [e for e in EFFECTS if e not in ("cogging", "delay", "position_dependent_force")]
    lags = {}
    for mult in _Q_MULTIPLES:
        q = prep.q_fit * mult
        n = len(prep.decimated_time(q))
        if n < _MIN_EVIDENCE_SAMPLES and lags:
            break
        names, X = prep.design(rich, None, 0.0, q)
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


def _design(prep, effects, st, q):
    """Evidence design matrix: the q-decimated columns, rows restricted to ``prep.ev_rows``."""
    names, X = prep.design(effects, st["period"], st["tau"], q, st["eps"])
    return names, (X if prep.ev_rows is None else X[prep.ev_rows])


def _ev_target(prep, q):
    u = prep.target(q)
    return u if prep.ev_rows is None else u[prep.ev_rows]


#: Once a friction term is in the model, evidence data with |velocity| below this fraction of the
#: peak velocity (the stick/creep regime, where the friction force is set by the loop and not by
#: the velocity) are left out of the evidence.
STICK_FRACTION = 0.02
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


def _score(prep, effects, st, q_ev, base_ev, candidate):
    """Best evidence gain of ``candidate`` added to the model ``effects`` with settings ``st``
    (period, tau, eps); returns (gain, search penalty, new settings, cross-validation ratio):
    the ratio is the blocked-CV residual energy with the candidate (its searched parameter
    chosen on the training blocks) over that without it."""
    u = _ev_target(prep, q_ev)
    X0 = _design(prep, effects, st, q_ev)[1]
    cv0 = _cv_sse([X0], u)
    if candidate == "cogging":
        grid = _period_grid(prep)
        if grid.size == 0:
            return -np.inf, 0.0, st, np.inf
        pos = prep.shifted(st["tau"])[0]

        def design_of(P):
            Xc = prep._decimate(np.column_stack([np.sin(2 * np.pi * pos / P), np.cos(2 * np.pi * pos / P)]), q_ev)
            if prep.ev_rows is not None:
                Xc = Xc[prep.ev_rows]
            return np.hstack([X0, Xc])

        designs = [design_of(P) for P in grid]
        # the evidence (an iterative optimisation) only at the periods with the least residual
        sse = np.array([np.sum((u - X @ np.linalg.lstsq(X, u, rcond=None)[0]) ** 2) for X in designs])
        top = np.argsort(sse)[:_EVIDENCE_TOP]
        evs = np.full(grid.size, -np.inf)
        evs[top] = [log_evidence(designs[i], u) for i in top]
        P_best, ev_best = _refine(lambda P: log_evidence(design_of(P), u), 1 / grid, int(np.argmax(evs)),
                                  lambda k: 1 / k)
        # cross-validation: on each fold the period is refined near the best grid period by the
        # training residual (the grid is too coarse to keep the phase over held-out positions)
        dk = abs(1 / grid[0] - 1 / grid[1]) if grid.size > 1 else 0.5 / float(np.ptp(pos))
        cv1 = _cv_refined(lambda k: design_of(1 / k), 1 / P_best, dk, u)
        return ev_best - base_ev, float(np.log(grid.size)), dict(st, period=P_best), cv1 / cv0
    if candidate == "delay":
        grid = _delay_grid(prep)
        designs = [_design(prep, effects, dict(st, tau=float(d)), q_ev)[1] for d in grid]
        evs = np.array([log_evidence(X, u) for X in designs])
        d_best, ev_best = _refine(lambda d: log_evidence(_design(prep, effects, dict(st, tau=float(d)), q_ev)[1], u),
                                  grid, int(np.argmax(evs)), lambda x: x)
        cv1 = _cv_refined(lambda d: _design(prep, effects, dict(st, tau=float(d)), q_ev)[1], d_best, prep.Ts, u)
        return ev_best - base_ev, float(np.log(grid.size)), dict(st, tau=float(d_best)), cv1 / cv0
    trials = [st]
    if candidate == "coulomb_friction":
        vmax = float(np.max(np.abs(prep.signals[1])))
        trials = [dict(st, eps=e * vmax) for e in _EPS_GRID]
    best = (-np.inf, st)
    designs = []
    for trial in trials:
        X1 = _design(prep, list(effects) + [candidate], trial, q_ev)[1]
        if not _independent(X1[:, X0.shape[1]:], X0):
            continue
        designs.append(X1)
        ev = log_evidence(X1, u)
        if ev > best[0]:
            best = (ev, trial)
    ratio = _cv_sse(designs, u) / cv0 if designs else np.inf
    return best[0] - base_ev, float(np.log(len(trials))), best[1], ratio


# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------


@dataclass
class DiagnosisResult:
    """Outcome of :func:`diagnose`; ``to_dict()`` is the command line's JSON."""

    baseline: Model
    final: Model
    steps: list
    before: dict
    after: dict
    q_fit: int
    q_evidence: int
    lag1: dict
    cutoff: float
    validation: dict | None = None
    candidates: list = field(default_factory=list)
    _prep: _Prepared | None = field(default=None, repr=False)

    @property
    def effects(self) -> list:
        return [s["effect"] for s in self.steps]

    def to_dict(self) -> dict:
        out = {
            "effect": self.effects[0] if self.effects else "none",
            "effects": list(self.effects),
            "steps": [dict(s) for s in self.steps],
            "rms_before": self.before["rms"], "rms_after": self.after["rms"],
            "relative_error_before": self.before["relative_error"],
            "relative_error_after": self.after["relative_error"],
            "baseline_terms": list(getattr(self, "baseline_terms", ["velocity", "acceleration"])),
            "baseline_snap_evidence": getattr(self, "snap_gain", None),
            "baseline_parameters": self.baseline.parameters(),
            "final_parameters": self.final.parameters(),
            "settings": {"lowpass_cutoff_hz": self.cutoff, "q_fit": self.q_fit,
                         "q_evidence": self.q_evidence, "threshold_nats": THRESHOLD,
                         "cv_folds": CV_FOLDS, "cv_max_ratio": CV_MAX_RATIO, "stick_fraction": STICK_FRACTION,
                         "lag1_by_q": {str(k): v for k, v in self.lag1.items()}},
            "candidates": self.candidates,
        }
        if self.validation is not None:
            out["validation"] = dict(self.validation)
        return out

    def simulation_feedforwards(self):
        """(before, after) objects with ``.force(R, P)`` for :func:`lpvff.simulation.simulate`."""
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

    def step_residuals(self):
        """(t, [residual of the baseline, after step 1, ...]) on the q_fit data."""
        prep = self._prep
        models = [self.baseline] + list(getattr(self, "step_models", []))
        return prep.decimated_time(prep.q_fit), [_residual(prep, m) for m in models]

    def plot_steps(self, path=None, validation: Record | None = None):
        """Residual of the baseline and after each step vs time (one row per model); with
        ``validation``, a second column shows the same models applied to it."""
        from matplotlib.figure import Figure

        t, res = self.step_residuals()
        labels = ["baseline"] + [f"+ {e}" for e in self.effects]
        cols = 2 if validation is not None else 1
        fig = Figure(figsize=(10, 1.6 * len(res) + 0.6))
        ax = fig.subplots(len(res), cols, sharex=True, sharey=True, squeeze=False)
        vres = []
        if validation is not None:
            vprep = _Prepared(validation, self.cutoff)
            tv = vprep.decimated_time(vprep.q_fit)
            vres = [_residual(vprep, m) for m in [self.baseline] + list(getattr(self, "step_models", []))]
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
        if path is not None:
            fig.savefig(path, dpi=110, format="png")
        return fig

    def plot(self, path=None):
        """Residual before/after vs time, velocity, position and its spectrum; PNG at ``path``."""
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
        if path is not None:
            fig.savefig(path, dpi=110, format="png")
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
    q_ev, lags = _choose_q_evidence(prep)
    u_ev = prep.target(q_ev)
    st = {"period": None, "tau": 0.0, "eps": 0.0}
    # the paper's structure: velocity + acceleration, plus the snap term when the evidence supports it
    base_effects = []
    ev0 = log_evidence(_design(prep, [], st, q_ev)[1], u_ev)
    snap_gain = log_evidence(_design(prep, ["snap"], st, q_ev)[1], u_ev) - ev0
    if snap_gain > threshold:
        base_effects = ["snap"]
    current = list(base_effects)
    baseline = _fit(prep, current, None, 0.0)
    before = _metrics(prep, baseline)
    steps, table, history = [], [], []
    model = baseline
    candidates = [e for e in effects if e not in current]
    for _ in range(max_steps):
        base_ev = log_evidence(_design(prep, current, st, q_ev)[1], u_ev)
        scores = {c: _score(prep, current, st, q_ev, base_ev, c) for c in candidates if c not in current}
        table.append({c: {"gain": float(sc[0]) if np.isfinite(sc[0]) else None, "penalty": sc[1],
                          "cv_ratio": float(sc[3]) if np.isfinite(sc[3]) else None,
                          **_searched(c, sc[2])}
                      for c, sc in scores.items()})
        if not scores:
            break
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
                u_ev = _ev_target(prep, q_ev)
        model = _fit(prep, current, st["period"], st["tau"], eps=st["eps"])
        history.append((list(current), dict(st)))
        m = _metrics(prep, model)
        steps.append({"effect": best, "evidence": float(gain), "search_penalty": penalty,
                      "cv_ratio": float(cv_ratio),
                      "parameters": model.parameters(), "rms": m["rms"],
                      "relative_error": m["relative_error"]})
    after = _metrics(prep, model)
    val = None
    if validation is not None:
        vprep = _Prepared(validation, prep.cutoff)
        vb, va = _metrics(vprep, baseline), _metrics(vprep, model)
        val = {"rms_before": vb["rms"], "rms_after": va["rms"],
               "relative_error_before": vb["relative_error"], "relative_error_after": va["relative_error"]}
        for s, (eff, stk) in zip(steps, history):
            mk = _fit(prep, eff, stk["period"], stk["tau"], eps=stk["eps"])
            s["validation_relative_error"] = _metrics(vprep, mk)["relative_error"]
            s["validation_rms"] = _metrics(vprep, mk)["rms"]
    result = DiagnosisResult(baseline, model, steps, before, after, prep.q_fit, q_ev, lags, prep.cutoff,
                             val, table, prep)
    result.step_models = [_fit(prep, eff, stk["period"], stk["tau"], eps=stk["eps"]) for eff, stk in history]
    result.baseline_terms = ["velocity", "acceleration"] + (["snap"] if base_effects else [])
    result.snap_gain = float(snap_gain)
    return result



def refit(record: Record, effects, period=None, delay=0.0, cutoff=None, q=None, eps=0.0):
    """Fit a given model structure to ``record`` (least squares on the q_fit data); returns
    (Model, metrics)."""
    prep = _Prepared(record, cutoff)
    model = _fit(prep, list(effects), period, delay, q, eps)
    return model, _metrics(prep, model)


def evaluate(record: Record, model: Model, cutoff=None) -> dict:
    """rms and relative error of a fitted ``model`` on another ``record``."""
    return _metrics(_Prepared(record, cutoff), model)


# --------------------------------------------------------------------------
# EMPS data
# --------------------------------------------------------------------------


_EMPS_FILES = {"estimation": "DATA_EMPS.mat", "validation": "DATA_EMPS_PULSES.mat"}


def emps_paths(directory: str | None = None) -> dict:
    """Paths of the two EMPS files: ``directory``, ``$LPVFF_EMPS_DIR``, ``../shared/data/emps`` beside
    the repository, the ``nonlinear_benchmarks`` cache (``~/.nonlinear_benchmarks/EMPS``), or that
    package's download."""
    beside = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "data", "emps")
    cache = os.path.join(os.path.expanduser("~"), ".nonlinear_benchmarks", "EMPS")
    candidates = [directory, os.environ.get("LPVFF_EMPS_DIR"), os.path.normpath(beside),
                  "/work/shared/data/emps", cache]
    for d in candidates:
        if d and all(os.path.exists(os.path.join(d, f)) for f in _EMPS_FILES.values()):
            return {k: os.path.join(d, f) for k, f in _EMPS_FILES.items()}
    try:
        import nonlinear_benchmarks
        locs = nonlinear_benchmarks.EMPS(data_file_locations=True)
    except Exception as exc:  # noqa: BLE001 - any failure means: not available
        raise DataError(f"EMPS data not found ({exc})") from None
    locs = [str(p) for p in (locs if isinstance(locs, (list, tuple)) else [locs])]
    out = {}
    for k, f in _EMPS_FILES.items():
        hit = [p for p in locs if os.path.basename(p) == f]
        if not hit:
            raise DataError(f"EMPS file {f} not among {locs}")
        out[k] = hit[0]
    return out


def load_emps(which: str = "estimation", directory: str | None = None) -> Record:
    """An EMPS recording as a Record: u = gtau * vir, y = rho = qm, r = qg."""
    import scipy.io as sio

    if which not in _EMPS_FILES:
        raise LpvffError(f"which must be 'estimation' or 'validation', got {which!r}")
    path = emps_paths(directory)[which]
    d = sio.loadmat(path)
    get = lambda k: np.asarray(d[k], float).ravel()  # noqa: E731
    u = float(get("gtau")[0]) * get("vir")
    return Record(t=get("t"), r=get("qg"), rho=get("qm"), u=u, y=get("qm"), source=path)


def plot_tracking(t, errors: dict, path=None):
    """Closed-loop tracking errors ``{label: e(t)}`` [m] in one panel."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.2))
    ax = fig.subplots()
    for label, e in errors.items():
        ax.plot(t, 1e6 * np.asarray(e), lw=0.8, label=f"{label} (rms {np.sqrt(np.mean(np.square(e))):.3g} m)")
    ax.set(xlabel="time [s]", ylabel="tracking error [um]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110, format="png")
    return fig


# --------------------------------------------------------------------------
# robustness sweep (simulated plant, settings the identification is not told)
# --------------------------------------------------------------------------


def _sweep_cases():
    """(name, Ts, waypoints, bounds (v, a, j, d), noise std, effect spec, expected first effect)."""
    B0, B1 = (0.5, 1, 4, 16), (0.3, 2, 10, 100)
    two, one, five = [0.2, 0.8, 0.3], [0.2, 0.8], [0.1, 0.9, 0.4, 0.6, 0.2]
    return [
        ("clean, noise 0", 2e-3, two, B0, 0, {}, "none"),
        ("clean, noise 1e-8", 2e-3, two, B0, 1e-8, {}, "none"),
        ("clean, noise 1e-7", 2e-3, two, B0, 1e-7, {}, "none"),
        ("clean, noise 1e-6", 2e-3, two, B0, 1e-6, {}, "none"),
        ("clean, noise 0, Ts 1 ms", 1e-3, two, B0, 0, {}, "none"),
        ("clean, noise 1e-7, Ts 1 ms", 1e-3, two, B0, 1e-7, {}, "none"),
        ("clean, noise 1e-7, Ts 0.5 ms, 1 move", 5e-4, one, B0, 1e-7, {}, "none"),
        ("clean, noise 1e-7, 1 move", 2e-3, one, B0, 1e-7, {}, "none"),
        ("clean, noise 1e-7, Ts 1 ms, 4 moves", 1e-3, five, B1, 1e-7, {}, "none"),
        ("clean, noise 1e-6, Ts 1 ms, 4 moves", 1e-3, five, B1, 1e-6, {}, "none"),
        ("clean, noise 1e-8, Ts 0.5 ms, 1 move", 5e-4, one, B0, 1e-8, {}, "none"),
        ("Coulomb 0.05 N", 2e-3, two, B0, 1e-7, {"coulomb": 0.05}, "coulomb_friction"),
        ("Coulomb 0.05 N, noise 1e-6", 2e-3, two, B0, 1e-6, {"coulomb": 0.05}, "coulomb_friction"),
        ("Coulomb 2 N, Ts 1 ms", 1e-3, two, B0, 1e-7, {"coulomb": 2.0}, "coulomb_friction"),
        ("Coulomb 0.3 N, Ts 1 ms, 4 moves, noise 1e-6", 1e-3, five, B1, 1e-6, {"coulomb": 0.3}, "coulomb_friction"),
        ("Coulomb 0.5 N, Ts 1 ms, 1 move", 1e-3, one, B0, 1e-7, {"coulomb": 0.5}, "coulomb_friction"),
        ("Coulomb 0.3 N, sign (stick)", 2e-3, two, B0, 1e-7, {"coulomb_sign": 0.3}, "coulomb_friction"),
        ("Coulomb 1 N, Ts 0.5 ms, noise 1e-8", 5e-4, two, B0, 1e-8, {"coulomb": 1.0}, "coulomb_friction"),
        ("offset 0.05 N", 2e-3, two, B0, 1e-7, {"offset": 0.05}, "force_offset"),
        ("offset 0.05 N, noise 1e-6", 2e-3, two, B0, 1e-6, {"offset": 0.05}, "force_offset"),
        ("offset 1 N, Ts 1 ms, 1 move", 1e-3, one, B0, 1e-7, {"offset": 1.0}, "force_offset"),
        ("offset 0.3 N, Ts 1 ms, 4 moves, noise 0", 1e-3, five, B1, 0, {"offset": 0.3}, "force_offset"),
        ("cogging 0.05 N / 5 mm, Ts 1 ms", 1e-3, two, B0, 1e-7, {"cogging": (0.05, 0.005)}, "cogging"),
        ("cogging 0.5 N / 100 mm", 2e-3, two, B0, 1e-7, {"cogging": (0.5, 0.1)}, "cogging"),
        ("cogging 0.2 N / 20 mm, Ts 1 ms, 4 moves, noise 1e-8", 1e-3, five, B1, 1e-8,
         {"cogging": (0.2, 0.02)}, "cogging"),
        ("cogging 0.05 N / 100 mm, noise 1e-6", 2e-3, two, B0, 1e-6, {"cogging": (0.05, 0.1)}, "cogging"),
        ("cogging 0.1 N / 10 mm on the load, 1 move", 2e-3, one, B0, 1e-7, {"cogging_load": (0.1, 0.01)}, "cogging"),
        ("cogging 0.3 N / 50 mm, Ts 0.5 ms", 5e-4, two, B0, 1e-7, {"cogging": (0.3, 0.05)}, "cogging"),
        ("delay 1 ms, Ts 1 ms", 1e-3, two, B0, 1e-7, {"delay": 1e-3}, "delay"),
        ("delay 1 ms, Ts 2 ms", 2e-3, two, B0, 1e-7, {"delay": 1e-3}, "delay"),
        ("delay 4 ms", 2e-3, two, B0, 1e-7, {"delay": 4e-3}, "delay"),
        ("delay 2 ms, 4 moves, noise 1e-6", 2e-3, five, B1, 1e-6, {"delay": 2e-3}, "delay"),
        ("delay 6 ms, Ts 0.5 ms, 1 move, noise 1e-8", 5e-4, one, B0, 1e-8, {"delay": 6e-3}, "delay"),
        ("delay 10 ms, Ts 1 ms, 1 move", 1e-3, one, B0, 1e-7, {"delay": 10e-3}, "delay"),
    ]


def _sweep_disturbance(spec):
    """Force on mass 1 ``f(t, x)`` (x = [x1, x2, v1, v2]) and the input delay of an effect spec."""
    kw = {}
    for key, val in spec.items():
        if key == "coulomb":
            kw["disturbance"] = lambda t, x, F=val: -F * np.tanh(x[2] / 1e-3)
        elif key == "coulomb_sign":
            kw["disturbance"] = lambda t, x, F=val: -F * np.sign(x[2])
        elif key == "offset":
            kw["disturbance"] = lambda t, x, F=val: F * np.ones(x.shape[1])
        elif key == "cogging":
            kw["disturbance"] = lambda t, x, A=val[0], P=val[1]: A * np.sin(2 * np.pi * x[0] / P)
        elif key == "cogging_load":
            kw["disturbance"] = lambda t, x, A=val[0], P=val[1]: A * np.sin(2 * np.pi * x[1] / P)
        elif key == "delay":
            kw["input_delay"] = val
    return kw


def robustness_sweep(names=None, seed: int = 11, closed_loop: bool = True):
    """Simulate each case of the robustness sweep (feedback only; RK4 with 2-4 substeps),
    diagnose it, and return rows ``{case, expected, effects, parameter, rel_before, rel_after}``;
    with ``closed_loop`` also the RMS tracking error of the same plant (same noise) with the
    baseline and with the diagnosed feedforward (``tracking_before``, ``tracking_after``)."""
    from lpvff.simulation import simulate
    from lpvff.trajectory import Bounds, multi_move

    rows = []
    for name, Ts, wp, b, sigma, spec, expected in _sweep_cases():
        if names is not None and name not in names:
            continue
        traj = multi_move(wp, Bounds(*b), Ts=Ts, dwell=0.2)
        n = int(round(traj.duration / Ts)) + 1
        noise = sigma * np.random.default_rng(seed).standard_normal(n)
        kw = dict(Ts=Ts, substeps=2 if Ts < 2e-3 else 4, noise=noise, **_sweep_disturbance(spec))
        data = simulate(traj, **kw)
        result = diagnose(Record(**data.as_columns()))
        out = result.to_dict()
        par = out["steps"][0]["parameters"] if out["steps"] else {}
        text = {"coulomb_friction": lambda: f"Fc = {par['coulomb']:.3g} N",
                "force_offset": lambda: f"offset = {par['offset']:.3g} N",
                "cogging": lambda: f"P = {1e3 * par['period']:.4g} mm, A = {par['cogging_amplitude']:.3g} N",
                "delay": lambda: f"tau = {1e3 * par['delay']:.4g} ms"}.get(out["effect"], lambda: "")()
        rows.append({"case": name, "expected": expected, "effects": out["effects"], "parameter": text,
                     "rel_before": out["relative_error_before"], "rel_after": out["relative_error_after"]})
        if closed_loop:
            before, after = result.simulation_feedforwards()
            rows[-1]["tracking_before"] = simulate(traj, before, **kw).rms_error()
            rows[-1]["tracking_after"] = simulate(traj, after, **kw).rms_error()
    return rows
