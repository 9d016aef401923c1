"""Time ``python -m lpvff diagnose`` on a clean closed-loop record of many moves (issue 11 point 2).

    OPENBLAS_NUM_THREADS=1 python benchmarks/diagnose_scale.py [N ...]     # default 1e5 1e6

Simulates one record of many random moves at Ts = 1 ms (feedback only, measurement noise 1e-7 m,
no undeclared effect), writes it as .npz to a temporary folder, runs the command line on its
first N samples under ``/usr/bin/time -v`` and prints wall time, CPU time, peak memory and the
effects named (they must all be "none"). The machine's load average is printed alongside.
"""
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))                  # this checkout's lpvff

from lpvff.systems.simulation import simulate          # noqa: E402
from lpvff.systems.trajectory import Bounds, multi_move  # noqa: E402


def record(n_max: int, seed: int = 3) -> dict:
    rng = np.random.default_rng(seed)
    Ts, wp = 1e-3, [0.2]
    while True:                                  # ~2 s per move: add moves until n_max samples
        wp.extend(float(x) for x in rng.uniform(0.05, 0.95, 20))
        traj = multi_move(wp, Bounds(0.5, 1, 4, 16), Ts=Ts, dwell=0.2)
        if traj.duration / Ts + 1 >= n_max:
            break
    n = int(round(traj.duration / Ts)) + 1
    data = simulate(traj, Ts=Ts, substeps=2, noise=1e-7 * np.random.default_rng(7).standard_normal(n))
    return {k: np.asarray(v) for k, v in data.as_columns().items()}


def main(sizes):
    cols = record(max(sizes))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            path, out = os.path.join(tmp, f"r{n}.npz"), os.path.join(tmp, f"r{n}.json")
            np.savez(path, **{k: v[:n] for k, v in cols.items()})
            proc = subprocess.run(["/usr/bin/time", "-v", sys.executable, "-m", "lpvff", "diagnose", path,
                                   "--json", out], cwd=ROOT, env=env, capture_output=True, text=True)
            t = proc.stderr
            get = lambda key: re.search(rf"{key}: (.*)", t).group(1).strip()  # noqa: E731
            wall = get(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\)")
            cpu = float(get("User time \\(seconds\\)")) + float(get("System time \\(seconds\\)"))
            mem = int(get("Maximum resident set size \\(kbytes\\)")) / 1024
            effects = json.load(open(out))["effects"] if proc.returncode == 0 else f"exit {proc.returncode}"
            print(f"N = {n:>9d}: wall {wall}, CPU {cpu:.1f} s, peak {mem:.0f} MB, effects {effects or 'none'}, "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main([int(float(a)) for a in sys.argv[1:]] or [100_000, 1_000_000])
