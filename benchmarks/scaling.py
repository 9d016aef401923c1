"""How the two solvers of ``lpvff identify`` scale with the record length N.

Run from the repository root::

    python benchmarks/scaling.py            # full sweep, N = 1e3 ... 1e7, writes scaling_results.json
    python benchmarks/scaling.py --quick    # a short sweep (smoke run, not written unless --json)

Every measurement is one fresh ``python -m lpvff identify DATA.npz --solver S --json OUT``
process, timed from start to exit (wall clock), with its CPU time (user + system) and peak
resident memory taken from ``resource.getrusage(RUSAGE_CHILDREN)`` after it ends (each
measurement runs inside its own small wrapper process, so the children's figures belong to that
one command alone).  The time therefore covers the whole command: Python start-up and imports,
loading and checking the file, the double integral and regressors, the hyperparameter search and
the posterior, and writing the JSON.  The scalable runs are repeated three times and the median
(by wall time) is kept; the exact ones, which take minutes, run once.  BLAS is pinned to one
thread (``--blas-threads``): on a shared machine spinning BLAS threads inflate the times several
fold.  The full sweep ends with :func:`profile`, the command's steps timed one by one for N = 1e6.
The exact solver is measured only up to N = 3000: beyond that each run takes many minutes.
The full sweep runs twice: the ``identify`` command as shipped (``rows``), and Procedure 1 on every
sample, ``identify(..., method="raw")`` behind the same loading and JSON (``raw.rows``).

The data
--------
The records are *constructed*, not simulated: simulating 1e6 samples of the closed loop
with the RK4 simulator would take far longer than identifying them.  The construction is
exact for the paper's plant without the inter-mass damper (``c = 0``), for which

    w = iint u = c2 int(y - y0) + (m1 + m2)(y - y0) + (m1 m2 / k(y)) y'' + (c2 m1 / k(y)) y'

holds exactly for a record that starts at rest (integrate ``m1 x1'' + m2 x2'' + c2 x2' = u``
twice and use ``x1 = x2 + (m2 x2'' + c2 x2') / k``).  We choose the output ``y`` itself: a
sequence of rest-to-rest moves between random waypoints in [0.2, 0.8] m, each a ninth-order
polynomial in time whose first four derivatives vanish at both ends, as fast as the bounds of
the paper's benchmark allow (v 0.5, a 1, j 4, d 16), with 0.2 s rests, and take ``u`` as the exact second
derivative of that ``w`` (computed analytically with :class:`lpvff.model.paper.PolynomialFeedforward`
from ``y ... y''''``, so nothing is differentiated numerically), plus white force noise of
standard deviation ``FORCE_NOISE`` N.  ``r = rho = y``: perfect tracking, as if the record had
been measured with an ideal feedforward, and the scheduling variable is the position.  The
record always spans ``DURATION`` = 20 s; N sets the sample rate (N = 1e6 is 50 kHz,
N = 1e5 is 5 kHz), so every N sees the same motion and the same theta_snap(rho) to identify.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "scaling_results.json"

DURATION = 20.0          # s, length of every record
FORCE_NOISE = 1e-7       # N/sqrt(Hz), density of the white force noise added to u (std FORCE_NOISE/sqrt(Ts) N)
BOUNDS = (0.5, 1.0, 4.0, 16.0)
DWELL = 0.2              # s, rest between moves
SEED = 0

SCALABLE_N = (1000, 2000, 4000, 8000, 16000, 32000, 100000, 300000, 1000000, 3000000, 10000000)
EXACT_N = (1000, 2000, 3000)


# ------------------------------------------------------------------ data
# rest-to-rest move profile p(s), s in [0, 1]: p(0) = 0, p(1) = 1 and derivatives 1..4 zero at both
# ends (ninth-order polynomial), so the force below is continuous
_PROFILE = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
_PEAKS = [2.4609375, 9.371976, 78.75, 622.53274]        # max |p^(k)| on [0, 1], k = 1..4


def _move_duration(distance: float) -> float:
    """Shortest duration of the polynomial move that respects the v, a, j, d bounds."""
    return max((peak * abs(distance) / bound) ** (1 / k)
               for k, (peak, bound) in enumerate(zip(_PEAKS, BOUNDS), start=1))


def reference(t, duration: float = DURATION, seed: int = SEED) -> np.ndarray:
    """y and its first four derivatives (5, n) at times t: moves between random waypoints.

    Waypoints are uniform in [0.2, 0.8] m (successive ones at least 0.15 m apart), starting
    at rest at 0.2 m; each move is the polynomial profile above, followed by a 0.2 s rest.
    """
    rng = np.random.default_rng(seed)
    starts, dists, lengths = [], [], []
    t0, pos = DWELL, 0.2
    target = 0.8
    while t0 < duration:
        T = _move_duration(target - pos)
        starts.append(t0), dists.append(target - pos), lengths.append(T)
        t0, pos = t0 + T + DWELL, target
        while abs(target - pos) <= 0.15:
            target = float(rng.uniform(0.2, 0.8))
    starts, dists, lengths = map(np.asarray, (starts, dists, lengths))
    origin = 0.2 + np.concatenate([[0.0], np.cumsum(dists)])
    t = np.asarray(t, dtype=float)
    i = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, None)     # last move started
    before = t < starts[0]
    s = np.clip((t - starts[i]) / lengths[i], 0.0, 1.0)
    out = np.empty((5, t.size))
    out[0] = origin[i] + dists[i] * _PROFILE(s)
    moving = (s > 0) & (s < 1)
    for k in range(1, 5):
        out[k] = np.where(moving, dists[i] / lengths[i] ** k * _PROFILE.deriv(k)(s), 0.0)
    out[:, before] = 0.0
    out[0, before] = 0.2
    return out


def exact_force(R, plant=None):
    """Force ``u = d2/dt2 w`` that makes the ``c = 0`` plant follow ``y = R[0]`` exactly from rest."""
    from lpvff.model.paper import polynomial_model
    from lpvff.gp.functions import Analytic, constant
    from lpvff.systems.plant import TwoMassSpringDamper

    p = plant or TwoMassSpringDamper()
    snap = Analytic(lambda rho, d: p.theta_snap(rho, d))
    jerk = Analytic(lambda rho, d: p.c2 / p.m2 * p.theta_snap(rho, d))   # c2 m1 / k
    model = polynomial_model([constant(p.c2), constant(p.m1 + p.m2), jerk, snap], orders=(-1, 0, 1, 2))
    return model.for_simulation("dynamic").force(R, R[:3])


def make_record(n: int, duration: float = DURATION, noise: float = FORCE_NOISE, seed: int = SEED) -> dict:
    """Columns t, r, rho, u, y of an n-sample constructed record (see the module docstring)."""
    t = np.linspace(0.0, duration, int(n))
    R = reference(t, duration, seed)
    Ts = t[1] - t[0]
    u = exact_force(R) + noise / np.sqrt(Ts) * np.random.default_rng(seed + 1).standard_normal(t.size)
    y = R[0]
    return {"t": t, "r": y.copy(), "rho": y.copy(), "u": u, "y": y}


# ----------------------------------------------------------- measurement
_WRAPPER = r"""
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
proc = subprocess.run(sys.argv[1:], capture_output=True, text=True)
elapsed = time.perf_counter() - t0
use = resource.getrusage(resource.RUSAGE_CHILDREN)
peak = use.ru_maxrss * 1024   # Linux: kB
print(json.dumps({"returncode": proc.returncode, "seconds": elapsed, "peak_bytes": peak,
                  "cpu_seconds": use.ru_utime + use.ru_stime,
                  "stderr": proc.stderr.strip()[-500:]}))
