"""Long records nobody prepared for (issue 18): generators, and whole-process timings of identify.

    python benchmarks/long_records.py snap OUT.npz [--n 1e6]          # continuous, snap feedforward
    python benchmarks/long_records.py experiments OUT.npz [--k 333]   # k x 3000-sample experiments
    python benchmarks/long_records.py folder OUT [--k 33333]          # k experiments as .npy columns
    python benchmarks/long_records.py time DATA [--env OPENBLAS_NUM_THREADS=1] [-- identify flags]
    python benchmarks/long_records.py theta DATA.json                 # theta_snap error of a model file
    python benchmarks/long_records.py report OUT.json --snap S.npz --experiments E.npz --folder7 F7 --folder8 F8

``snap``: one continuous closed-loop record of many random fourth-order moves of the paper's plant
with the true dynamic-LPV (snap) feedforward, so that ``u`` steps at every snap switch while ``y``
stays smooth. The moves run between the waypoints 0.2, 0.3, ..., 0.8 m (bounds v 0.5, a 1, j 4,
snap 16, Ts = 2 ms, 0.04 s of rest around each move). Each of the 42 ordered moves is simulated once
(:func:`lpvff.systems.simulation.simulate`, RK4 with 8 substeps) with ``--realisations`` independent
position-noise realisations (1e-7 m, seen by the controller); the record is a random walk over the
waypoints, each move taking one of its realisations in turn, joined at rest. At a junction the
plant and controller states that the noise drives (about 1e-8 m) restart, far below the noise.

``experiments``: ``k`` closed-loop experiments of 3000 samples (the same 0.2 -> 0.8 -> 0.2 m move
as tests/test_faults.py, feedback only, its rests extended to 3000 samples), each with its own noise
realisation, in one ``.npz`` with an ``experiment`` column. ``folder``: ``k`` such experiments (noise
mixed from 333 realisations, see :func:`write_folder`) written block-wise as a folder of ``.npy`` columns (1e8 samples for the
default k).

``time``: one ``python -m lpvff identify DATA --json`` process under ``/usr/bin/time -v``: wall time,
peak resident memory and the load average, and the theta_snap error against the plant's truth
(max |theta - true| / max |true| over the fitted grid).

Integration convention: the simulator applies the force in continuous time, so at a snap switch on
the sample grid ``u`` jumps *at* the sample and the record holds its right limit (as a drive that
holds each sample does). A plain trapezoid then over-counts ``Ts/2 du`` of momentum at every switch;
the switches' jumps sum to zero over a move but their moments do not, so ``w`` drifts by a constant
per move (2.7e-6 for a 0.3 m move), which thousands of moves add up. identify splits such a long
experiment at its rests (:func:`lpvff.identification.identify.fitted_parts`), so that the drift
stays within a move; ``held_steps=True`` would integrate each detected step with its left limit
instead (:func:`lpvff.signals.held_steps`). ``--midpoint`` records the mean of the two limits at the
switch (what a plain trapezoid needs). ``--continuous`` simulates the whole record in one piece (no
junctions, about 7 minutes for 1e6 samples).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BOUNDS = (0.5, 1.0, 4.0, 16.0)
TS = 2e-3
SIGMA = 1e-7
WAYPOINTS = tuple(np.round(np.arange(0.2, 0.81, 0.1), 10))
EXPERIMENT_SAMPLES = 3000


def _sim(tr, ff, noise):
    from lpvff.studies.benchmark import BenchmarkSettings
    from lpvff.systems.simulation import simulate

    s = BenchmarkSettings()
    return simulate(tr, ff, controller=s.controller, Ts=TS, substeps=s.substeps, noise=noise)


def snap_record(n: int = 1_000_000, realisations: int = 24, seed: int = 0, dwell: float = 0.2,
                quiet: float = 0.15, bounds=(1.0, 4.0, 80.0, 2000.0), midpoint: bool = False) -> dict:
    """The continuous snap-feedforward record (columns t, r, rho, u, y) and how it was made."""
    from lpvff.model.paper import true_feedforwards
    from lpvff.systems.plant import TwoMassSpringDamper
    from lpvff.systems.trajectory import Bounds, multi_move

    rng = np.random.default_rng(seed)
    ff = true_feedforwards(TwoMassSpringDamper())["dynamic_lpv"]
    bounds = Bounds(*bounds)
    blocks, switches = {}, {}
    t0 = time.perf_counter()
    for a in WAYPOINTS:
        for b in WAYPOINTS:
            if a == b:
                continue
            tr = multi_move((a, b), bounds, Ts=TS, dwell=dwell)
            m = int(round(tr.duration / TS)) + 1
            noise = SIGMA * rng.standard_normal((realisations, m))
            # quiet for the last `quiet` s of the final rest: the state the noise drives decays before
            # the junction (else each junction restarts the plant's noise-driven velocity, a momentum
            # jump that leaves a ramp in w = iint u for the rest of the record)
            noise[:, m - int(round(quiet / TS)):] = 0.0
            d = _sim(tr, ff, noise)
            u_rec = d.u
            if midpoint:
                # at a snap switch (on the sample grid) record the mean of the force's two limits
                k = np.round((tr.breaks - tr.breaks[0]) / TS).astype(int)
                k = k[(k > 0) & (k < m - 1)]
                R = tr(d.t[k], 4, side="left")
                left = ff.force(R, R[:3])
                u_rec = d.u.copy()
                u_rec[:, k] -= (d.u_ff[k] - left) / 2
            # each block without its last sample: the next block starts there, at rest
            blocks[a, b] = (d.r[:-1], u_rec[:, :-1], d.y[:, :-1])
            switches[a, b] = len(tr.breaks) - 4    # snap switches inside the move
    sim_time = time.perf_counter() - t0
    r, u, y, used = [], [], [], {}
    pos, total, moves, nsw = WAYPOINTS[0], 0, 0, 0
    while total < n:
        nxt = WAYPOINTS[int(rng.integers(len(WAYPOINTS)))]
        if nxt == pos:
            continue
        k = used.get((pos, nxt), 0) % realisations
        used[pos, nxt] = k + 1
        br, bu, by = blocks[pos, nxt]
        r.append(br), u.append(bu[k]), y.append(by[k])
        total += br.size
        moves += 1
        nsw += switches[pos, nxt]
        pos = nxt
    r, u, y = (np.concatenate(x)[:n] for x in (r, u, y))
    reuse = max(used.values()) / realisations
    return {"t": TS * np.arange(n), "r": r, "rho": r.copy(), "u": u, "y": y,
            "info": f"{moves} moves, about {nsw} snap switches ({100 * nsw / n:.2f} per 100 samples); "
                    f"42 moves simulated with {realisations} noise realisations in {sim_time:.0f} s; "
                    f"a realisation is reused up to {reuse:.1f} times"}


def continuous_snap_record(n: int = 1_000_000, seed: int = 0, dwell: float = 0.2,
                           bounds=(1.0, 4.0, 80.0, 2000.0)) -> dict:
    """The snap-feedforward record simulated in one piece: the same random walk over the waypoints,
    one trajectory through all of them, one closed-loop simulation (no junctions; slow: one RK4
    loop over every sample)."""
    from lpvff.model.paper import true_feedforwards
    from lpvff.systems.plant import TwoMassSpringDamper
    from lpvff.systems.trajectory import Bounds, multi_move

    rng = np.random.default_rng(seed)
    ff = true_feedforwards(TwoMassSpringDamper())["dynamic_lpv"]
    bounds = Bounds(*bounds)
    one = {}            # samples of each move with its rest
    pos, total, points = WAYPOINTS[0], 0, [WAYPOINTS[0]]
    while total < 1.3 * n:          # the moves share their rests: 1.3 n of separate moves cover n
        nxt = WAYPOINTS[int(rng.integers(len(WAYPOINTS)))]
        if nxt == pos:
            continue
        if (pos, nxt) not in one:
            one[pos, nxt] = int(round(multi_move((pos, nxt), bounds, Ts=TS, dwell=dwell).duration / TS))
        total += one[pos, nxt]
        points.append(nxt)
        pos = nxt
    t0 = time.perf_counter()
    tr = multi_move(points, bounds, Ts=TS, dwell=dwell)
    m = int(round(tr.duration / TS)) + 1
    d = _sim(tr, ff, SIGMA * rng.standard_normal(m))
    sim_time = time.perf_counter() - t0
    nsw = len(tr.breaks)
    return {"t": TS * np.arange(n), "r": d.r[:n], "rho": d.r[:n].copy(), "u": d.u[:n], "y": d.y[:n],
            "info": f"{len(points) - 1} moves, about {nsw} breaks, simulated in one piece in {sim_time:.0f} s"}


def _experiment_trajectory():
    """The 0.2 -> 0.8 -> 0.2 m move of :func:`experiment_set`, its rests extended to 3000 samples."""
    from lpvff.systems.trajectory import Bounds, multi_move

    tr = multi_move((0.2, 0.8, 0.2), Bounds(*BOUNDS), Ts=TS, dwell=0.5)
    m0 = int(round(tr.duration / TS)) + 1
    dwell = 0.5 + ((EXPERIMENT_SAMPLES - m0) // 3) * TS   # three rests
    return multi_move((0.2, 0.8, 0.2), Bounds(*BOUNDS), Ts=TS, dwell=dwell)


def experiment_set(k: int = 333, seed: int = 7) -> dict:
    """``k`` closed-loop experiments of 3000 samples, independent noise, with an experiment column."""
    tr = _experiment_trajectory()
    m = int(round(tr.duration / TS)) + 1
    noise = SIGMA * np.random.default_rng(seed).standard_normal((k, m))
    d = _sim(tr, None, noise)
    return {"t": np.tile(d.t, k), "r": np.tile(d.r, k), "rho": np.tile(d.r, k),
            "u": d.u.reshape(-1), "y": d.y.reshape(-1), "experiment": np.repeat(np.arange(k), m),
            "info": f"{k} experiments of {m} samples"}


def write_folder(out, k: int = 33_333, base: int = 333, seed: int = 11) -> str:
    """``k`` experiments of the :func:`experiment_set` move, each with its own noise realisation.

    The closed loop is linear in the noise (the plant's stiffness follows the reference, not the
    noisy position), so the record of noise ``n`` is the noise-free record plus the response to
    ``n``. ``base`` experiments are simulated; experiment ``j`` of the folder is the noise-free record
    plus ``sum_i c_ji (d_i - d_0)`` with ``c_j`` a random unit vector, which is the record of the
    noise ``sum_i c_ji n_i``: white, of the same variance. Two experiments' noises correlate by
    ``c_j . c_j'``, about ``1 / sqrt(base)`` (6 % for 333). (Repeating the ``base`` realisations, as
    an earlier version did, lets the evidence count one realisation many times: the folder then
    rewards fitting its noise.)
    """
    cols = experiment_set(base)
    m = cols["t"].size // base
    tr_t, r = cols["t"][:m], cols["r"][:m]
    clean = _sim(_experiment_trajectory(), None, np.zeros((1, m)))
    dev = {c: cols[c].reshape(base, m) - getattr(clean, c)[0] for c in ("u", "y")}
    rng = np.random.default_rng(seed)
    n = k * m
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrs = {name: np.lib.format.open_memmap(out / f"{name}.npy", mode="w+",
                                           dtype=np.int64 if name == "experiment" else np.float64,
                                           shape=(n,))
            for name in ("t", "r", "rho", "u", "y", "experiment")}
    for e0 in range(0, k, base):
        e1 = min(k, e0 + base)
        a, b = e0 * m, e1 * m
        c = rng.standard_normal((e1 - e0, base))
        c /= np.linalg.norm(c, axis=1, keepdims=True)
        arrs["t"][a:b] = np.tile(tr_t, e1 - e0)
        arrs["r"][a:b] = arrs["rho"][a:b] = np.tile(r, e1 - e0)
        arrs["experiment"][a:b] = np.repeat(np.arange(e0, e1), m)
        for name in ("u", "y"):
            arrs[name][a:b] = (getattr(clean, name)[0] + c @ dev[name]).reshape(-1)
    for arr in arrs.values():
        arr.flush()
    del arrs
    return f"{k} experiments of {m} samples = {n} rows in {out} (noise mixed from {base} realisations)"


def theta_error(json_path) -> float:
    from lpvff.systems.plant import TwoMassSpringDamper

    res = json.loads(Path(json_path).read_text())
    rho = np.asarray(res["rho"])
    true = TwoMassSpringDamper().theta_snap(rho)
    return float(np.max(np.abs(np.asarray(res["theta"]["snap"]) - true)) / np.max(np.abs(true)))


def time_identify(data, extra=(), env=()) -> dict:
    """One identify process under /usr/bin/time -v: wall [s], peak RSS [MB], exit code, stderr."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "model.json"
        environ = dict(os.environ)
        for kv in env:
            key, _, value = kv.partition("=")
            if value == "":
                environ.pop(key, None)
            else:
                environ[key] = value
        cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "lpvff", "identify", str(data),
               "--json", str(out), "--quiet", *extra]
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=environ, cwd=ROOT)
        wall = time.perf_counter() - t0
        rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
        cpu = sum(float(m) for m in re.findall(r"(?:User|System) time \(seconds\): ([\d.]+)", p.stderr))
        err = theta_error(out) if p.returncode == 0 else None
        made = json.loads(out.read_text()) if p.returncode == 0 else {}
        method = made.get("method", {})
        lines = [ln for ln in p.stderr.splitlines() if not ln.startswith("\t")
                 and "Command being timed" not in ln]
        return {"wall": wall, "cpu": cpu, "rss_mb": int(rss.group(1)) / 1024 if rss else None,
                "rc": p.returncode, "theta_snap_error": err, "load": load,
                "samples": method.get("samples"), "experiments": method.get("experiments"),
                "stderr": "\n".join(lines), "stdout": p.stdout}


