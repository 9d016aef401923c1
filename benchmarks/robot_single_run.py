"""Chapter 7's extrapolation test with the sum kernel: fitted on one robot run, applied to others.

For each single run X of A, B, C the script fits, exactly as chapter 7 (book/07_robot.ipynb) sets
them up -- the same model spec of eq-07-w, the same data files (motion interval of axis 1 with 0.1 s
on either side, rho = (q2, q2 + q3)), the fault screen, ``method="raw"``, increments noise model --

* ``J0 + se``: a constant inertia plus a squared exponential in rho (chapter 7's ``SPEC_LPV``),
* ``trig, order 1``: the Fourier kernel of order 1 (``SPEC_TRIG[1]``),
* ``trig(1) + se``: the sum kernel (``SPEC_SUM``, ``n_restarts=0`` as in the chapter),
* the seven-function least squares of M11 (the chapter's ``fit_physics``),

and applies each to the other two runs: the feedforward of their reference r, the relative RMS
torque error during the motion of axis 1 after the zero-phase 4th-order 10 Hz low-pass
(chapter 7's ``rel_errors``).  The same for the split estimation on A + C, prediction of B.

The single-run sum fit is slow from the package's default start: its se part tunes to length
scales near the lower bound, the reduced-rank basis grows to its cap (about 4100 functions, more
than the fitted samples) and every likelihood evaluation costs some 200 times more.  The script
fits the sum three ways: from the default start as the chapter does (``"default"``), from a warm
start assembled from the trig-only and J0 + se fits of the same data (``"warm"``), and with the se
length scales bounded below by :data:`ELL_MIN` (``"bounded"``).  Every number, each fit's wall and
CPU time, its number of likelihood evaluations and basis sizes, and its log evidence go to
``book/data/07_single_run.json`` (rewritten after every fit, so a partial run leaves its numbers).

    python benchmarks/robot_single_run.py [--output FILE] [--skip-default] [--skip-warm]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time

import numpy as np
from scipy import signal

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import lpvff  # noqa: E402
from lpvff import signals  # noqa: E402
from lpvff.data import robot as rb  # noqa: E402
from lpvff.data.datasets import robot_paths  # noqa: E402
from lpvff.data.faults import screen  # noqa: E402
from lpvff.data.io import load_record, save_record  # noqa: E402
from lpvff.gp.estimator import KernelEstimator  # noqa: E402
from lpvff.gp.kernels import (ConstantKernel, SquaredExponential,  # noqa: E402
                              SumKernel)
from lpvff.identification import identify as idm  # noqa: E402
from lpvff.model.spec import ModelSpec, Reference  # noqa: E402

OUTPUT = os.path.join(os.path.dirname(HERE), "book", "data", "07_single_run.json")
MARGIN = 0.1                       # s of rest kept either side of the motion of axis 1 (chapter 7)
STICK = 0.02                       # fraction of the peak speed below which the least squares skips
SUM_ORDER = 1


# ------------------------------------------------------------ chapter 7's set-up, rewritten once
def load_runs():
    return {k: rb.load_run(path, name=k) for k, path in robot_paths().items()}


def write_records(runs, keys_list, folder):
    """Chapter 7's data files (``write_runs``, absolute angles rho = (q2, q2 + q3)), read back."""
    recs = {}
    for keys in keys_list:
        path = os.path.join(folder, f"run_{keys}.csv")
        rb.write_contract_csv(path, [runs[k] for k in keys], axis=1, margin=MARGIN)
        rec = load_record(path)
        cols = rec.file_columns()
        cols["rho_2"] = cols["rho_1"] + cols["rho_2"]
        save_record(path, cols)
        recs[keys] = load_record(path)
    return recs


def motion(runs, k):
    """Rows of a single-run file inside the motion interval of axis 1 (the margin removed)."""
    m = rb.motion_interval(runs[k])
    Ts = runs[k].Ts
    k0 = max(m.start - int(round(MARGIN / Ts)), 0)
    return slice(m.start - k0, m.stop - k0)


def _terms(inertia):
    return {"integrations": 1, "noise": "increments",
            "terms": [*inertia,
                      {"name": "viscous", "regressor": "position", "kernel": "constant"},
                      {"name": "coulomb", "regressor": "coulomb", "kernel": "constant"},
                      {"name": "offset", "regressor": "offset", "kernel": "constant"}]}


