"""The feedforward model as data: terms in ``w`` (the n-fold integral of u), their regressors and parameters.

A model spec declares ``w = sum_i theta_i(rho) (psi_i x)`` (paper eq. 8a, 23a): every term is a
parameter, constant or a function of the scheduling variable rho through a kernel, times a
regressor ``psi_i x`` of a position signal ``x`` -- the measured output ``y`` when the model is
identified, the reference ``r`` when it is applied.  The applied force is the exact n-th time
derivative of ``w_ff`` (eq. 8b, n = ``integrations``, 2 for the paper's plant):

    d^n/dt^n [theta(rho) s] = sum_j C(n, j) (d^j/dt^j theta(rho(t))) s^(n-j),
    d/dt theta = grad theta . rho',   d2/dt2 theta = rho'^T (Hess theta) rho' + grad theta . rho''.

so the force needs theta, its gradient and Hessian in rho (exact, from
:class:`lpvff.gp.functions.ParameterFunction`) and the derivatives of the regressor ``s``; nothing
of theta is differentiated numerically.  The *static* LPV feedforward keeps only the ``j = 0``
term, the LTI one also freezes rho.

Regressors (the command-line contract's names; ``x0`` the experiment's first sample):

``integral`` ``int(x - x0)``, ``position`` ``x - x0``, ``velocity`` ``dx/dt``, ``acceleration``
``d2x/dt2``: derivatives of order -1, 0, 1, 2 (the force-domain term is the derivative of order
``order + n``).  Forces the paper's model may lack enter ``w`` as their n-fold integrals:
``coulomb`` sign(dx/dt) (``smoothing`` > 0: tanh(v / smoothing); a velocity below :data:`REST_SPEED` (1e-4) of the
record's largest counts as rest, where the sign of a measured zero would be noise), ``offset`` 1, ``cogging`` sin and
cos of 2 pi x / ``period`` (two parameters), ``viscous_positive`` dx/dt where it is positive,
``coulomb_positive`` 1 where dx/dt > 0 (with ``velocity`` and ``coulomb`` these make friction
direction-dependent), ``legendre`` P_k((x - center)/scale), k = 1..degree (a smooth
position-dependent force).  Kernels: ``constant``, ``se`` (squared exponential in rho, one length
scale per dimension), ``trig`` (a finite Fourier basis in the angles rho, ``order`` K, default 2;
``trig_prior`` ``product``, ``orders`` or ``features``: :class:`lpvff.gp.kernels.TrigKernel`), a list of
these (a sum: one function of each kind, tuned together) and ``polynomial`` (``degree``, ``center``,
``scale``: a polynomial in ``(rho - center) / scale``, for model files written by hand; ``identify``
fits the others).  A top-level ``delay`` [s] evaluates every regressor at ``t + delay``; ``noise``
says where the equation error is white (:attr:`ModelSpec.noise_model`).

Forces inside the integral: a term with ``where="force"`` (regressor ``offset`` g = 1, ``coulomb``
or ``velocity``) has the w column ``I^n [theta(rho(t)) g(t)]`` (:func:`force_sources`; theta over the
measured position with ``over="y"``) and the feedforward ``theta(rho(r)) g(r)``, exact, with no
chain-rule terms.  A term with ``role="nuisance"`` (e.g. ``sinusoid``, sin and cos of 2 pi f t) is
fitted and left out of the feedforward.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from math import comb, factorial
from typing import Mapping

import numpy as np

from lpvff import signals
from lpvff.gp import functions
from lpvff.errors import LpvffError
from lpvff.gp.functions import ParameterFunction
from lpvff.gp.kernels import MAX_TRIG_ORDER

DERIVATIVES = {"integral": -1, "position": 0, "velocity": 1, "acceleration": 2}
"""Regressors that are derivatives of x (order -1 is the integral)."""
FORCES = ("coulomb", "offset", "cogging", "viscous_positive", "coulomb_positive", "legendre", "sinusoid")
"""Regressors that are forces entered in w as their n-fold integral."""
FORCE_PLACED = ("offset", "coulomb", "velocity")
"""Regressors ``g`` a term may carry with ``"where": "force"``: theta(rho) g before the n-fold integral."""
WHERE = ("w", "force")
OVER = ("rho", "y")
ROLES = ("feedforward", "nuisance")
KERNELS = ("constant", "se", "trig", "polynomial")
SUMMABLE = ("constant", "se", "trig")
"""Kernels a list (a sum of kernels) may hold."""
NOISE_MODELS = ("w", "increments")
FRICTION = ("coulomb", "coulomb_positive", "viscous_positive")
TERM_KEYS = {"name", "regressor", "kernel", "period", "smoothing", "degree", "center", "scale", "order",
             "trig_prior", "where", "over", "role", "frequency"}
TRIG_PRIORS = ("product", "orders", "features")
"""Priors of the trig kernel's weights (:class:`lpvff.gp.kernels.TrigKernel`): one variance per order and
dimension, per combination of orders, or per feature."""
MODEL_FORMAT = "lpvff-model"
MODEL_VERSION = 1
MAX_MODEL_BYTES = 50_000_000


# ----------------------------------------------------------------------------- spec
@dataclass(frozen=True)
class Term:
    """One term ``theta(rho) * psi x`` of the model in w."""

    name: str
    regressor: str
    kernel: str = "constant"
    period: float | None = None          # cogging
    smoothing: float = 0.0               # coulomb: tanh(v / smoothing) when > 0
    degree: int = 0                      # legendre
    center: float = 0.0                  # legendre
    scale: float = 1.0                   # legendre
    kernel_order: int | None = None      # trig: the spec's "order" (None: the default, 2)
    trig_prior: str | None = None        # trig: "product" (default), "orders" or "features"
    where: str = "w"                     # "w": theta(rho) psi x in w; "force": I^n [theta(rho) g]
    over: str = "rho"                    # what theta of a force-placed term is a function of
    role: str = "feedforward"            # "nuisance": fitted, left out of the feedforward
    frequency: float | None = None       # sinusoid [Hz]

    def __post_init__(self):
        where = f"term '{self.name}'"
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise LpvffError(f"term name {self.name!r} must be a plain identifier (letters, digits, _)")
        if self.regressor not in DERIVATIVES and self.regressor not in FORCES:
            raise LpvffError(f"{where}: unknown regressor {self.regressor!r} "
                             f"(known: {', '.join([*DERIVATIVES, *FORCES])})")
        if isinstance(self.kernel, (list, tuple)):
            kinds = tuple(self.kernel)
            if not kinds:
                raise LpvffError(f"{where}: an empty kernel list (a sum needs at least one of "
                                 f"{', '.join(SUMMABLE)})")
            bad = [k for k in kinds if k not in SUMMABLE]
            if bad:
                raise LpvffError(f"{where}: unknown kernel {bad[0]!r} in the sum (a sum may hold "
                                 f"{', '.join(SUMMABLE)})")
            object.__setattr__(self, "kernel", kinds[0] if len(kinds) == 1 else kinds)
        elif self.kernel not in KERNELS:
            raise LpvffError(f"{where}: unknown kernel {self.kernel!r} (known: {', '.join(KERNELS)})")
        if self.kernel_order is not None:
            if "trig" not in self.kernels:
                raise LpvffError(f"{where}: 'order' belongs to the trig kernel, and the term's kernel is "
                                 f"{self.kernel!r}")
            if isinstance(self.kernel_order, bool) or self.kernel_order != int(self.kernel_order) or \
                    not 1 <= int(self.kernel_order) <= MAX_TRIG_ORDER:
                raise LpvffError(f"{where}: the trig kernel's order must be an integer from 1 to "
                                 f"{MAX_TRIG_ORDER}, got {self.kernel_order!r}")
            object.__setattr__(self, "kernel_order", int(self.kernel_order))
        if self.trig_prior is not None:
            if "trig" not in self.kernels:
                raise LpvffError(f"{where}: 'trig_prior' belongs to the trig kernel, and the term's kernel is "
                                 f"{self.kernel!r}")
            if self.trig_prior not in TRIG_PRIORS:
                raise LpvffError(f"{where}: trig_prior must be one of {', '.join(TRIG_PRIORS)}, "
                                 f"got {self.trig_prior!r}")
        if self.regressor == "cogging":
            if self.period is None:
                raise LpvffError(f"{where}: the cogging regressor needs a 'period' [m]")
            if not (np.isfinite(self.period) and self.period > 0):
                raise LpvffError(f"{where}: period must be a positive number, got {self.period}")
        if self.regressor == "legendre" and not (1 <= int(self.degree) <= 12):
            raise LpvffError(f"{where}: the legendre regressor needs a 'degree' from 1 to 12")
        if self.kernel == "polynomial" and not (1 <= int(self.degree) <= 12):
            raise LpvffError(f"{where}: the polynomial kernel needs a 'degree' from 1 to 12")
        if (self.regressor == "legendre" or self.kernel == "polynomial") and not (np.isfinite(self.scale) and self.scale > 0):
            raise LpvffError(f"{where}: scale must be positive")
        if not (np.isfinite(self.smoothing) and self.smoothing >= 0):
            raise LpvffError(f"{where}: smoothing must be a non-negative number")
        for key, allowed in (("where", WHERE), ("over", OVER), ("role", ROLES)):
            if getattr(self, key) not in allowed:
                raise LpvffError(f"{where}: '{key}' must be one of {', '.join(allowed)}, "
                                 f"got {getattr(self, key)!r}")
        if self.where == "force" and self.regressor not in FORCE_PLACED:
            raise LpvffError(f"{where}: \"where\": \"force\" takes the regressors "
                             f"{', '.join(FORCE_PLACED)}, not {self.regressor!r}")
        if self.over == "y" and self.where != "force":
            raise LpvffError(f"{where}: \"over\": \"y\" needs \"where\": \"force\"")
        if self.where == "w" and self.regressor in FORCES and self.kernel != "constant":
            raise LpvffError(f"{where}: a rho-dependent kernel on '{self.regressor}' in w would multiply its "
                             "n-fold integral, not the force; declare it with \"where\": \"force\"")
        if self.regressor == "sinusoid":
            if self.frequency is None or not (np.isfinite(self.frequency) and self.frequency > 0):
                raise LpvffError(f"{where}: the sinusoid regressor needs a positive 'frequency' [Hz]")
            if self.role != "nuisance":
                raise LpvffError(f"{where}: a sinusoid in time is no feedforward; declare it "
                                 "\"role\": \"nuisance\"")

    @property
    def kernels(self) -> tuple[str, ...]:
        """The kernel's parts: one name, or the names of a sum."""
        return self.kernel if isinstance(self.kernel, tuple) else (self.kernel,)

    @property
    def trig_order(self) -> int:
        """The trig kernel's order (``"order"``; default 2)."""
        return 2 if self.kernel_order is None else int(self.kernel_order)

    @property
    def columns(self) -> tuple[str, ...]:
        """The parameters this term carries (estimator blocks): one, or sin/cos, or one per degree."""
        if self.regressor in ("cogging", "sinusoid"):
            return (f"{self.name}_sin", f"{self.name}_cos")
        if self.regressor == "legendre":
            return tuple(f"{self.name}_p{k}" for k in range(1, int(self.degree) + 1))
        return (self.name,)

    @property
    def order(self) -> int | None:
        """Derivative order of a derivative regressor, None for a force (or a force-placed term)."""
        return None if self.where == "force" else DERIVATIVES.get(self.regressor)

    @property
    def nuisance(self) -> bool:
        return self.role == "nuisance"

    def to_dict(self) -> dict:
        d = {"name": self.name, "regressor": self.regressor,
             "kernel": list(self.kernel) if isinstance(self.kernel, tuple) else self.kernel}
        if "trig" in self.kernels:
            d["order"] = self.trig_order
            if self.trig_prior is not None:
                d["trig_prior"] = self.trig_prior
        if self.regressor == "cogging":
            d["period"] = float(self.period)
        if self.regressor == "coulomb" and self.smoothing > 0:
            d["smoothing"] = float(self.smoothing)
        if self.regressor == "legendre" or self.kernel == "polynomial":
            d.update(degree=int(self.degree), center=float(self.center), scale=float(self.scale))
        if self.where != "w":
            d["where"] = self.where
        if self.over != "rho":
            d["over"] = self.over
        if self.role != "feedforward":
            d["role"] = self.role
        if self.frequency is not None:
            d["frequency"] = float(self.frequency)
        return d

    @classmethod
    def from_dict(cls, d, where: str = "term") -> "Term":
        if not isinstance(d, Mapping):
            raise LpvffError(f"{where}: expected an object with 'name', 'regressor' and 'kernel'")
        unknown = set(d) - TERM_KEYS
        if unknown:
            raise LpvffError(f"{where}: unknown key(s) {', '.join(sorted(map(str, unknown)))}")
        for key in ("name", "regressor"):
            if key not in d:
                raise LpvffError(f"{where}: missing '{key}'")
            if not isinstance(d[key], str):
                raise LpvffError(f"{where}.{key}: expected a string")
        kw = {"name": d["name"], "regressor": d["regressor"], "kernel": d.get("kernel", "constant")}
        if isinstance(kw["kernel"], list):
            if not all(isinstance(k, str) for k in kw["kernel"]):
                raise LpvffError(f"{where}.kernel: a sum of kernels is a list of kernel names (strings)")
            kw["kernel"] = tuple(kw["kernel"])
        elif not isinstance(kw["kernel"], str):
            raise LpvffError(f"{where}.kernel: expected a kernel name or a list of them")
        if "order" in d:
            v = d["order"]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise LpvffError(f"{where}.order: expected an integer, got {v!r}")
            kw["kernel_order"] = v
        if "trig_prior" in d:
            kw["trig_prior"] = d["trig_prior"]
        for key in ("where", "over", "role"):
            if key in d:
                if not isinstance(d[key], str):
                    raise LpvffError(f"{where}.{key}: expected a string")
                kw[key] = d[key]
        for key in ("period", "smoothing", "center", "scale", "degree", "frequency"):
            if key in d:
                v = d[key]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                    raise LpvffError(f"{where}.{key}: expected a finite number, got {v!r}")
                kw[key] = int(v) if key == "degree" else float(v)
        return cls(**kw)