"""


_RAW_COMMAND = r"""
import json, sys
import numpy as np
from lpvff.data.io import check_rho_spread, load_record
from lpvff.identification.identify import identify
path, solver, out = sys.argv[1:4]
rec = load_record(path)
check_rho_spread(rec)
model = identify(rec.t, rec.u, rec.y, rec.rho, method="raw", solver=solver)
rho = model.grid(101)
est = model.estimator
with open(out, "w") as f:
    json.dump({"rho": rho.tolist(), "theta": {"snap": model.theta("snap", rho).tolist()},
               "hyperparameters": est.hyperparameters(),
               "log_marginal_likelihood": est.log_marginal_likelihood_physical(), "n": int(rec.n)}, f)
"""


def measure(data_path, solver: str, blas_threads: int | None = 1, raw: bool = False) -> dict:
    """Time and peak memory of one whole ``python -m lpvff identify`` process.

    ``blas_threads`` sets OPENBLAS_NUM_THREADS / OMP_NUM_THREADS / MKL_NUM_THREADS of the
    command (None: inherit).  On a shared, oversubscribed machine multithreaded BLAS spins
    and inflates both wall and CPU time many times over, so the sweep uses one thread.
    """
    env = os.environ.copy()
    if blas_threads is not None:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(blas_threads)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "model.json")
        if raw:   # Procedure 1 on every sample: identify(method="raw"), same load and JSON
            cmd = [sys.executable, "-c", _RAW_COMMAND, str(data_path), solver, out]
        else:
            cmd = [sys.executable, "-m", "lpvff", "identify", str(data_path), "--solver", solver, "--json", out]
        proc = subprocess.run([sys.executable, "-c", _WRAPPER, *cmd], capture_output=True, text=True,
                              check=True, env=env)
        m = json.loads(proc.stdout)
        m["load_average"] = os.getloadavg()[0]
        if m["returncode"] == 0:
            with open(out) as f:
                model = json.load(f)
            m["log_marginal_likelihood"] = model["log_marginal_likelihood"]
            m["theta_snap"] = model["theta"]["snap"]
            m["rho"] = model["rho"]
            m["basis_functions"] = model["hyperparameters"].get("snap_basis_functions")
    return m


def sweep(scalable_n=SCALABLE_N, exact_n=EXACT_N, verbose=True, blas_threads: int | None = 1,
          repeats: int = 3, raw: bool = False) -> dict:
    """Measure every (solver, N); the scalable runs are repeated ``repeats`` times and the run
    with the median wall time is kept (the machine is shared, so single runs scatter)."""
    from lpvff.data.io import save_record
    from lpvff.systems.plant import TwoMassSpringDamper

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sorted(set(scalable_n) | set(exact_n)):
            path = os.path.join(tmp, f"record_{n}.npz")
            save_record(path, make_record(n))
            for solver in ("exact", "scalable"):
                if n not in (exact_n if solver == "exact" else scalable_n):
                    continue
                runs = [measure(path, solver, blas_threads, raw) for _ in range(repeats if solver == "scalable" else 1)]
                runs.sort(key=lambda r: r["seconds"])
                m = runs[len(runs) // 2]
                m.update(n=n, solver=solver, all_seconds=[r["seconds"] for r in runs])
                rows.append(m)
                if verbose:
                    status = "ok" if m["returncode"] == 0 else f"exit {m['returncode']}: {m['stderr']}"
                    print(f"{'raw ' if raw else ''}{solver:>9s} N={n:>8d}  {m['seconds']:8.2f} s (cpu {m['cpu_seconds']:7.2f} s)  "
                          f"{m['peak_bytes'] / 2**20:8.0f} MiB  load {m['load_average']:.1f}  {status}", flush=True)
    rho = np.asarray(next(r["rho"] for r in rows if r["returncode"] == 0))
    truth = TwoMassSpringDamper().theta_snap(rho)
    for r in rows:
        if r["returncode"] == 0:
            th = np.asarray(r.pop("theta_snap"))
            r["theta_snap_max_relative_error"] = float(np.max(np.abs(th - truth)) / np.max(np.abs(truth)))
            r.pop("rho")
    return {
        "description": "wall time and peak resident memory of one whole `python -m lpvff identify DATA.npz "
                       "--solver S --json OUT` process against the record length N",
        "data": f"constructed records, {DURATION:g} s of smooth (ninth-order polynomial) moves between random waypoints in "
                f"[0.2, 0.8] m; u = exact input of the c = 0 plant plus {FORCE_NOISE:g} N white force noise; "
                "r = rho = y; N sets the sample rate",
        "cpu": _cpu(),
        "lpvff_commit": _git("rev-parse", "--short", "HEAD"),
        "lpvff_modified_files": _git("status", "--porcelain", "--", "lpvff").splitlines(),
        "blas_threads": blas_threads,
        "force_noise_density": FORCE_NOISE,
        "duration": DURATION,
        "rows": rows,
    }


def _git(*args) -> str:
    try:
        return subprocess.run(["git", *args], cwd=HERE.parent, capture_output=True, text=True).stdout.strip()
    except OSError:
        return ""


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip() + f" ({os.cpu_count()} logical CPUs visible)"
    except OSError:
        pass
    return f"{os.cpu_count()} logical CPUs"


# -------------------------------------------------------------- profile
_PROFILE_SCRIPT = r"""
import json, sys, time
T = time.perf_counter
out = {}
t = T(); import numpy as np; out["import numpy"] = T() - t
t = T(); import lpvff.cli.main, lpvff.data.io; out["import lpvff.cli.main, lpvff.data.io"] = T() - t
t = T(); import scipy.linalg, scipy.optimize; out["import scipy.linalg, scipy.optimize (the estimator)"] = T() - t
t = T(); import lpvff.identification.batches; out["import lpvff.identification.batches"] = T() - t
from lpvff.gp import estimator
timers = {"fit: basis and features, blocked QR (one pass per basis)": 0.0, "fit: hyperparameter search": 0.0,
          "fit (total)": 0.0}
