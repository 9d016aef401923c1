"""Wall time and peak memory of lpvff.data.faults.screen on large records (issue 12, "bounded cost").

    OPENBLAS_NUM_THREADS=1 python benchmarks/faults_scaling.py joins [K]    # K joined copies (333)
    OPENBLAS_NUM_THREADS=1 python benchmarks/faults_scaling.py folder [N]   # N-row .npy folder (1e7)
    OPENBLAS_NUM_THREADS=1 python benchmarks/faults_scaling.py theta        # theta_snap per fault

``theta``: theta_snap (identify_record, the default method) on the clean record, with a fault,
and after ``screen``; the error is max |theta_snap - true| / max |true| over the fitted rho grid.

``joins``: the clean closed-loop experiment of tests/test_faults.py (2951 samples, noise 1e-7 m)
repeated K times in one record without an ``experiment`` column; prints the wall time of
``screen`` and the number of joins found.  ``folder``: a memory-mapped folder of N rows written
block-wise, then ``load_record`` + ``screen``.  Peak memory: run under ``/usr/bin/time -v``
(maximum resident set size; for ``folder`` it counts the file's pages that were mapped in, so
the script prints tracemalloc's peak of the allocations instead).
"""
from __future__ import annotations

import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lpvff.data.io import BLOCK, Record, load_record  # noqa: E402
from lpvff.data.faults import screen  # noqa: E402


def clean_experiment(sigma=1e-7, seed=7):
    from lpvff.studies.benchmark import BenchmarkSettings
    from lpvff.systems.simulation import simulate
    from lpvff.systems.trajectory import Bounds, multi_move

    s = BenchmarkSettings()
    # the record of issue 12 (snap bound 16 m/s^4, not the benchmark's calibrated one)
    tr = multi_move((0.2, 0.8, 0.2), Bounds(0.5, 1.0, 4.0, 16.0), Ts=s.Ts, dwell=0.5)
    n = int(round(tr.duration / s.Ts)) + 1
    noise = sigma * np.random.default_rng(seed).standard_normal(n)
    d = simulate(tr, None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, noise=noise)
    return d


def joins(k: int = 333, sigma: float = 1e-7) -> None:
    d = clean_experiment(sigma)
    n = d.t.size
    rec = Record(t=np.arange(k * n) * d.Ts, r=np.tile(d.r, k), rho=np.tile(d.r, k),
                 u=np.tile(d.u, k), y=np.tile(d.y, k), source=f"{k} joined experiments")
    t0 = time.perf_counter()
    out, report = screen(rec)
    wall = time.perf_counter() - t0
    found = report.rows("join")
    expected = [i * n for i in range(1, k)]
    print(f"N = {rec.n}, sigma = {sigma:g}: screen {wall:.2f} s, "
          f"{len(found)} joins found "
          f"({'all at the true rows' if found == expected else 'NOT the true rows'}), "
          f"{out.n_experiments} experiments; other findings: "
          f"{[f.fault for f in report.findings if f.fault != 'join']}")


def folder(n: int = 10_000_000) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big"
        path.mkdir()
        Ts = 1e-3
        for name in ("t", "r", "rho", "u", "y"):
            arr = np.lib.format.open_memmap(path / f"{name}.npy", mode="w+", dtype=np.float64, shape=(n,))
            rng = np.random.default_rng(1)
            for lo in range(0, n, BLOCK):
                k = np.arange(lo, min(n, lo + BLOCK))
                t = k * Ts
                if name == "t":
                    arr[lo:lo + k.size] = t
                elif name == "u":
                    arr[lo:lo + k.size] = np.cos(2 * np.pi * 0.5 * t) + 0.01 * rng.standard_normal(k.size)
                else:
                    base = 0.1 * np.sin(2 * np.pi * 0.5 * t)
                    arr[lo:lo + k.size] = base + (1e-7 * rng.standard_normal(k.size) if name == "y" else 0)
            arr.flush()
            del arr
        tracemalloc.start()
        t0 = time.perf_counter()
        rec = load_record(path)
        t1 = time.perf_counter()
        out, report = screen(rec)
        t2 = time.perf_counter()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"N = {n}: load_record {t1 - t0:.2f} s, screen {t2 - t1:.2f} s, tracemalloc peak "
              f"{peak / 1e6:.0f} MB for {5 * 8 * n / 1e6:.0f} MB of columns; findings "
              f"{[f.fault for f in report.findings]}")


def theta() -> None:
    from lpvff.identification.batches import identify_record
    from lpvff.systems.plant import TwoMassSpringDamper

    d = clean_experiment()
    clean = Record(t=d.t, r=d.r, rho=d.r.copy(), u=d.u, y=d.y)
    plant = TwoMassSpringDamper()

    def err(rec):
        try:
            res = identify_record(rec)
        except Exception as exc:  # what the user got before screening
            return f"error: {exc}"
        true = plant.theta_snap(np.asarray(res["rho"]))
        return f"{float(np.max(np.abs(np.asarray(res['theta']['snap']) - true)) / np.max(np.abs(true))):.3g}"

    def case(label, rec):
        try:
            fixed, report = screen(rec)
        except Exception as exc:  # a refusal
            print(f"{label:24s} unscreened {err(rec)}   screen refuses: {exc}")
            return
        acts = [f"{f.action}:{f.fault}" for f in report.findings] or ["clean"]
        screened = err(fixed) if fixed.experiment is None else "(split: per-experiment fit is the lead's)"
        print(f"{label:24s} unscreened {err(rec):>8s}   screened {screened:>8s}   {', '.join(acts)}")

    case("clean", clean)
    y = d.y.copy()
    y[1234] += 50e-6
    case("50 um spike in y", clean.replace(y=y))
    u = d.u.copy()
    u[700] += 0.5
    case("0.5 N spike in u", clean.replace(u=u))
    for q in (1e-2, 1e-3, 3e-4, 1e-4, 1e-5):
        case(f"u quantised to {q:g} N", clean.replace(u=np.round(d.u / q) * q))
    case("drift 1e-5 m/s", clean.replace(y=d.y + 1e-5 * d.t))
    case("t in ms", clean.replace(t=d.t * 1e3))


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "joins"
    arg = int(float(sys.argv[2])) if len(sys.argv) > 2 else None
    if what == "joins":
        joins(arg or 333)
        joins(arg or 333, sigma=0.0)
    elif what == "folder":
        folder(arg or 10_000_000)
    elif what == "theta":
        theta()
    else:
        raise SystemExit(f"unknown case {what!r}; use joins, folder or theta")