@dataclass(frozen=True)
class ModelSpec:
    """The declared structure of the feedforward: terms, how often u is integrated, a delay."""

    terms: tuple[Term, ...]
    integrations: int = 2
    delay: float = 0.0
    noise: str | None = None     # "w", "increments" or None (increments when a friction term is declared)

    def __post_init__(self):
        if self.noise not in (None, *NOISE_MODELS):
            raise LpvffError(f"noise must be one of {NOISE_MODELS}, got {self.noise!r}")
        if not self.terms:
            raise LpvffError("a model needs at least one term")
        if self.integrations not in (1, 2):
            raise LpvffError(f"integrations must be 1 or 2, got {self.integrations!r}")
        names = [c for t in self.terms for c in t.columns]
        if len(set(names)) != len(names) or len({t.name for t in self.terms}) != len(self.terms):
            raise LpvffError(f"term names must be unique, got {[t.name for t in self.terms]}")
        if not np.isfinite(self.delay) or abs(self.delay) > 1.0:
            raise LpvffError(f"delay must be a number of seconds within +-1 s, got {self.delay}")

    @classmethod
    def paper(cls) -> "ModelSpec":
        """Eq. (23a): constant velocity and acceleration parameters, theta_snap(rho) with an SE kernel."""
        return cls((Term("velocity", "integral"), Term("acceleration", "position"),
                    Term("snap", "acceleration", "se")))

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(c for t in self.terms for c in t.columns)

    @property
    def noise_model(self) -> str:
        """Where the equation error is white: on ``w`` (the paper) or on its n-th increment (the force).

        Declared by ``noise``; by default ``"increments"`` when the model has a friction term (a stick
        phase, where friction is set by the loop, would leave a ramp in w for the rest of the record),
        else ``"w"``.
        """
        if self.noise is not None:
            return self.noise
        return "increments" if any(t.regressor in FRICTION for t in self.terms) else "w"

    def term(self, name: str) -> Term:
        for t in self.terms:
            if t.name == name:
                return t
        raise LpvffError(f"the model has no term {name!r} (terms: {', '.join(t.name for t in self.terms)})")

    def with_terms(self, *terms: Term) -> "ModelSpec":
        return ModelSpec(self.terms + tuple(terms), self.integrations, self.delay, self.noise)

    def to_dict(self) -> dict:
        d = {"terms": [t.to_dict() for t in self.terms], "integrations": int(self.integrations)}
        if self.delay:
            d["delay"] = float(self.delay)
        if self.noise is not None:
            d["noise"] = self.noise
        return d

    @classmethod
    def from_dict(cls, d, where: str = "model spec") -> "ModelSpec":
        if not isinstance(d, Mapping):
            raise LpvffError(f"{where}: expected a JSON object with a 'terms' list")
        unknown = set(d) - {"terms", "integrations", "delay", "noise"}
        if unknown:
            raise LpvffError(f"{where}: unknown key(s) {', '.join(sorted(map(str, unknown)))}")
        terms = d.get("terms")
        if not isinstance(terms, list) or not terms:
            raise LpvffError(f"{where}: 'terms' must be a non-empty list")
        if len(terms) > 64:
            raise LpvffError(f"{where}: {len(terms)} terms is more than a model may have (64)")
        n = d.get("integrations", 2)
        if isinstance(n, bool) or n not in (1, 2):
            raise LpvffError(f"{where}: 'integrations' must be 1 or 2, got {n!r}")
        delay = d.get("delay", 0.0)
        if isinstance(delay, bool) or not isinstance(delay, (int, float)):
            raise LpvffError(f"{where}: 'delay' must be a number of seconds")
        noise = d.get("noise")
        if noise is not None and noise not in NOISE_MODELS:
            raise LpvffError(f"{where}: 'noise' must be one of {', '.join(NOISE_MODELS)}, got {noise!r}")
        return cls(tuple(Term.from_dict(t, f"{where}: terms[{i}]") for i, t in enumerate(terms)), int(n),
                   float(delay), noise)

    @classmethod
    def load(cls, path) -> "ModelSpec":
        """A spec file (JSON); a model file is accepted too (its spec is used)."""
        d = _read_json(path, "model spec")
        if isinstance(d, Mapping) and "model" in d and "terms" not in d:
            d = d["model"].get("spec") if isinstance(d["model"], Mapping) else None
        try:
            return cls.from_dict(d, str(path))
        except LpvffError as exc:
            text = str(exc)
            if text.startswith(str(path)):
                raise
            raise LpvffError(f"{path}: {text}") from None
        except (TypeError, ValueError) as exc:
            raise LpvffError(f"{path}: not a valid model spec ({exc})") from None


