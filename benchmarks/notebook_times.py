"""Execute every chapter notebook once and record its wall-clock time.

    python benchmarks/notebook_times.py          # writes book/notebook_times.json

Each notebook runs in a fresh kernel in a temporary copy of the repository (the stored
outputs in book/ are not touched), from the book/ folder as working directory, the way
nbval runs them.  The appendix "Reproducibility" shows the table.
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


def time_notebook(path: Path) -> float:
    nb = nbformat.read(path, as_version=4)
    with tempfile.TemporaryDirectory() as tmp:
        # figures are written relative to book/: run in a copy of the repository so nothing is
        # overwritten (chapters also read ../benchmarks and ../_toc.yml)
        repo = Path(tmp) / "repo"
        shutil.copytree(ROOT, repo, ignore=shutil.ignore_patterns("_build", ".git", "*.ipynb_checkpoints",
                                                                  "__pycache__", ".pytest_cache"))
        work = repo / "book"
        client = NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(work)}})
        start = time.perf_counter()
        client.execute()
        return time.perf_counter() - start


def main() -> None:
    rows = []
    for path in chapters():
        if path.stem == "a2_reproducibility":
            continue
        seconds = time_notebook(path)
        rows.append({"notebook": path.name, "seconds": round(seconds, 1)})
        print(f"{path.name:32s} {seconds:7.1f} s", flush=True)
    total = sum(r["seconds"] for r in rows)
    print(f"{'total':32s} {total:7.1f} s")
    out = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                       "platform": platform.platform()},
           "notebooks": rows, "total_seconds": round(total, 1)}
    (BOOK / "notebook_times.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
