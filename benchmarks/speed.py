"""Speed of the identification, as ratios measured side by side in one run (issue 11).

Run from the repository root (BLAS pinned to one thread, as CI does)::

    OPENBLAS_NUM_THREADS=1 python benchmarks/speed.py              # everything, writes speed_results.json
    OPENBLAS_NUM_THREADS=1 python benchmarks/speed.py --quick      # smaller sizes (smoke run)
    OPENBLAS_NUM_THREADS=1 python benchmarks/speed.py --only grid,solvers

Four measurements, each printed with the machine's load average (``os.getloadavg``) at the time,
because the machine is shared and a timing means little without it:

``grid``
    the snap length scale integrated out over the 13-point grid of :func:`lpvff.noise.identify_lowpass`:
    the one-pass path (:func:`lpvff.gp.estimator.integrate_length_scale`, default) against the former
    per-grid-point refit (``one_pass=False``), on the same fitted estimator of a noisy record
    (a constructed record of ``--grid-duration`` seconds of moves at 1 kHz with 1e-7 m of white
    position noise, filtered and decimated as ``identify`` does); agreement of the mixtures.
``solvers``
    the scalable solver against the exact one at N = 3000 (both tune their hyperparameters by
    marginal likelihood): time and the agreement of theta_snap.
``sklearn``
    scikit-learn's ``GaussianProcessRegressor`` with the same model written as one kernel on the
    inputs ``(rho, phi_v, phi_a, phi_snap)`` and the same (fixed) hyperparameters, on the largest
    subsample it takes within ``--sklearn-budget`` seconds and 2 GB (its Gram matrix is 8 N^2 bytes):
    time against the scalable fit on that subsample and on all samples; agreement of theta_snap
    (from scikit-learn's ``alpha_``) and of the log marginal likelihood.
``scaling``
    one whole ``python -m lpvff identify`` process per N from 1e3 to 1e7 on the constructed records
    of ``benchmarks/scaling.py``: wall and CPU time, peak memory, theta_snap error and the slopes of
    log time and log memory against log N (over all N, and over N >= 1e5 where start-up no longer
    dominates).

Speed targets live here, never in the unit tests.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
RESULTS = HERE / "speed_results.json"


def _scaling():
    spec = importlib.util.spec_from_file_location("scaling", HERE / "scaling.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


scaling = _scaling()


def load() -> float:
    return float(os.getloadavg()[0])


def timed(fn, *a, **k):
    t0, l0 = time.perf_counter(), load()
    out = fn(*a, **k)
    return out, time.perf_counter() - t0, max(l0, load())


def _max_rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ---------------------------------------------------------------- grid
def grid_ratio(duration: float = 1000.0, sigma: float = 1e-7, Ts: float = 1e-3) -> dict:
    from lpvff import noise
    from lpvff.gp.estimator import integrate_length_scale

    n = int(round(duration / Ts)) + 1
    d = scaling.make_record(n, duration=duration)
    y = d["y"] + sigma * np.random.default_rng(7).standard_normal(n)
    model = noise.identify_lowpass(d["t"], d["u"], y, d["rho"], integrate=False)
    est = model.estimator
    args = (est, est.rho_, model.regressors, model.w, "snap")
    runs = {}
    for one_pass in (False, True, False, True):            # interleaved: both see the same load
        mix, sec, ld = timed(integrate_length_scale, *args, n_grid=noise.LENGTH_SCALE_GRID, one_pass=one_pass)
        runs.setdefault(one_pass, []).append((sec, ld, mix))
    best = {k: min(v, key=lambda r: r[0]) for k, v in runs.items()}
    rho = np.linspace(0.2, 0.8, 101)
    m_new, s_new = best[True][2].predict("snap", rho, return_std=True)
    m_old, s_old = best[False][2].predict("snap", rho, return_std=True)
    return dict(record_samples=n, fitted_samples=int(est.N_), decimation=int(model.decimation),
                cutoff_hz=float(model.cutoff), grid_points=noise.LENGTH_SCALE_GRID,
                refit_seconds=best[False][0], one_pass_seconds=best[True][0],
                ratio=best[False][0] / best[True][0], load=max(best[False][1], best[True][1]),
                shared_bases=[b.M for b in best[True][2].bases], capped=best[True][2].capped,
                refit_passes=noise.LENGTH_SCALE_GRID,
                theta_snap_mean_difference=_max_rel(m_new, m_old),
                theta_snap_std_difference=_max_rel(s_new, s_old),
                lml_max_difference=float(np.max(np.abs(best[True][2].log_marginal_likelihoods
                                                       - best[False][2].log_marginal_likelihoods))))


# ------------------------------------------------------------- solvers
def _plant_problem(n):
    from lpvff import signals
    from lpvff.identification.identify import default_kernels, paper_regressors

    d = scaling.make_record(n)
    w = signals.double_integral(d["t"], d["u"])
    return d, paper_regressors(d["t"], d["y"]), w, default_kernels(d["rho"])


def solver_ratio(n: int = 3000) -> dict:
    from lpvff.gp.estimator import KernelEstimator
    from lpvff.systems.plant import TwoMassSpringDamper

    d, reg, w, ks = _plant_problem(n)
    rho = np.linspace(d["rho"].min(), d["rho"].max(), 101)
    truth = TwoMassSpringDamper().theta_snap(rho)
    out = {}
    for solver in ("scalable", "exact"):
        est, sec, ld = timed(KernelEstimator(dict(ks), solver=solver, noise_variance=1e-6).fit, d["rho"], reg, w)
        out[solver] = dict(seconds=sec, load=ld, theta=est.predict("snap", rho),
                           lml=est.log_marginal_likelihood_value_)
    return dict(n=n, exact_seconds=out["exact"]["seconds"], scalable_seconds=out["scalable"]["seconds"],
                ratio=out["exact"]["seconds"] / out["scalable"]["seconds"],
                load=max(out["exact"]["load"], out["scalable"]["load"]),
                theta_snap_difference=_max_rel(out["scalable"]["theta"], out["exact"]["theta"]),
                theta_snap_error_exact=_max_rel(out["exact"]["theta"], truth),
                theta_snap_error_scalable=_max_rel(out["scalable"]["theta"], truth),
                lml_exact=out["exact"]["lml"], lml_scalable=out["scalable"]["lml"])


# -------------------------------------------------------------- sklearn
def _sklearn_kernel(est):
    """The estimator's prior ``sum_i D_i K_i D_i`` as one scikit-learn kernel on X = (rho, phi_1, ...)."""
    from sklearn.gaussian_process.kernels import Kernel as SkKernel
    from lpvff.gp.kernels import ConstantKernel

    blocks = [(b.kernel, isinstance(b.kernel, ConstantKernel)) for b in est.blocks]

    class VaryingCoefficient(SkKernel):
        def __init__(self):
            pass

        hyperparameters = []

        @property
        def theta(self):
            return np.zeros(0)

        @theta.setter
        def theta(self, value):      # no free hyperparameters: nothing to set
            pass

        @property
        def bounds(self):
            return np.zeros((0, 2))

        def __call__(self, X, Y=None, eval_gradient=False):
            Y = X if Y is None else Y
            K = np.zeros((X.shape[0], Y.shape[0]))
            for j, (k, const) in enumerate(blocks, start=1):
                prior = k.variance if const else k(X[:, 0], Y[:, 0])
                K += X[:, j][:, None] * prior * Y[:, j][None, :]
            if eval_gradient:
                return K, np.zeros(K.shape + (0,))
            return K

        def diag(self, X):
            return sum(k.variance * X[:, j] ** 2 for j, (k, _) in enumerate(blocks, start=1))

        def is_stationary(self):
            return False

    return VaryingCoefficient()