SPECS = {
    # chapter 7's spec_file("spec_lpv", "se"): J = J0 + g(rho)
    "J0 + se": _terms([{"name": "inertia", "regressor": "velocity", "kernel": "constant"},
                       {"name": "inertia_rho", "regressor": "velocity", "kernel": "se"}]),
    # inertia_spec("spec_trig1", "trig", order=1)
    "trig, order 1": _terms([{"name": "inertia", "regressor": "velocity", "kernel": "trig",
                              "order": 1}]),
    # inertia_spec("spec_trig_se", ["trig", "se"], order=1)
    "trig(1) + se": _terms([{"name": "inertia", "regressor": "velocity", "kernel": ["trig", "se"],
                             "order": SUM_ORDER}]),
}
RESTARTS = {"J0 + se": 2, "trig, order 1": 2, "trig(1) + se": 0}    # the chapter's n_restarts


def identify(rec, label, n_restarts=None, kernels=None):
    """What chapter 7's ``identify(data, spec)`` computes: screen, then the raw-method fit."""
    record, _ = screen(rec, purpose="identify")
    spec = ModelSpec.from_dict(SPECS[label])
    n_restarts = RESTARTS[label] if n_restarts is None else n_restarts
    return idm.identify(record.t, record.u, record.y, record.rho, spec=spec,
                        experiment=record.experiment, method="raw", n_restarts=n_restarts,
                        kernels=kernels)


def rel_error_lp(u, u_hat, sl, Ts):
    """Relative RMS torque error in ``sl`` after the zero-phase 4th-order 10 Hz low-pass on both."""
    b, a = signal.butter(4, 10, fs=1 / Ts)
    e = signal.filtfilt(b, a, u - u_hat)
    return float(np.linalg.norm(e[sl]) / np.linalg.norm(signal.filtfilt(b, a, u)[sl]))


def feedforward(model, rec):
    return model.force(Reference.from_samples(rec.t, rec.r, rec.rho))["u_ff"]


def inertia_features(q2, q3):
    # the seven functions of M11 (chapter 7, found there by sympy)
    return np.column_stack([np.ones_like(q2), np.sin(q2), np.cos(q2 + q3), np.cos(2 * q2),
                            np.cos(2 * (q2 + q3)), np.sin(2 * q2 + q3), np.sin(q3)])


def physics_columns(rec, x):
    """w-domain columns J_k f_k(q2, q3) x', Fv, Fc, F0 per experiment, x = "y" (fit) or "r"."""
    cols = []
    for e in rec.experiments() if rec.experiment is not None else [rec]:
        xe = (e.y if x == "y" else e.r) - (e.y[0] if x == "y" else e.r[0])
        v = np.gradient(xe, e.t, edge_order=2)
        q2, q3 = e.rho[:, 0], e.rho[:, 1] - e.rho[:, 0]          # files hold (q2, q2 + q3)
        stick = np.abs(v) < 1e-3 * np.abs(v).max()
        cols.append(np.column_stack([inertia_features(q2, q3) * v[:, None], xe,
                                     signals.single_integral(e.t, np.where(stick, 0, np.sign(v))),
                                     e.t - e.t[0]]))
    return cols


def fit_physics(rec, Ts):
    """Chapter 7's least squares of the seven-function model on the increments of w (moving)."""
    rows, rhs = [], []
    exps = list(rec.experiments()) if rec.experiment is not None else [rec]
    for e, F in zip(exps, physics_columns(rec, "y")):
        v = np.abs(np.gradient(e.y, e.t))
        moving = (v >= STICK * v.max())[1:]
        rows.append((np.diff(F, axis=0) / Ts)[moving])
        rhs.append((np.diff(signals.single_integral(e.t, e.u)) / Ts)[moving])
    A_, b_ = np.vstack(rows), np.concatenate(rhs)
    s_ = np.sqrt((A_**2).mean(0))
    return np.linalg.lstsq(A_ / s_, b_, rcond=None)[0] / s_


def physics_ff(theta, rec):
    return np.gradient(physics_columns(rec, "r")[0] @ theta, rec.t)


def warm_kernels(trig_fit, se_fit):
    """Start of the sum fit: the trig part as the trig-only fit tuned it, the se part as the J0 + se
    fit tuned its GP (same regressor, same data: the normalised units agree), the friction terms
    as the trig-only fit tuned them.  The bounds stay the package's defaults."""
    kt, ks = trig_fit.estimator.kernels_, se_fit.estimator.kernels_
    out = {c: k for c, k in kt.items() if c != "inertia" and not c.startswith(idm.NUISANCE)}
    se = ks["inertia_rho"]
    out["inertia"] = SumKernel([kt["inertia"], SquaredExponential(
        se.variance, se.length_scales, se.variance_bounds, se.length_scale_bounds)])
    return out


ELL_MIN = 0.25
"""Lower bound [rad] on the se part's length scales in the "bounded" sum fit: M11 holds no structure
finer than order 2 in the angles (cos 2 rho, chapter 7's sympy derivation); an SE of length scale
below 1 / (2 * 2) puts most of its prior power above that order, where the inertia has none."""


