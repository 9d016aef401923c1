"""Where the measured data sets are: found on this machine, or fetched from their public source.

Two measured data sets are used by the book and the tests.  Neither is part of this repository;
this module is the one place that knows where to find them.

``emps``
    The EMPS positioning axis (Janot, Gautier & Brunot, 2019; the Nonlinear System Identification
    Benchmarks): ``DATA_EMPS.mat`` (estimation) and ``DATA_EMPS_PULSES.mat`` (validation).
    Fetched, when nowhere else, by the ``nonlinear-benchmarks`` package into its own cache.
``robot``
    A six-axis industrial robot, three 10-s runs (J. Weigand, J. Ulmen, A. Janot, M. Ruskowski,
    github.com/JonasWeigand/Robot_Identification, MIT licence): ``run_A.mat``, ``run_B.mat``,
    ``run_C.mat``.  Fetched, when nowhere else, with ``pooch`` from the source repository at the
    fixed commit :data:`ROBOT_COMMIT`, each file checked against its md5 sum.

Where a data set is looked for, in this order (the first folder holding every file wins):

1. the ``directory`` argument;
2. the data set's own environment variable (``LPVFF_EMPS_DIR``, ``LPVFF_ROBOT_DATA``);
3. ``$LPVFF_DATA/<name>`` (a folder laid out like ``shared/data``);
4. ``shared/data/<name>`` beside the repository (the offline mirror next to a checkout);
5. the download cache (``$LPVFF_CACHE``, else the user cache folder ``lpvff``; for EMPS the
   ``nonlinear-benchmarks`` cache in the home folder);
6. a download from the public source, unless ``LPVFF_OFFLINE`` is set.

When none of these works, :class:`~lpvff.errors.DataError` says in one line what was looked for
and where the data come from.  ``LPVFF_ROBOT_URL`` replaces the robot files' base address (a
mirror of the source repository's raw files at that commit).
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path
from urllib.parse import quote

from lpvff.data.io import Record
from lpvff.errors import DataError

__all__ = ["EMPS_FILES", "ROBOT_FILES", "ROBOT_COMMIT", "emps_paths", "load_emps", "robot_paths",
           "robot_path", "describe"]

EMPS_FILES = {"estimation": "DATA_EMPS.mat", "validation": "DATA_EMPS_PULSES.mat"}
"""The two EMPS recordings by role."""

ROBOT_REPOSITORY = "JonasWeigand/Robot_Identification"
ROBOT_COMMIT = "9e403c07d9dadbb391a9f3921e8d219f714636a8"
"""The source repository's commit the robot recordings are fetched from (2021-04-08)."""

ROBOT_FILES = {
    # run: (file name here, path in the source repository, md5 of the file)
    "A": ("run_A.mat", "data/recorded_trajectories/2020-10-21 10s FF A 08ms/data.mat",
          "0b24cbb3e9f913d894c5b5df77f601de"),
    "B": ("run_B.mat", "data/recorded_trajectories/2020-10-21 10s FF B 08ms/data.mat",
          "6258a9cb0e98aa0f590072f1d5570a34"),
    "C": ("run_C.mat", "data/recorded_trajectories/2020-10-21 10s FF C 08ms/data.mat",
          "23dc521bb06eef09af16df3dfaa24c00"),
}
"""The three robot runs: local file name, path in the source repository, md5."""

_ENV = {"emps": "LPVFF_EMPS_DIR", "robot": "LPVFF_ROBOT_DATA"}
_SOURCE = {
    "emps": "the EMPS benchmark (package nonlinear-benchmarks; Janot, Gautier & Brunot 2019)",
    "robot": f"github.com/{ROBOT_REPOSITORY} at commit {ROBOT_COMMIT[:7]} (MIT licence)",
}
_FILES = {"emps": list(EMPS_FILES.values()), "robot": [f for f, _, _ in ROBOT_FILES.values()]}


def _offline() -> bool:
    return os.environ.get("LPVFF_OFFLINE", "").strip().lower() not in ("", "0", "false", "no")


def _mirror(name: str) -> Path:
    """``shared/data/<name>`` beside the repository that holds this package."""
    root = Path(__file__).resolve().parent
    while (root / "__init__.py").exists():        # up to the folder that holds the package
        root = root.parent
    return root.parent / "shared" / "data" / name


def _cache() -> Path:
    """The download cache: ``$LPVFF_CACHE``, else the user cache folder ``lpvff`` (where
    ``pooch.os_cache("lpvff")`` puts it; found without importing pooch, whose import loads tqdm)."""
    if os.environ.get("LPVFF_CACHE"):
        return Path(os.environ["LPVFF_CACHE"]).expanduser()
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "lpvff"
    if sys.platform == "win32":
        return Path(os.environ.get("LOCALAPPDATA") or Path.home()) / "lpvff" / "Cache"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "lpvff"


def _folders(name: str, directory) -> list[tuple[str, Path]]:
    """The folders to look in, each with the reason it is looked in."""
    out = []
    if directory is not None:
        out.append(("the folder given", Path(directory).expanduser()))
    env = os.environ.get(_ENV[name])
    if env:
        out.append((f"${_ENV[name]}", Path(env).expanduser()))
    if os.environ.get("LPVFF_DATA"):
        out.append(("$LPVFF_DATA", Path(os.environ["LPVFF_DATA"]).expanduser() / name))
    out.append(("the shared/data mirror beside the repository", _mirror(name)))
    out.append(("the download cache", _cache() / name))
    if name == "emps":
        out.append(("the nonlinear-benchmarks cache", Path.home() / ".nonlinear_benchmarks" / "EMPS"))
    return out