def sklearn_ratio(n_full: int = 100000, budget: float = 60.0, memory: float = 2e9) -> dict:
    """scikit-learn's GP on growing subsamples until its fit exceeds ``budget`` s or its memory ``memory``."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import WhiteKernel
    from threadpoolctl import threadpool_limits
    from lpvff.gp.estimator import KernelEstimator

    d, reg, w, ks = _plant_problem(n_full)
    full, t_full, l_full = timed(KernelEstimator(dict(ks), solver="scalable", noise_variance=1e-6).fit, d["rho"], reg, w)
    rho_grid = np.linspace(d["rho"].min(), d["rho"].max(), 101)
    rows, n = [], 1000
    with threadpool_limits(int(os.environ.get("OPENBLAS_NUM_THREADS", "1") or 1)):
        while 3 * 8 * n**2 < memory:
            q = max(1, n_full // n)
            sub = slice(0, None, q)
            r_, g_, w_ = d["rho"][sub], {k: v[sub] for k, v in reg.items()}, w[sub]
            # same hyperparameters for both: tuned by the scalable solver on the subsample
            ours, t_ours, l1 = timed(KernelEstimator(dict(ks), solver="scalable", noise_variance=1e-6).fit, r_, g_, w_)
            X = np.column_stack([r_] + [g_[b.name] / b.scale for b in ours.blocks])
            kern = _sklearn_kernel(ours) + WhiteKernel(ours.noise_variance_, "fixed")
            gpr = GaussianProcessRegressor(kern, alpha=0.0, optimizer=None, normalize_y=False)
            try:
                _, t_sk, l2 = timed(gpr.fit, X, w_ / ours.w_scale_)
            except (MemoryError, np.linalg.LinAlgError) as e:
                rows.append(dict(n=int(r_.size), failed=str(e)))
                break
            sb = ours._block("snap")
            theta_sk = sb.kernel(rho_grid, r_) @ (X[:, 1 + ours.blocks.index(sb)] * gpr.alpha_) * ours.w_scale_ / sb.scale
            fixed = KernelEstimator(dict(ours.kernels_), solver="exact", noise_variance=ours.noise_variance_,
                                    optimize=False).fit(r_, g_, w_)
            rows.append(dict(n=int(r_.size), sklearn_fit_seconds=t_sk, ours_tuned_seconds=t_ours, load=max(l1, l2),
                             theta_snap_vs_exact=_max_rel(theta_sk, fixed.predict("snap", rho_grid)),
                             theta_snap_vs_scalable=_max_rel(theta_sk, ours.predict("snap", rho_grid)),
                             lml_sklearn=float(gpr.log_marginal_likelihood_value_),
                             lml_exact=float(fixed.log_marginal_likelihood_value_)))
            print(f"    sklearn N={r_.size:6d}: fit {t_sk:7.2f} s (fixed hyperparameters) | ours, tuned: {t_ours:5.2f} s"
                  f" | theta_snap vs our exact {rows[-1]['theta_snap_vs_exact']:.1e} | load {max(l1, l2):.1f}", flush=True)
            if t_sk * 8 > budget:      # the next doubling (O(N^3)) would exceed the budget
                break
            n *= 2
    ok = [r for r in rows if "failed" not in r]
    big = ok[-1]
    return dict(largest_n=big["n"], sklearn_seconds=big["sklearn_fit_seconds"],
                scalable_same_n_seconds=big["ours_tuned_seconds"],
                ratio_same_n=big["sklearn_fit_seconds"] / big["ours_tuned_seconds"],
                full_n=n_full, scalable_full_seconds=t_full, load=big["load"], full_load=l_full,
                theta_snap_vs_exact=big["theta_snap_vs_exact"], lml_sklearn=big["lml_sklearn"],
                lml_exact=big["lml_exact"], rows=rows)


# -------------------------------------------------------------- scaling
def scaling_sweep(ns) -> dict:
    from lpvff.data.io import save_record
    from lpvff.systems.plant import TwoMassSpringDamper

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in ns:
            path = os.path.join(tmp, f"record_{n}.npz")
            save_record(path, scaling.make_record(n))
            m = scaling.measure(path, "scalable", 1)
            os.remove(path)
            th = np.asarray(m.pop("theta_snap"))
            truth = TwoMassSpringDamper().theta_snap(np.asarray(m.pop("rho")))
            m.update(n=n, theta_snap_error=float(np.max(np.abs(th - truth)) / np.max(truth)))
            rows.append(m)
            print(f"    N={n:>9d}  {m['seconds']:7.2f} s wall  {m['cpu_seconds']:7.2f} s cpu  "
                  f"{m['peak_bytes'] / 2**20:7.0f} MiB  theta_snap err {m['theta_snap_error']:.1e}  "
                  f"load {m['load_average']:.1f}", flush=True)

    def slope(key, nmin=0):
        sel = [r for r in rows if r["n"] >= nmin and r["returncode"] == 0]
        if len(sel) < 2:
            return float("nan")
        return float(np.polyfit(np.log([r["n"] for r in sel]), np.log([r[key] for r in sel]), 1)[0])

    return dict(rows=rows, time_slope=slope("seconds"), memory_slope=slope("peak_bytes"),
                time_slope_large=slope("seconds", 100000), memory_slope_large=slope("peak_bytes", 100000))


# ----------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (smoke run; not written unless --json)")
    ap.add_argument("--only", default="grid,solvers,sklearn,scaling")
    ap.add_argument("--grid-duration", type=float, default=1000.0, help="seconds of the noisy 1 kHz record")
    ap.add_argument("--sklearn-budget", type=float, default=60.0, help="seconds for one scikit-learn fit")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    parts = set(args.only.split(","))
    res = {"blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "cpu": scaling._cpu(),
           "lpvff_commit": scaling._git("rev-parse", "--short", "HEAD"),
           "lpvff_modified_files": scaling._git("status", "--porcelain", "--", "lpvff").splitlines()}
    if "grid" in parts:
        g = res["grid"] = grid_ratio(100.0 if args.quick else args.grid_duration)
        print(f"length-scale grid ({g['grid_points']} points) on {g['fitted_samples']} filtered samples "
              f"(record {g['record_samples']}, every {g['decimation']}-th):\n"
              f"    per-point refit {g['refit_seconds']:.3f} s ({g['refit_passes']} passes over the data), "
              f"one pass {g['one_pass_seconds']:.3f} s (bases M = {g['shared_bases']}{', capped' if g['capped'] else ''})"
              f"  ratio {g['ratio']:.2f}  | theta_snap mean differs {g['theta_snap_mean_difference']:.1e}, "
              f"std {g['theta_snap_std_difference']:.1e}, LML {g['lml_max_difference']:.1e}  | load {g['load']:.1f}")
    if "solvers" in parts:
        s = res["solvers"] = solver_ratio(1000 if args.quick else 3000)
        print(f"exact vs scalable, N = {s['n']}: exact {s['exact_seconds']:.2f} s, scalable {s['scalable_seconds']:.2f} s,"
              f"  ratio {s['ratio']:.1f}  | theta_snap differs {s['theta_snap_difference']:.1e} (errors vs truth: exact "
              f"{s['theta_snap_error_exact']:.1e}, scalable {s['theta_snap_error_scalable']:.1e})  | load {s['load']:.1f}")
    if "sklearn" in parts:
        print("scikit-learn GaussianProcessRegressor, same model and hyperparameters:")
        k = res["sklearn"] = sklearn_ratio(20000 if args.quick else 100000, 5.0 if args.quick else args.sklearn_budget)
        print(f"    largest subsample N = {k['largest_n']}: sklearn {k['sklearn_seconds']:.2f} s vs scalable (tuned) "
              f"{k['scalable_same_n_seconds']:.2f} s, ratio {k['ratio_same_n']:.1f}; scalable on all {k['full_n']} samples "
              f"{k['scalable_full_seconds']:.2f} s  | theta_snap vs exact {k['theta_snap_vs_exact']:.1e}, LML "
              f"{k['lml_sklearn']:.6g} vs {k['lml_exact']:.6g}  | load {k['load']:.1f}")
    if "scaling" in parts:
        ns = (1000, 10000, 100000) if args.quick else (1000, 10000, 100000, 1000000, 10000000)
        print("whole `python -m lpvff identify` process against N (constructed records of benchmarks/scaling.py):")
        c = res["scaling"] = scaling_sweep(ns)
        print(f"    log-log slope: time {c['time_slope']:.2f} (N >= 1e5: {c['time_slope_large']:.2f}), "
              f"memory {c['memory_slope']:.2f} (N >= 1e5: {c['memory_slope_large']:.2f})")
    out = args.json or (None if args.quick else RESULTS)
    if out:
        with open(out, "w") as f:
            json.dump(res, f, indent=1, default=float)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