def bounded_kernels(rec):
    """The package's default kernels of the sum spec (screened record, as the fit sees it), the se
    part's length scales bounded below by :data:`ELL_MIN` (the start clipped into the bounds)."""
    record, _ = screen(rec, purpose="identify")
    ks = idm.default_kernels(record.rho, ModelSpec.from_dict(SPECS["trig(1) + se"]))
    trig, se = ks["inertia"].parts
    bounds = (ELL_MIN, max(float(np.max(se.length_scale_bounds)), 2 * ELL_MIN))
    ell = np.clip(se.length_scales, *bounds)
    se = SquaredExponential(se.variance, ell, se.variance_bounds, bounds)
    ks["inertia"] = SumKernel([trig, se])
    return {"inertia": ks["inertia"]}


def physics_evidence(rec, Ts):
    """Chapter 7's evidence of the seven functions: the same increments of the screened record,
    a Gaussian prior per coefficient whose variance the marginal likelihood tunes."""
    rs, _ = screen(rec, purpose="identify")
    rows, rhs = [], []
    exps = list(rs.experiments()) if rs.experiment is not None else [rs]
    for e, F in zip(exps, physics_columns(rs, "y")):
        v = np.abs(np.gradient(e.y, e.t))
        moving = (v >= STICK * v.max())[1:]
        rows.append((np.diff(F, axis=0) / Ts)[moving])
        rhs.append((np.diff(signals.single_integral(e.t, e.u)) / Ts)[moving])
    A_, b_ = np.vstack(rows), np.concatenate(rhs)
    cols = {f"c{j}": A_[:, j] for j in range(A_.shape[1])}
    est = KernelEstimator({c: ConstantKernel(1.0, (1e-14, 1e6)) for c in cols}, solver="scalable")
    est.fit(np.zeros(b_.size), cols, b_)
    return est.log_marginal_likelihood_physical()


# ------------------------------------------------------------------------------ measurement
class Counter:
    """Counts the estimator's marginal-likelihood evaluations and the sizes of its bases
    (measurement only: the wrapped method's result is returned unchanged)."""

    def __init__(self):
        self.calls, self.seconds, self.sizes = 0, 0.0, []
        self._lml, self._build = KernelEstimator._lml_weights, KernelEstimator._build_features
        counter = self

        def lml(est, theta, eval_gradient):
            t0 = time.perf_counter()
            try:
                return counter._lml(est, theta, eval_gradient)
            finally:
                counter.calls += 1
                counter.seconds += time.perf_counter() - t0

        def build(est):
            counter._build(est)
            counter.sizes.append(int(est.P_))

        KernelEstimator._lml_weights, KernelEstimator._build_features = lml, build

    def reset(self):
        self.calls, self.seconds, self.sizes = 0, 0.0, []


def timed_fit(counter, rec, label, **kw):
    counter.reset()
    load0 = os.getloadavg()
    w0, c0 = time.perf_counter(), time.process_time()
    ident = identify(rec, label, **kw)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    est = ident.estimator
    return ident, {
        "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
        "load_before": [round(x, 2) for x in load0],
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "log_evidence": float(est.log_marginal_likelihood_physical()),
        "lml_evaluations": counter.calls,
        "mean_evaluation_ms": round(1e3 * counter.seconds / max(counter.calls, 1), 2),
        "basis_sizes": list(counter.sizes),
        "fitted_samples": int(ident.processing.sample_index.size),
        "hyperparameters": {k: float(f"{v:.6g}") for k, v in est.hyperparameters().items()},
    }