def _read_json(path, what: str):
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise LpvffError(f"{path}: no such {what} file")
    size = os.path.getsize(path)
    if size > MAX_MODEL_BYTES:
        raise LpvffError(f"{path}: {size / 1e6:.0f} MB is larger than a {what} file may be")

    def reject(token):
        raise LpvffError(f"{path}: the {what} holds {token}, which is not a number")

    try:
        with open(path, encoding="utf-8-sig") as f:
            return json.load(f, parse_constant=reject)
    except UnicodeDecodeError:
        raise LpvffError(f"{path}: not a text (JSON) file") from None
    except json.JSONDecodeError as exc:
        raise LpvffError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None


# --------------------------------------------------------------- forcing functions
#: Fraction of the peak speed below which a velocity counts as rest in the sign-type regressors
#: (``coulomb`` without smoothing, ``coulomb_positive``, ``viscous_positive``).  At 1e-3 the EMPS
#: estimation record loses 0.07 points of its relative error to samples that move slowly (0.1-0.2 mm/s)
#: and are treated as at rest.
REST_SPEED = 1e-4


def force_columns(term: Term, x, v, t=None) -> list[np.ndarray]:
    """The force(s) a forcing term applies, as functions of position ``x`` and velocity ``v`` (and time
    ``t`` for ``sinusoid``); for a force-placed term its ``g`` (``offset`` 1, ``coulomb``, ``velocity``)."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    reg = term.regressor
    if reg in ("coulomb_positive", "viscous_positive") or (reg == "coulomb" and not term.smoothing > 0):
        # a velocity below REST_SPEED of the largest counts as rest: the sign of a measured (noisy) zero
        # is noise
        vmax = float(np.max(np.abs(v))) if v.size else 0.0
        v = np.where(np.abs(v) > REST_SPEED * vmax, v, 0.0)
    if term.where == "force" and reg == "velocity":
        return [v]
    if reg == "sinusoid":
        if t is None:
            raise LpvffError(f"term '{term.name}': the sinusoid regressor needs the time")
        arg = 2 * np.pi * term.frequency * np.asarray(t, dtype=float)
        return [np.sin(arg), np.cos(arg)]
    if reg == "coulomb":
        return [np.tanh(v / term.smoothing) if term.smoothing > 0 else np.sign(v)]
    if reg == "offset":
        return [np.ones_like(x)]
    if reg == "cogging":
        arg = 2 * np.pi * x / term.period
        return [np.sin(arg), np.cos(arg)]
    if reg == "viscous_positive":
        return [v * (v > 0)]
    if reg == "coulomb_positive":
        return [(v > 0).astype(float)]
    if reg == "legendre":
        p = (x - term.center) / term.scale
        eye = np.eye(int(term.degree) + 1)
        return [np.polynomial.legendre.legval(p, eye[k]) for k in range(1, int(term.degree) + 1)]
    raise LpvffError(f"{reg!r} is not a forcing regressor")


def nfold_integral(t, f, n: int, steps=None) -> np.ndarray:
    """``n``-fold integral of ``f`` from zero (n = 1 or 2); ``steps`` as in :func:`lpvff.signals.double_integral`."""
    if n == 2:
        return signals.double_integral(t, f, steps)
    if n == 1:
        return signals.single_integral(t, f, steps)
    raise LpvffError(f"integrations must be 1 or 2, got {n}")


def force_integral(t, u, n: int, held: bool = False) -> np.ndarray:
    """``w``: the ``n``-fold integral of a measured force ``u`` (one experiment); with ``held``, each step
    of it (:func:`lpvff.signals.held_steps`) held until the sample at which it is recorded. A regressor
    computed from the position (a friction column's sign) switches somewhere inside an interval and is
    integrated by :func:`nfold_integral` alone."""
    return nfold_integral(t, u, n, signals.held_steps(u) if held else None)


def regressors(spec: ModelSpec, t, x, *, smooth: np.ndarray | None = None, origin: float | None = None) -> dict:
    """The w-domain regressors ``psi_i x`` of every parameter of ``spec`` on one experiment.

    ``x`` is the position (measured ``y`` for identification); derivative regressors use
    ``smooth`` (a low-passed ``x``, default ``x``) for the acceleration, as the paper's Remark 7
    filters before it differentiates; forcing regressors take their position and velocity from
    ``smooth`` (the sign of a noisy velocity is noise) and are integrated ``n`` times.  Positions
    are measured from ``origin`` (default: the first sample of ``x``).
    """
    t = np.asarray(t, dtype=float)
    x = signals.advance(t, x, spec.delay)
    xs = x if smooth is None else signals.advance(t, smooth, spec.delay)
    x0 = float(x[0]) if origin is None else float(origin)
    dev = x - x0
    devs = xs - x0
    out = {}
    v = None
    for term in spec.terms:
        if term.order == -1:
            out[term.name] = signals.integral(t, dev)
        elif term.order == 0:
            out[term.name] = dev
        elif term.order == 1:
            out[term.name] = signals.derivative(t, devs, 1)
        elif term.order == 2:
            out[term.name] = signals.second_derivative(t, devs)
        else:
            if v is None:
                v = signals.derivative(t, xs, 1)
            for col, f in zip(term.columns, force_columns(term, xs, v, t)):
                out[col] = nfold_integral(t, f, spec.integrations)
    return out


def force_sources(spec: ModelSpec, t, x, rho, *, smooth: np.ndarray | None = None) -> dict:
    """What a force-placed term with a rho-dependent parameter integrates: ``{column: (points, g)}``.

    Its w column is ``I^n [theta(points) g]`` (``points`` the scheduling variable ``rho``, or the
    position ``x`` itself for ``"over": "y"``), linear in the weights of a basis expansion of theta:
    each basis function times ``g`` is integrated (:func:`nfold_integral`) like the force itself.
    Constant force-placed terms need no source: :func:`regressors` gives their column.
    """
    t = np.asarray(t, dtype=float)
    xs = signals.advance(t, x if smooth is None else smooth, spec.delay)
    v = None
    out = {}
    for term in spec.terms:
        if term.where != "force" or term.kernel == "constant":
            continue
        if v is None:
            v = signals.derivative(t, xs, 1)
        (g,) = force_columns(term, xs, v, t)
        out[term.name] = (xs.copy() if term.over == "y" else np.asarray(rho, dtype=float), g)
    return out


# ------------------------------------------------------------------ references
@dataclass(frozen=True)
class Reference:
    """A reference for the feedforward: ``t``, ``r`` and its derivatives, ``rho`` and its derivatives.

    ``R`` is (5, N): r, r', r'', r''', r''''.  ``P`` is (3, N) or (3, N, d): rho, rho', rho''.
    :meth:`from_samples` differentiates a sampled reference (central differences).
    """

    t: np.ndarray
    R: np.ndarray
    P: np.ndarray

    @classmethod
    def from_samples(cls, t, r, rho=None) -> "Reference":
        t = np.asarray(t, dtype=float)
        r = np.asarray(r, dtype=float)
        if t.ndim != 1 or r.shape != t.shape or t.size < 5:
            raise LpvffError("a reference needs t and r of equal length, at least 5 samples")
        R = [r]
        for _ in range(4):
            R.append(signals.derivative(t, R[-1], 1))
        R = np.array(R)
        if rho is None:
            P = R[:3].copy()
        else:
            rho = np.asarray(rho, dtype=float)
            if rho.shape[0] != t.size:
                raise LpvffError(f"rho has {rho.shape[0]} samples, the reference {t.size}")
            d1 = signals.derivative(t, rho, 1)
            d2 = signals.derivative(t, d1, 1)
            P = np.array([rho, d1, d2])
        return cls(t, R, P)

    @property
    def rho(self):
        return self.P[0]

    def shifted(self, delay: float) -> "Reference":
        """The reference ``delay`` seconds ahead (:func:`lpvff.signals.advance`; the edges are held)."""
        if not delay:
            return self
        R = np.array([signals.advance(self.t, x, delay) for x in self.R])
        P = np.array([signals.advance(self.t, p, delay) for p in self.P])
        return Reference(self.t, R, P)


VARIANTS = ("dynamic", "static", "lti")


def _term_derivatives(term: Term, spec: ModelSpec, ref: Reference, cache: dict) -> list[list[np.ndarray]]:
    """``[s, s', ..., s^(n)]`` for each column of ``term`` on the reference."""
    n = spec.integrations
    R = ref.R
    m = term.order
    if m is not None:
        rows = []
        for k in range(n + 1):
            j = m + k
            if j == -1:
                rows.append(signals.integral(ref.t, R[0] - R[0][0]))
            elif j == 0:
                rows.append(R[0] - R[0][0])
            else:
                rows.append(R[j])
        return [rows]
    if "v" not in cache:
        cache["v"] = R[1]
    out = []
    for f in force_columns(term, R[0], cache["v"]):
        seq = [f]
        for _ in range(n):
            seq.append(signals.integral(ref.t, seq[-1]) if ref.t.size > 1 else seq[-1] * 0)
        out.append(seq[::-1])               # s = I^n f, ..., s^(n) = f
    return out


# --------------------------------------------------------------- the model
@dataclass(frozen=True)
class FeedforwardModel:
    """An identified feedforward: a spec, a parameter function per column, the rho range it was fitted on.

    ``u_ff = d^n/dt^n sum_i theta_i(rho) psi_i r`` exactly (module docstring).  ``force`` gives the
    force of every term on a :class:`Reference`; ``for_simulation`` an object with ``force(R, P)``
    for :func:`lpvff.systems.simulation.simulate`; ``to_dict``/:func:`load_model` the model file.
    """

    spec: ModelSpec
    parameters: Mapping[str, ParameterFunction]
    rho_range: tuple
    extra: Mapping = field(default_factory=dict, compare=False)
    position_range: tuple | None = None     # range of y the "over": "y" terms were fitted on

    def __post_init__(self):
        missing = [c for c in self.spec.columns if c not in self.parameters]
        if missing:
            raise LpvffError(f"the model has no parameters for {', '.join(missing)}")
        dims = {self.parameters[c].dim for t in self.spec.terms if t.over != "y" for c in t.columns}
        if len(dims) > 1:
            raise LpvffError("the parameters depend on different numbers of scheduling variables")
        for t in self.spec.terms:
            if t.kernel == "constant" and not all(self.parameters[c].is_constant for c in t.columns):
                raise LpvffError(f"term '{t.name}' is declared constant but its parameter varies with rho")

    @property
    def dim(self) -> int:
        over_rho = [c for t in self.spec.terms if t.over != "y" for c in t.columns]
        return self.parameters[over_rho[0]].dim if over_rho else 1

    def theta(self, name: str, rho, derivative=0) -> np.ndarray:
        if name not in self.parameters:
            raise LpvffError(f"the model has no parameter {name!r} (parameters: {', '.join(self.parameters)})")
        return self.parameters[name](rho, derivative)

    def within_range(self, rho, tolerance: float = 0.0) -> bool:
        """Whether ``rho`` stays inside the fitted range, widened by ``tolerance`` times its span."""
        lo, hi = (np.asarray(b, dtype=float) for b in zip(*self.rho_range)) if self.dim > 1 else self.rho_range
        rho = np.asarray(rho, dtype=float)
        rmin = rho.min(axis=0)
        rmax = rho.max(axis=0)
        span = np.asarray(hi) - np.asarray(lo)
        return bool(np.all(rmin >= np.asarray(lo) - tolerance * span) and np.all(rmax <= np.asarray(hi) + tolerance * span))

    def outside_range(self, rho) -> str | None:
        """A sentence naming where ``rho`` leaves the fitted range, or None."""
        if self.within_range(rho, 1e-9):
            return None
        rho = np.asarray(rho, dtype=float)
        if self.dim == 1:
            return (f"the reference's rho spans {rho.min():.6g} .. {rho.max():.6g}, outside the model's "
                    f"range {self.rho_range[0]:.6g} .. {self.rho_range[1]:.6g}")
        parts = [f"rho_{i + 1} {rho[:, i].min():.4g} .. {rho[:, i].max():.4g} (model {lo:.4g} .. {hi:.4g})"
                 for i, (lo, hi) in enumerate(self.rho_range)]
        return "the reference leaves the model's rho range: " + "; ".join(parts)

    def force(self, ref: Reference, variant: str = "dynamic", rho_bar=None) -> dict:
        """Force of every term on ``ref`` (dict term name -> array) and their sum ``"u_ff"``."""
        if variant not in VARIANTS:
            raise LpvffError(f"variant must be one of {VARIANTS}, got {variant!r}")
        ref = ref.shifted(self.spec.delay)
        n = self.spec.integrations
        rho, drho, ddrho = ref.P
        out, cache = {}, {}
        total = np.zeros(ref.t.size)
        for term in self.spec.terms:
            if term.nuisance:
                continue
            if term.where == "force":
                # the parameter acts on the force itself: theta(rho(r)) g(r), exact, no chain rule
                pf = self.parameters[term.name]
                at = ref.R[0] if term.over == "y" else rho
                if variant == "lti" and term.over != "y":
                    pf = pf.frozen(rho_bar if rho_bar is not None
                                   else np.mean(np.asarray(self.rho_range, float), axis=-1))
                (g,) = force_columns(term, ref.R[0], ref.R[1])
                out[term.name] = pf(at) * g
                total = total + out[term.name]
                continue
            u = np.zeros(ref.t.size)
            for col, seq in zip(term.columns, _term_derivatives(term, self.spec, ref, cache)):
                pf = self.parameters[col]
                if variant == "lti":
                    bar = rho_bar if rho_bar is not None else np.mean(np.asarray(self.rho_range, float), axis=-1)
                    pf = pf.frozen(bar)
                if variant != "dynamic" or pf.is_constant:
                    u = u + pf(rho) * seq[n]
                    continue
                th = pf.time_derivatives(rho, drho, ddrho)
                for j in range(n + 1):
                    u = u + comb(n, j) * th[j] * seq[n - j]
            out[term.name] = u
            total = total + u
        out["u_ff"] = total
        return out

    def for_simulation(self, variant: str = "dynamic", rho_bar=None, name: str = "",
                       origin: float | None = None) -> "SampledFeedforward":
        """``force(R, P)`` at any instants (the simulator's interface); ``origin`` is where a rho-dependent
        ``position`` term measures the reference from."""
        return SampledFeedforward(self, variant, rho_bar, name or variant, origin)

    # ---------------------------------------------------------------- files
    def to_dict(self) -> dict:
        rr = self.rho_range
        out = {"format": MODEL_FORMAT, "version": MODEL_VERSION, "spec": self.spec.to_dict(),
               "rho_range": [list(map(float, r)) for r in rr] if self.dim > 1 else [float(rr[0]), float(rr[1])],
               "parameters": {k: p.to_dict() for k, p in self.parameters.items()}}
        if self.position_range is not None:
            out["position_range"] = [float(self.position_range[0]), float(self.position_range[1])]
        return out

    @classmethod
    def from_dict(cls, d, where: str = "model") -> "FeedforwardModel":
        if not isinstance(d, Mapping):
            raise LpvffError(f"{where}: expected an object")
        if d.get("format") != MODEL_FORMAT:
            raise LpvffError(f"{where}: not an lpvff model (format {d.get('format')!r})")
        if d.get("version") != MODEL_VERSION:
            raise LpvffError(f"{where}: model version {d.get('version')!r} is not supported (this is {MODEL_VERSION})")
        spec = ModelSpec.from_dict(d.get("spec"), f"{where}.spec")
        rr = d.get("rho_range")
        try:
            arr = np.asarray(rr, dtype=float)
        except (TypeError, ValueError):
            raise LpvffError(f"{where}.rho_range: expected [low, high] or one such pair per dimension") from None
        if arr.shape == (2,):
            dim, rho_range = 1, (float(arr[0]), float(arr[1]))
        elif arr.ndim == 2 and arr.shape[1] == 2 and 1 <= arr.shape[0] <= 6:
            dim, rho_range = arr.shape[0], tuple((float(a), float(b)) for a, b in arr)
        else:
            raise LpvffError(f"{where}.rho_range: expected [low, high] or one such pair per dimension")
        if not np.all(np.isfinite(arr)) or not np.all(arr[..., 1] >= arr[..., 0]):
            raise LpvffError(f"{where}.rho_range: must be finite with low <= high")
        params = d.get("parameters")
        if not isinstance(params, Mapping):
            raise LpvffError(f"{where}.parameters: expected an object, one entry per parameter")
        unknown = set(params) - set(spec.columns)
        if unknown:
            raise LpvffError(f"{where}.parameters: {', '.join(sorted(unknown))} belong to no term of the spec")
        over_y = {c for t in spec.terms if t.over == "y" for c in t.columns}
        pfs = {c: functions.from_dict(params[c], f"{where}.parameters.{c}", 1 if c in over_y else dim)
               if c in params else None for c in spec.columns}
        missing = [c for c, p in pfs.items() if p is None]
        if missing:
            raise LpvffError(f"{where}.parameters: missing {', '.join(missing)}")
        pr = d.get("position_range")
        if pr is not None:
            try:
                pr = tuple(float(v) for v in pr)
            except (TypeError, ValueError):
                pr = ()
            if len(pr) != 2 or not (np.all(np.isfinite(pr)) and pr[1] >= pr[0]):
                raise LpvffError(f"{where}.position_range: expected [low, high] of the position")
        if over_y and pr is None and not all(pfs[c].is_constant for c in over_y):
            raise LpvffError(f"{where}.position_range: a term over y needs [low, high] of the position")
        return cls(spec, pfs, rho_range, position_range=pr)

    # ---------------------------------------------------------------- tables
    def export_table(self, points: int | None = None) -> tuple[list[str], np.ndarray, float]:
        """Lookup table for a drive: columns, rows, and the largest relative error of linear interpolation.

        One dimension: ``rho`` then ``<name>, <name>_d1, <name>_d2`` per parameter on ``points``
        (default 201) equally spaced rho.  Several: a tensor grid (default 51 per dimension) with
        ``rho_1, ...`` and the partial derivatives ``<name>_d1_rho_i``.  The error is measured midway
        between grid points (cell centres), relative to the parameter's largest magnitude.
        """
        d = self.dim
        points = int(points if points is not None else (201 if d == 1 else 51))
        if points < 2:
            raise LpvffError("a table needs at least 2 points")
        if points ** d > 5_000_000:
            raise LpvffError(f"{points}^{d} rows is too large a table")
        over_y = {c for t in self.spec.terms if t.over == "y" for c in t.columns
                  if not (self.position_range is None and self.parameters[c].is_constant)}
        rows = points if d == 1 else points ** d
        if d == 1:
            lo, hi = self.rho_range
            grid = np.linspace(lo, hi, points)
            cols, data = ["rho"], [grid]
            err = 0.0
            mid = (grid[1:] + grid[:-1]) / 2
            if over_y:
                cols, data, err = _export_over_y(self, points, rows, over_y, cols, data)
            for name, pf in self.parameters.items():
                if name in over_y:
                    continue
                vals = [pf(grid, k) for k in range(3)]
                cols += [name, f"{name}_d1", f"{name}_d2"]
                data += vals
                exact = pf(mid, 0)
                interp = (vals[0][1:] + vals[0][:-1]) / 2
                scale = max(float(np.max(np.abs(vals[0]))), 1e-300)
                err = max(err, float(np.max(np.abs(interp - exact))) / scale)
            return cols, np.column_stack(data), err
        axes = [np.linspace(lo, hi, points) for lo, hi in self.rho_range]
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
        cols = [f"rho_{i + 1}" for i in range(d)]
        data = [mesh[:, i] for i in range(d)]
        mids = [(a[1:] + a[:-1]) / 2 for a in axes]
        mmesh = np.stack(np.meshgrid(*mids, indexing="ij"), axis=-1).reshape(-1, d)
        err = 0.0
        if over_y:
            cols, data, err = _export_over_y(self, points, rows, over_y, cols, data)
        for name, pf in self.parameters.items():
            if name in over_y:
                continue
            value, grad, hess = pf.jet(mesh)
            cols.append(name)
            data.append(value)
            for i in range(d):
                cols.append(f"{name}_d1_rho_{i + 1}")
                data.append(grad[:, i])
            for i in range(d):
                for j in range(i, d):
                    cols.append(f"{name}_d2_rho_{i + 1}_rho_{j + 1}")
                    data.append(hess[:, i, j])
            # multilinear interpolation at the cell centres = mean of the 2^d corners
            V = value.reshape([points] * d)
            corners = V
            for ax in range(d):
                corners = (np.take(corners, range(points - 1), axis=ax) + np.take(corners, range(1, points), axis=ax)) / 2
            exact = pf.derivative(mmesh, (0,) * d)
            scale = max(float(np.max(np.abs(value))), 1e-300)
            err = max(err, float(np.max(np.abs(corners.reshape(-1) - exact))) / scale)
        return cols, np.column_stack(data), err


def _export_over_y(self, points, rows, names, cols, data):
    """Columns ``y`` and ``<name>, <name>_d1, <name>_d2`` of the terms over the position: ``points``
    equally spaced positions over :attr:`FeedforwardModel.position_range`, repeated to ``rows``."""
    lo, hi = self.position_range
    grid = np.linspace(lo, hi, points)
    mid = (grid[1:] + grid[:-1]) / 2
    reps = rows // points
    cols, data, err = cols + ["y"], data + [np.tile(grid, reps)], 0.0
    for name in sorted(names):
        pf = self.parameters[name]
        vals = [pf(grid, k) for k in range(3)]
        cols += [name, f"{name}_d1", f"{name}_d2"]
        data += [np.tile(v, reps) for v in vals]
        scale = max(float(np.max(np.abs(vals[0]))), 1e-300)
        err = max(err, float(np.max(np.abs((vals[0][1:] + vals[0][:-1]) / 2 - pf(mid, 0)))) / scale)
    return cols, data, err




@dataclass(frozen=True)
class SampledFeedforward:
    """A model's feedforward as the simulator asks for it: ``force(R, P)`` at any instants.

    ``R`` (5, n) holds r..r'''' and ``P`` (3, n) rho, rho', rho'' at the same instants.  Terms whose
    force needs integrals of the reference (a rho-dependent parameter on ``integral`` or on a
    forcing regressor) cannot be evaluated pointwise and are refused.
    """

    model: FeedforwardModel
    variant: str = "dynamic"
    rho_bar: object = None
    name: str = ""
    origin: float | None = None    # where 'position' is measured from (None: refuse a rho-dependent one)

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise LpvffError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        for term in self.model.spec.terms:
            if term.where == "force" or term.nuisance:
                continue
            varying = not all(self.model.parameters[c].is_constant for c in term.columns)
            if varying and self.variant == "dynamic" and (term.order is None or term.order < 1) \
                    and not (term.order == 0 and self.origin is not None):
                raise LpvffError(f"term '{term.name}': a rho-dependent parameter on '{term.regressor}' needs "
                                 "the reference's integral or start; apply the model to a sampled reference")

    def force(self, R, P) -> np.ndarray:
        """The feedforward at the instants of ``R`` and ``P``; a model's ``delay`` advances them by a
        Taylor shift of the derivatives given (exact for a reference piecewise quartic between breaks)."""
        R = np.asarray(R, dtype=float)
        P = np.asarray(P, dtype=float)
        model, n = self.model, self.model.spec.integrations
        if model.spec.delay:
            R, P = _taylor_shift(R, model.spec.delay), _taylor_shift(P, model.spec.delay)
        rho, drho, ddrho = P
        u = np.zeros(R.shape[1])
        for term in model.spec.terms:
            if term.nuisance:
                continue
            if term.where == "force":
                pf = model.parameters[term.name]
                if self.variant == "lti" and term.over != "y":
                    pf = pf.frozen(self.rho_bar if self.rho_bar is not None
                                   else np.mean(np.asarray(model.rho_range, float), axis=-1))
                u = u + pf(R[0] if term.over == "y" else rho) * force_columns(term, R[0], R[1])[0]
                continue
            m = term.order
            for k, col in enumerate(term.columns):
                pf = model.parameters[col]
                if self.variant == "lti":
                    bar = self.rho_bar if self.rho_bar is not None else np.mean(np.asarray(model.rho_range, float), axis=-1)
                    pf = pf.frozen(bar)
                if m is None:
                    s_n = force_columns(term, R[0], R[1])[k]
                else:
                    s_n = R[m + n]
                if self.variant != "dynamic" or pf.is_constant:
                    u = u + pf(rho) * s_n
                    continue
                th = pf.time_derivatives(rho, drho, ddrho)
                for j in range(n + 1):
                    k_ = m + n - j
                    u = u + comb(n, j) * th[j] * (R[0] - self.origin if k_ == 0 else R[k_])
        return u

    def dynamic_part(self, R, P) -> np.ndarray:
        """``u_dyn`` (eq. 24): what the chain and product rules add to the static feedforward."""
        static = SampledFeedforward(self.model, "static", self.rho_bar, self.name, self.origin)
        return self.force(R, P) - static.force(R, P)


def _taylor_shift(D, delay: float) -> np.ndarray:
    """Rows ``x, x', x'', ...`` at ``t + delay`` from the rows at ``t`` (Taylor series in the rows given):
    the delay of exact derivatives at arbitrary instants (why it is not :func:`lpvff.signals.advance`:
    see there)."""
    out = np.zeros_like(D)
    for k in range(D.shape[0]):
        for j in range(k, D.shape[0]):
            out[k] = out[k] + D[j] * delay ** (j - k) / factorial(j - k)
    return out


def load_model(path) -> FeedforwardModel:
    """Read a model file (the JSON of ``identify --json`` or ``diagnose --json``); one-line errors."""
    d = _read_json(path, "model")
    if not isinstance(d, Mapping) or "model" not in d:
        raise LpvffError(f"{path}: not a model file (no 'model' key; write one with identify --json)")
    where = f"{os.fspath(path)}: model"
    try:
        return FeedforwardModel.from_dict(d["model"], where)
    except LpvffError as exc:
        text = str(exc)
        raise LpvffError(text if text.startswith(os.fspath(path)) else f"{where}: {text}") from None
