"""Execute every chapter notebook once and record its wall-clock time.

    python benchmarks/notebook_times.py            # writes book/notebook_times.json
    python benchmarks/notebook_times.py --inplace  # the same, and stores the fresh outputs in book/
    python benchmarks/notebook_times.py --inplace 03_kernel_estimator 07_robot
                                                   # only these (book/notebook_times.json untouched)

Each notebook runs in a fresh kernel, from the book/ folder as working directory, the way nbval
runs them: in a temporary copy of the repository (the stored outputs are not touched), or with
``--inplace`` in the repository itself, writing the executed notebook back (how the stored outputs
are refreshed after a change of the code).  Wall time, the process tree's CPU time and the
machine's load average are recorded: on a shared machine the wall time alone says little.  The
appendix "Reproducibility" shows the table (execute it last: it reads the table).
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
BOOK = ROOT / "book"


def chapters() -> list[Path]:
    import yaml

    toc = yaml.safe_load((ROOT / "_toc.yml").read_text())
    files = [c["file"] for part in toc["parts"] for c in part["chapters"]]
    return [ROOT / f"{f}.ipynb" for f in files if (ROOT / f"{f}.ipynb").exists()]


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def time_notebook(path: Path, inplace: bool = False) -> tuple[float, float]:
    nb = nbformat.read(path, as_version=4)
    if inplace:
        client = NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(BOOK)}})
        start, cpu = time.perf_counter(), _cpu()
        client.execute()
        wall = time.perf_counter() - start
        nbformat.write(nb, path)
        return wall, _cpu() - cpu
    with tempfile.TemporaryDirectory() as tmp:
        # figures are written relative to book/: run in a copy of the repository so nothing is
        # overwritten (chapters also read ../benchmarks and ../_toc.yml)
        repo = Path(tmp) / "repo"
        shutil.copytree(ROOT, repo, ignore=shutil.ignore_patterns("_build", ".git", "*.ipynb_checkpoints",
                                                                  "__pycache__", ".pytest_cache"))
        work = repo / "book"
        client = NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(work)}})
        start, cpu = time.perf_counter(), _cpu()
        client.execute()
        return time.perf_counter() - start, _cpu() - cpu


def main() -> None:
    import sys

    inplace = "--inplace" in sys.argv[1:]
    only = [a.removesuffix(".ipynb").split("/")[-1] for a in sys.argv[1:] if not a.startswith("--")]
    unknown = sorted(set(only) - {p.stem for p in chapters()})
    if unknown:
        raise SystemExit(f"not a chapter of the book: {', '.join(unknown)}")
    rows = []
    for path in chapters():
        if path.stem == "a2_reproducibility" and not only or only and path.stem not in only:
            continue
        load = os.getloadavg()[0]
        seconds, cpu = time_notebook(path, inplace)
        rows.append({"notebook": path.name, "seconds": round(seconds, 1), "cpu_seconds": round(cpu, 1),
                     "load_average": round(load, 2)})
        print(f"{path.name:32s} {seconds:7.1f} s wall, {cpu:7.1f} s CPU (load {load:.1f})", flush=True)
    total = sum(r["seconds"] for r in rows)
    cpu_total = sum(r["cpu_seconds"] for r in rows)
    print(f"{'total':32s} {total:7.1f} s wall, {cpu_total:7.1f} s CPU")
    if only:
        return
    out = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                       "platform": platform.platform()},
           "notebooks": rows, "total_seconds": round(total, 1), "total_cpu_seconds": round(cpu_total, 1)}
    (BOOK / "notebook_times.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