def apply(model_ff, recs, runs, targets, Ts):
    return {o: rel_error_lp(recs[o].u, model_ff(recs[o]), motion(runs, o), Ts) for o in targets}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--output", default=OUTPUT)
    ap.add_argument("--skip-default", action="store_true",
                    help="leave out the sum fits from the package's default start (slow)")
    ap.add_argument("--skip-warm", action="store_true",
                    help="leave out the sum fits warm-started from the trig and se fits")
    ap.add_argument("--resume", action="store_true",
                    help="keep the rows already in --output, compute only the missing ones")
    args = ap.parse_args(argv)
    runs = load_runs()
    Ts = runs["A"].Ts
    tmp = tempfile.mkdtemp(prefix="lpvff_single_run_")
    splits = {"A": "BC", "B": "AC", "C": "AB", "AC": "B"}
    recs = write_records(runs, ["A", "B", "C", "AC"], tmp)
    out = {
        "description": "Chapter 7's models fitted on one robot run (and on A + C), applied to the "
                       "other runs: relative RMS torque error of the feedforward from the "
                       "reference r during the motion of axis 1, after the zero-phase 4th-order "
                       "10 Hz Butterworth low-pass on both (chapter 7's rel_errors, 10 Hz).",
        "settings": {
            "data": "runs A, B, C of Weigand et al. (lpvff.data.datasets.robot_paths)",
            "margin_s": MARGIN, "rho": "(q2, q2 + q3)", "method": "raw",
            "noise_model": "increments", "screen": "lpvff.data.faults.screen(purpose='identify')",
            "specs": SPECS, "n_restarts": RESTARTS, "sum_order": SUM_ORDER,
            "sum_variants": {
                "default": "the chapter's set-up: the package's default kernels, n_restarts=0",
                "bounded": f"default start, se length scales bounded below by {ELL_MIN} rad",
                "warm": "started from the trig-only and J0 + se fits of the same data, "
                        "package bounds, n_restarts=0"},
            "ell_min_rad": ELL_MIN, "lowpass_hz": 10, "stick_fraction_least_squares": STICK,
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
            "cpus": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "lpvff_commit": _commit(),
        },
        "fits": {},
        "invocations": [],
    }
    if args.resume and os.path.exists(args.output):
        with open(args.output) as f:
            old = json.load(f)
        out["fits"], out["invocations"] = old["fits"], old.get("invocations", [])
    out["invocations"].append({"started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
                               "load": [round(x, 2) for x in os.getloadavg()],
                               "resume": bool(args.resume)})
    have = lambda k, label: label in out["fits"].get(k, {})

    def save():
        os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
        with open(args.output, "w") as f:
            json.dump(out, f, indent=1)

    counter = Counter()
    fits = {}
    # the cheap fits first: J0 + se, trig order 1, the bounded sum, the least squares
    for k, targets in splits.items():
        for label in ("J0 + se", "trig, order 1"):
            ident, info = timed_fit(counter, recs[k], label)
            fits[k, label] = ident            # (refitted on --resume: the warm start needs it)
            if have(k, label):
                continue
            info["error_lp"] = apply(lambda r, m=ident.model: feedforward(m, r), recs, runs,
                                     targets, Ts)
            out["fits"].setdefault(k, {})[label] = info
            print(f"fitted on {k}: {label:22s} {info['wall_s']:7.1f} s  {info['error_lp']}",
                  flush=True)
        if not have(k, "trig(1) + se, bounded"):
            ident, info = timed_fit(counter, recs[k], "trig(1) + se",
                                    kernels=bounded_kernels(recs[k]))
            info["error_lp"] = apply(lambda r, m=ident.model: feedforward(m, r), recs, runs,
                                     targets, Ts)
            out["fits"][k]["trig(1) + se, bounded"] = info
            print(f"fitted on {k}: trig(1) + se, bounded   {info['wall_s']:7.1f} s  "
                  f"{info['error_lp']}", flush=True)
        if not have(k, "seven functions"):
            w0, c0 = time.perf_counter(), time.process_time()
            th7 = fit_physics(recs[k], Ts)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            out["fits"][k]["seven functions"] = {
                "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
                "log_evidence": float(physics_evidence(recs[k], Ts)),
                "coefficients": [float(f"{c:.6g}") for c in th7],
                "error_lp": apply(lambda r: physics_ff(th7, r), recs, runs, targets, Ts)}
            print(f"fitted on {k}: seven functions        {out['fits'][k]['seven functions']}",
                  flush=True)
        save()
    # the slow ones: the sum from the chapter's (the package's default) start, then warm-started
    for variant, skip in (("default", args.skip_default), ("warm", args.skip_warm)):
        if skip:
            continue
        for k, targets in splits.items():
            if variant == "warm" and k == "AC" or have(k, f"trig(1) + se, {variant}"):
                continue
            kw = {} if variant == "default" else {
                "kernels": warm_kernels(fits[k, "trig, order 1"], fits[k, "J0 + se"])}
            ident, info = timed_fit(counter, recs[k], "trig(1) + se", **kw)
            info["error_lp"] = apply(lambda r, m=ident.model: feedforward(m, r), recs, runs,
                                     targets, Ts)
            out["fits"][k][f"trig(1) + se, {variant}"] = info
            print(f"fitted on {k}: trig(1) + se, {variant:8s} {info['wall_s']:7.1f} s  "
                  f"{info['error_lp']}", flush=True)
            save()
    out["invocations"][-1]["finished"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    out["invocations"][-1]["load_end"] = [round(x, 2) for x in os.getloadavg()]
    save()
    print("wrote", args.output)


def _commit():
    import subprocess
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(os.path.abspath(lpvff.__file__))).stdout.strip()
    except OSError:
        return None


if __name__ == "__main__":
    main()