def timed(fn, key):
    def wrap(*a, **k):
        t = T(); r = fn(*a, **k); timers[key] += T() - t; return r
    return wrap
KE = estimator.KernelEstimator
KE._build_features = timed(KE._build_features, "fit: basis and features, blocked QR (one pass per basis)")
KE._optimize = timed(KE._optimize, "fit: hyperparameter search")
KE.fit = timed(KE.fit, "fit (total)")
t = T(); rec = lpvff.data.io.load_record(sys.argv[1]); lpvff.data.io.check_rho_spread(rec)
out["load and check the record"] = T() - t
t = T(); result = lpvff.identification.batches.identify_record(rec, solver="scalable"); total = T() - t
fit = timers.pop("fit (total)")
out["w, filtering, regressors (identify before the fit)"] = total - fit
out.update(timers)
out["fit: rest (set-up, posterior)"] = fit - sum(timers.values())
t = T(); text = json.dumps(result); out["write the JSON text"] = T() - t
out["basis functions M"] = result["hyperparameters"].get("snap_basis_functions")
print(json.dumps(out))
"""


def profile(n: int = 1_000_000, blas_threads: int | None = 1) -> dict:
    """Where the time of a scalable ``identify`` goes: the command's steps, timed in a fresh process."""
    from lpvff.data.io import save_record

    env = os.environ.copy()
    if blas_threads is not None:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(blas_threads)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "record.npz")
        save_record(path, make_record(n))
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True, env=env)
        startup = time.perf_counter() - t0
        proc = subprocess.run([sys.executable, "-c", _PROFILE_SCRIPT, path], capture_output=True, text=True,
                              check=True, env=env)
    steps = {"python start-up": startup, **json.loads(proc.stdout)}
    M = steps.pop("basis functions M")
    return {"n": n, "steps": steps, "basis_functions": M, "load_average": os.getloadavg()[0]}


