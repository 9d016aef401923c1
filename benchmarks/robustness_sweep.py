"""Run the robustness sweep of book chapter 5 and store its rows as JSON.

    OPENBLAS_NUM_THREADS=1 python benchmarks/robustness_sweep.py book/data/05_robustness.json

Chapter 5 renders its table from that file (the sweep takes a few minutes, too long for the
book's execution) and re-runs two of its cases live to show that the stored rows are current.
"""
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # this checkout's lpvff

from lpvff.studies.robustness import robustness_sweep

if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "05_robustness.json"
    t0 = time.time()
    rows = robustness_sweep()
    for r in rows:
        r["effects"] = list(r["effects"])
    with open(out, "w") as f:
        json.dump({"rows": rows, "seconds": round(time.time() - t0, 1)}, f, indent=1)
    print(f"{len(rows)} cases in {time.time() - t0:.0f} s -> {out}")