def _short(exc: BaseException, limit: int = 120) -> str:
    """The first line of an exception's text, cut to ``limit`` characters."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _md5(path: Path) -> str:
    h = hashlib.md5()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _find(name: str, directory) -> Path | None:
    for _, folder in _folders(name, directory):
        if all((folder / f).is_file() for f in _FILES[name]):
            return folder
    return None


def _not_found(name: str, directory, why: str) -> DataError:
    looked = ", ".join(reason for reason, _ in _folders(name, directory))
    return DataError(f"{name} data not found (looked in: {looked}; {why}); the data come from "
                     f"{_SOURCE[name]}: set {_ENV[name]} to a folder holding "
                     f"{', '.join(_FILES[name])}")


def _check_robot(folder: Path) -> None:
    for run, (fname, _, md5) in ROBOT_FILES.items():
        got = _md5(folder / fname)
        if got != md5:
            raise DataError(f"robot run {run}: {folder / fname} has md5 {got}, the source's file "
                            f"has {md5} (a different or damaged file)")


def robot_paths(directory=None, fetch: bool | None = None) -> dict[str, Path]:
    """Paths of the robot runs ``{"A": ..., "B": ..., "C": ...}``, found or fetched (module doc).

    Each file is checked against the source's md5 sum.  ``fetch=False`` never downloads;
    the default downloads unless ``LPVFF_OFFLINE`` is set.
    """
    folder = _find("robot", directory)
    if folder is None:
        fetch = (not _offline()) if fetch is None else fetch
        if not fetch:
            raise _not_found("robot", directory, "fetching is off (LPVFF_OFFLINE)")
        folder = _fetch_robot()
    _check_robot(folder)
    return {run: folder / fname for run, (fname, _, _) in ROBOT_FILES.items()}


def robot_path(run: str, directory=None) -> Path:
    """Path of one robot run ("A", "B" or "C")."""
    if run not in ROBOT_FILES:
        raise DataError(f"robot run must be one of {', '.join(ROBOT_FILES)}, got {run!r}")
    return robot_paths(directory)[run]


def _fetch_robot() -> Path:
    try:
        import pooch
    except ImportError:
        raise _not_found("robot", None, "and the package pooch, which fetches it, is not "
                         "installed") from None
    base = os.environ.get("LPVFF_ROBOT_URL") or (
        f"https://raw.githubusercontent.com/{ROBOT_REPOSITORY}/{ROBOT_COMMIT}/")
    folder = _cache() / "robot"
    pooch.get_logger().setLevel("WARNING")     # no "Downloading ..." line per file
    for run, (fname, source_path, md5) in ROBOT_FILES.items():
        url = base.rstrip("/") + "/" + quote(source_path)
        try:
            pooch.retrieve(url, known_hash=f"md5:{md5}", fname=fname, path=folder,
                           progressbar=False)
        except Exception as exc:  # noqa: BLE001 - any failure is reported as one line
            raise _not_found("robot", None, f"fetching run {run} failed: "
                             f"{_short(exc)}") from None
    return folder


def emps_paths(directory=None, fetch: bool | None = None) -> dict[str, Path]:
    """Paths of the two EMPS files ``{"estimation": ..., "validation": ...}`` (module doc)."""
    folder = _find("emps", directory)
    if folder is not None:
        return {role: folder / f for role, f in EMPS_FILES.items()}
    fetch = (not _offline()) if fetch is None else fetch
    if not fetch:
        raise _not_found("emps", directory, "fetching is off (LPVFF_OFFLINE)")
    try:
        import nonlinear_benchmarks
        locs = nonlinear_benchmarks.EMPS(data_file_locations=True)
    except Exception as exc:  # noqa: BLE001 - any failure is reported as one line
        raise _not_found("emps", directory, f"fetching it failed: {_short(exc)}") from None
    locs = [Path(p) for p in (locs if isinstance(locs, (list, tuple)) else [locs])]
    out = {}
    for role, f in EMPS_FILES.items():
        hit = [p for p in locs if p.name == f]
        if not hit:
            raise _not_found("emps", directory, f"the download holds no {f}")
        out[role] = hit[0]
    return out


def load_emps(which: str = "estimation", directory=None) -> Record:
    """An EMPS recording as a :class:`~lpvff.data.io.Record`: u = gtau * vir [N], y = rho = qm, r = qg."""
    if which not in EMPS_FILES:
        raise DataError(f"which must be 'estimation' or 'validation', got {which!r}")
    import numpy as np
    import scipy.io as sio

    path = emps_paths(directory)[which]
    d = sio.loadmat(path)

    def get(key):
        return np.asarray(d[key], float).ravel()

    u = float(get("gtau")[0]) * get("vir")
    return Record(t=get("t"), r=get("qg"), rho=get("qm"), u=u, y=get("qm"), source=str(path))


def describe(name: str) -> str:
    """One line: where a data set comes from (for captions and messages)."""
    if name not in _SOURCE:
        raise DataError(f"unknown data set {name!r}: 'emps' or 'robot'")
    return _SOURCE[name]