# ------------------------------------------------------------- plotting
def load_results(path=RESULTS) -> dict:
    with open(path) as f:
        return json.load(f)


def table(results: dict) -> str:
    """Wall and CPU time, peak memory, theta_snap error (max |estimate - truth| / max truth) and load per N."""
    head = (f"{'N':>9s} | {'exact s':>8s} {'cpu s':>6s} {'MiB':>6s} {'err':>6s} | "
            f"{'scalable s':>10s} {'cpu s':>6s} {'MiB':>6s} {'err':>6s} {'M':>3s} | {'load':>4s}")
    lines = [head]
    by = {(r["solver"], r["n"]): r for r in results["rows"]}
    for n in sorted({r["n"] for r in results["rows"]}):
        cells, load = [], []
        for s in ("exact", "scalable"):
            r = by.get((s, n))
            w = 8 if s == "exact" else 10
            if r is None or r["returncode"] != 0:
                cells.append(f"{'-':>{w}s} {'-':>6s} {'-':>6s} {'-':>6s}" + ("" if s == "exact" else f" {'-':>3s}"))
            else:
                load.append(r.get("load_average", float("nan")))
                c = (f"{r['seconds']:{w}.2f} {r['cpu_seconds']:6.2f} {r['peak_bytes'] / 2**20:6.0f} "
                     f"{r['theta_snap_max_relative_error']:6.1%}")
                M = r["basis_functions"]
                cells.append(c if s == "exact" else c + f" {M if M is not None else '-':>3}")
        lines.append(f"{n:>9d} | {cells[0]} | {cells[1]} | {max(load) if load else float('nan'):4.1f}")
    return "\n".join(lines)