REPORT_CASES = (
    ("snap", "continuous 1e6-sample snap record", ()),
    ("snap", "continuous 1e6-sample snap record, increments noise model", ("--noise-model", "increments")),
    ("experiments", "333 x 3000-sample experiments in one file", ()),
    ("folder7", "1e7 samples: 3,333 experiments from a folder", ()),
    ("folder7", "1e7 samples: 3,333 experiments from a folder, --workers 2", ("--workers", "2")),
    ("folder8", "1e8 samples: 33,333 experiments from a folder", ()),
)


def report(out, paths: dict) -> dict:
    """Every case of :data:`REPORT_CASES` whose data are given, one identify process each; written to ``out``
    (what appendix A1 shows)."""
    import platform

    rows = []
    for key, what, flags in REPORT_CASES:
        if not paths.get(key):
            continue
        r = time_identify(paths[key], flags)
        summary = r["stdout"].splitlines()
        rows.append({"case": what, "flags": " ".join(flags), "samples": r["samples"],
                     "experiments": r["experiments"], "wall_s": round(r["wall"], 2),
                     "cpu_s": round(r["cpu"], 2), "peak_mib": round(r["rss_mb"]), "exit": r["rc"],
                     "theta_snap_error": r["theta_snap_error"], "load": round(r["load"], 2),
                     "processing": next((ln.strip() for ln in summary if "processing:" in ln), ""),
                     "batches": next((ln.strip() for ln in summary if "in batches:" in ln), "")})
        print(f"{what}: wall {r['wall']:.2f} s, peak {r['rss_mb']:.0f} MiB, theta_snap error "
              f"{r['theta_snap_error']}", flush=True)
    # the fixed cost of every identify process: the interpreter and the imports (best of three)
    startup = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import lpvff.cli.main, scipy.signal"], cwd=ROOT, check=True)
        startup.append(time.perf_counter() - t0)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    res = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
           "lpvff_commit": commit.stdout.strip() or None, "date": time.strftime("%Y-%m-%d"),
           "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS", "unset"),
           "startup_s": round(min(startup), 2), "rows": rows}
    Path(out).write_text(json.dumps(res, indent=1) + "\n")
    return res


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("snap", "experiments", "folder", "time", "theta", "report"))
    ap.add_argument("path")
    ap.add_argument("--n", type=float, default=1e6)
    ap.add_argument("--k", type=int, default=None)
    ap.add_argument("--realisations", type=int, default=24)
    ap.add_argument("--continuous", action="store_true",
                    help="snap: simulate the whole record in one piece (no junctions; slow)")
    ap.add_argument("--midpoint", action="store_true",
                    help="snap: record the mean of the two limits of u at each switch (see the docstring)")
    for key in ("snap", "experiments", "folder7", "folder8"):
        ap.add_argument(f"--{key}", default=None, help=f"report: the {key} data")
    ap.add_argument("--env", action="append", default=[],
                    help="NAME=VALUE for the timed process (NAME= unsets it)")
    a, rest = ap.parse_known_args(argv)   # unknown flags go to identify
    from lpvff.data.io import save_record

    if a.what == "snap":
        cols = (continuous_snap_record(int(a.n)) if a.continuous else
                snap_record(int(a.n), a.realisations, midpoint=a.midpoint))
        info = cols.pop("info")
        save_record(a.path, cols)
        print(f"wrote {a.path}: {cols['t'].size} samples; {info}")
    elif a.what == "experiments":
        cols = experiment_set(a.k or 333)
        info = cols.pop("info")
        save_record(a.path, cols)
        print(f"wrote {a.path}: {info}")
    elif a.what == "folder":
        print("wrote " + write_folder(a.path, a.k or 33_333))
    elif a.what == "report":
        report(a.path, {k: getattr(a, k) for k in ("snap", "experiments", "folder7", "folder8")})
    elif a.what == "theta":
        print(f"theta_snap error {theta_error(a.path):.3g}")
    else:
        extra = [x for x in rest if x != "--"]
        r = time_identify(a.path, extra, a.env)
        err = r["theta_snap_error"]
        print(f"identify {a.path} {' '.join(extra)} [{' '.join(a.env) or 'environment as is'}]: "
              f"exit {r['rc']}, wall {r['wall']:.2f} s, CPU {r['cpu']:.2f} s, peak RSS {r['rss_mb']:.0f} MB, theta_snap "
              f"error {'n/a' if err is None else f'{err:.3g}'} (load {r['load']:.2f})")
        if r["stderr"].strip():
            print(r["stderr"].strip())


if __name__ == "__main__":
    main()