def _ok_rows(rows, solver):
    return sorted((r for r in rows if r["solver"] == solver and r["returncode"] == 0), key=lambda r: r["n"])


def plot_scaling(results: dict, path=None):
    """Log-log wall time and peak memory against N for both solvers, for the ``identify`` command
    (solid) and for Procedure 1 on every sample (dashed, if measured), with O(N), O(N^2) and
    O(N^3) guide lines through the every-sample measurements."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    style = {"exact": dict(marker="s", color="C3"), "scalable": dict(marker="o", color="C0")}
    sets = [("`identify` command", results["rows"], "-", None)]
    if "raw" in results:
        sets.append(("every sample", results["raw"]["rows"], "--", "none"))
    for label, rows, ls, mfc in sets:
        for solver in ("exact", "scalable"):
            rs = _ok_rows(rows, solver)
            if not rs:
                continue
            n = np.array([r["n"] for r in rs], dtype=float)
            kw = dict(ls=ls, mfc=mfc, label=f"{solver}, {label}", **style[solver])
            axes[0].loglog(n, [r["seconds"] for r in rs], **kw)
            axes[1].loglog(n, [r["peak_bytes"] / 2**20 for r in rs], **kw)
    guide = results["raw"]["rows"] if "raw" in results else results["rows"]
    ns = np.logspace(3, 7, 50)
    rs, re = _ok_rows(guide, "scalable"), _ok_rows(guide, "exact")
    if rs:
        big = rs[-1]
        axes[0].loglog(ns, big["seconds"] * ns / big["n"], ":", color="0.35", lw=0.9, label="O(N)")
        axes[1].loglog(ns, big["peak_bytes"] / 2**20 * ns / big["n"], ":", color="0.35", lw=0.9, label="O(N)")
    if re:
        big = re[-1]
        ne = ns[ns <= 3e4]
        axes[0].loglog(ne, big["seconds"] * (ne / big["n"]) ** 3, "-.", color="0.35", lw=0.9, label="O(N^3)")
        axes[1].loglog(ne, big["peak_bytes"] / 2**20 * (ne / big["n"]) ** 2, "-.", color="0.35", lw=0.9,
                       label="O(N^2)")
    axes[0].axhline(5.0, color="0.6", lw=0.6)
    axes[1].axhline(2048, color="0.6", lw=0.6)
    axes[0].set(xlabel="record length N [samples]", ylabel="wall time of the whole process [s]", ylim=(0.3, 3e3))
    axes[1].set(xlabel="record length N [samples]", ylabel="peak resident memory [MiB]", ylim=(50, 3e4))
    for ax in axes:
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


# ------------------------------------------------------ live comparison
def compare_solvers(n: int = 2000, accuracies=(1.0, 2.0)) -> dict:
    """Exact and scalable posteriors of theta_snap on one n-sample record, same hyperparameters.

    The hyperparameters are tuned once by the scalable solver on every sample (Procedure 1),
    then both solvers are fitted with them fixed (``optimize=False``).  Returns the grid, the
    true, exact and scalable theta_snap (per accuracy), the basis sizes M and the log marginal
    likelihoods (normalised data).
    """
    from lpvff import signals
    from lpvff.gp.estimator import KernelEstimator
    from lpvff.identification.identify import default_kernels, paper_regressors
    from lpvff.systems.plant import TwoMassSpringDamper

    d = make_record(n)
    w = signals.double_integral(d["t"], d["u"])
    reg = paper_regressors(d["t"], d["y"])
    tuned = KernelEstimator(default_kernels(d["rho"]), solver="scalable", noise_variance=1e-6).fit(d["rho"], reg, w)
    grid = np.linspace(d["rho"].min(), d["rho"].max(), 201)

    def fixed(solver, accuracy=1.0):
        return KernelEstimator(dict(tuned.kernels_), noise_variance=tuned.noise_variance_, solver=solver,
                               optimize=False, accuracy=accuracy).fit(d["rho"], reg, w)

    ex = fixed("exact")
    out = {"grid": grid, "truth": TwoMassSpringDamper().theta_snap(grid), "exact": ex.predict("snap", grid),
           "lml_exact": ex.log_marginal_likelihood_value_, "hyperparameters": tuned.hyperparameters(),
           "scalable": {}, "M": {}, "lml_scalable": {}}
    for acc in accuracies:
        sc = fixed("scalable", acc)
        out["scalable"][acc] = sc.predict("snap", grid)
        out["M"][acc] = sc._block("snap").basis.M
        out["lml_scalable"][acc] = sc.log_marginal_likelihood_value_
    return out


def plot_comparison(cmp: dict, path=None):
    """theta_snap from both solvers and the truth (left), and their differences (right)."""
    import matplotlib.pyplot as plt

    g, ex = cmp["grid"], cmp["exact"]
    scale = np.max(np.abs(ex))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(g, cmp["truth"] * 1e5, "k", lw=2.5, alpha=0.3, label="true $m_1m_2/k(\\rho)$")
    axes[0].plot(g, ex * 1e5, "C3", label="exact")
    for acc, th in cmp["scalable"].items():
        axes[0].plot(g, th * 1e5, "--", label=f"scalable, M = {cmp['M'][acc]}")
        axes[1].semilogy(g, np.abs(th - ex) / scale, label=f"M = {cmp['M'][acc]} (accuracy {acc:g})")
    axes[1].axhline(1e-3, color="0.4", lw=0.8, ls=":", label="0.1 % of max")
    axes[0].set(xlabel="$\\rho$ [m]", ylabel="$\\theta_{snap}$ [$10^{-5}$ kg s$^2$]")
    axes[1].set(xlabel="$\\rho$ [m]", ylabel="|scalable - exact| / max|exact|")
    for ax in axes:
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


# ------------------------------------------------------------------ main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short sweep (N <= 1e5, exact <= 2000)")
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="BLAS threads of each measured command (0: inherit the environment)")
    ap.add_argument("--json", default=None, help=f"output file (default {RESULTS.name} for the full sweep)")
    args = ap.parse_args(argv)
    if args.quick:
        results = sweep((1000, 10000, 100000), (1000,), blas_threads=args.blas_threads or None)
    else:
        results = sweep(blas_threads=args.blas_threads or None)
        print("Procedure 1 on every sample (identify(method='raw')):")
        results["raw"] = sweep(blas_threads=args.blas_threads or None, raw=True)
        print(table(results["raw"]))
    print(table(results))
    if not args.quick:
        results["profile"] = profile()
        print("profile of one scalable identify, N = 1e6 (wall s):")
        for k, v in results["profile"]["steps"].items():
            print(f"  {k:55s} {v:6.3f}")
    out = args.json or (None if args.quick else RESULTS)
    if out:
        with open(out, "w") as f:
            json.dump(results, f, indent=1)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
