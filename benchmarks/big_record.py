"""Identify a record larger than memory: a folder of ``.npy`` columns reduced block by block.

    OPENBLAS_NUM_THREADS=1 python benchmarks/big_record.py write FOLDER --n 1e8   # 4 GB of columns
    OPENBLAS_NUM_THREADS=1 /usr/bin/time -v python benchmarks/big_record.py identify FOLDER

``write`` makes the constructed record of ``benchmarks/scaling.py`` (smooth moves between random
waypoints, ``u`` the exact input of the c = 0 plant plus white force noise, ``r = rho = y``) at
1 kHz, ``n`` samples (1e8: 28 h), as the columns ``t, r, rho, u, y`` of a folder (one ``.npy``
file each), written block by block through ``np.lib.format.open_memmap``; with ``--tile REC.npz``
it repeats a record instead (e.g. a simulated closed-loop record of many moves that starts and
ends at rest at the same position).  Note that over hours the white force noise of the
constructed record, integrated twice into ``w``, is a random walk far larger than the snap term
(``1e-7 t^1.5`` against ``4e-5``): Procedure 1 on every sample assumes white equation error, so
long constructed records are not identifiable that way; the tiled clean closed-loop record is.

``identify`` is Procedure 1 on every sample (``identify(..., method="raw")``) in bounded memory:
the columns are opened with ``np.load(mmap_mode="r")`` and read ``--block`` rows at a time.  The
double integral ``w`` and the regressors (``int(y - y0)``, ``y - y0``, ``y''``) are computed per
block, carrying the running integrals across blocks and overlapping one sample for the central
differences, so they equal :func:`lpvff.signals.double_integral` and
:func:`lpvff.identification.identify.paper_regressors` of the whole record up to round-off.  Pass 1 keeps an
evenly strided subsample (``--subsample`` samples) and tunes the hyperparameters on it, which fixes
the Hilbert basis; pass 2 reduces every sample into :class:`lpvff.gp.estimator.WeightStatistics`; the
hyperparameters are then re-tuned on the statistics of all samples
(:meth:`lpvff.gp.estimator.KernelEstimator.fit_statistics`).  If the tuned length scale has moved so far
that the basis no longer suits it, pass 2 is repeated with the new basis (at most twice).  Memory is
O(block + subsample), independent of N.  The run prints wall time, passes, the theta_snap error
against the truth and the peak resident memory (``resource.getrusage``).

The same reduction maps onto a cluster: each block's statistics are independent (the running
integrals are a prefix scan of per-block sums), and :meth:`WeightStatistics.merge` combines them in
any order, e.g. as a ``dask`` tree reduction.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
COLUMNS = ("t", "r", "rho", "u", "y")


def _scaling():
    spec = importlib.util.spec_from_file_location("scaling", HERE / "scaling.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ----------------------------------------------------------------- write
def write(folder, n: int, Ts: float = 1e-3, block: int = 2**20, seed: int = 0, tile=None) -> None:
    sc = _scaling()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    duration = (n - 1) * Ts
    files = {c: np.lib.format.open_memmap(folder / f"{c}.npy", mode="w+", dtype=float, shape=(n,)) for c in COLUMNS}
    if tile is not None:
        # repeat a record that starts and ends at rest at the same position (its last sample is its
        # first one again): the copies join continuously, with the loop at rest at each junction
        src = np.load(tile)
        one = {c: np.asarray(src[c], dtype=float)[:-1] for c in ("r", "rho", "u", "y")}
        m = one["u"].size
        Ts = float(src["t"][1] - src["t"][0])
        for a in range(0, n, block):
            b = min(n, a + block)
            k = np.arange(a, b)
            files["t"][a:b] = Ts * k
            for c, x in one.items():
                files[c][a:b] = x[k % m]
            print(f"\rwrote {b}/{n}", end="", file=sys.stderr, flush=True)
        for f in files.values():
            f.flush()
        print(file=sys.stderr)
        return
    for a in range(0, n, block):
        b = min(n, a + block)
        t = Ts * np.arange(a, b)
        R = sc.reference(t, duration, seed)
        u = sc.exact_force(R) + sc.FORCE_NOISE / np.sqrt(Ts) * np.random.default_rng([seed + 1, a]).standard_normal(b - a)
        for c, x in (("t", t), ("r", R[0]), ("rho", R[0]), ("u", u), ("y", R[0])):
            files[c][a:b] = x
        print(f"\rwrote {b}/{n}", end="", file=sys.stderr, flush=True)
    for f in files.values():
        f.flush()
    print(file=sys.stderr)


# -------------------------------------------------------------- streaming
class Columns:
    """The folder's ``.npy`` columns, read a block at a time through ``np.load(mmap_mode="r")``.

    Each read maps the file, copies the rows and drops the map again: pages of a map that stays
    open count towards the process's resident memory once touched (up to the whole 4 GB folder),
    while a copied block is all that stays in memory here.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.n = int(np.load(self.folder / "t.npy", mmap_mode="r").shape[0])

    def read(self, name, a, b) -> np.ndarray:
        m = np.load(self.folder / f"{name}.npy", mmap_mode="r")
        out = np.array(m[a:b], dtype=float)
        del m
        return out


class _Running:
    """Cumulative trapezoidal integral over consecutive blocks (lpvff.signals.integral, continued)."""

    def __init__(self, Ts):
        self.Ts, self.last_x, self.last_I = Ts, None, 0.0

    def __call__(self, x):
        if self.last_x is None:
            out = np.empty(x.size)
            out[0] = 0.0
            out[1:] = np.cumsum(self.Ts * (x[:-1] + x[1:]) / 2)
        else:
            ext = np.concatenate([[self.last_x], x])
            out = self.last_I + np.cumsum(self.Ts * (ext[:-1] + ext[1:]) / 2)
        self.last_x, self.last_I = float(x[-1]), float(out[-1])
        return out


def blocks(cols, block: int):
    """Yield ``(rows, rho, regressors, w)`` block by block from the :class:`Columns` ``cols``."""
    N = cols.n
    Ts = float((cols.read("t", N - 1, N)[0] - cols.read("t", 0, 1)[0]) / (N - 1))
    c = Ts**2 / 12
    u0, y0 = float(cols.read("u", 0, 1)[0]), float(cols.read("y", 0, 1)[0])
    I_u, I_wd, I_y = _Running(Ts), _Running(Ts), _Running(Ts)
    du0 = None
    for a in range(0, N, block):
        b = min(N, a + block)
        lo, hi = max(0, a - 1), min(N, b + 1)
        u_ext = cols.read("u", lo, hi)
        y_ext = cols.read("y", lo, hi)
        cut = slice(a - lo, u_ext.size - (hi - b))
        du = np.gradient(u_ext, Ts, edge_order=2)[cut]
        d2 = np.empty(y_ext.size)
        d2[1:-1] = (y_ext[2:] - 2 * y_ext[1:-1] + y_ext[:-2]) / Ts**2
        if lo == 0:
            d2[0] = (2 * y_ext[0] - 5 * y_ext[1] + 4 * y_ext[2] - y_ext[3]) / Ts**2
        if hi == N:
            d2[-1] = (2 * y_ext[-1] - 5 * y_ext[-2] + 4 * y_ext[-3] - y_ext[-4]) / Ts**2
        u, y = u_ext[cut], y_ext[cut]
        if du0 is None:
            du0 = float(du[0])
        wd = I_u(u) - c * (du - du0)
        w = I_wd(wd) - c * (u - u0)
        reg = {"velocity": I_y(y - y0), "acceleration": y - y0, "snap": d2[cut]}
        yield slice(a, b), cols.read("rho", a, b), reg, w


# -------------------------------------------------------------- identify
def identify(folder, block: int = 2**20, subsample: int = 200000, accuracy: float = 2.0) -> dict:
    from lpvff.gp.basis import HilbertBasis
    from lpvff.gp.estimator import KernelEstimator, WeightStatistics
    from lpvff.identification.identify import default_kernels
    from lpvff.gp.kernels import ConstantKernel
    from lpvff.systems.plant import TwoMassSpringDamper

    t0 = time.perf_counter()
    folder = Path(folder)
    cols = Columns(folder)
    N = cols.n
    q = max(1, N // subsample)
    # pass 1: the strided subsample (and the rho range)
    keep = {"rho": [], "w": [], "velocity": [], "acceleration": [], "snap": []}
    lo, hi = np.inf, -np.inf
    for rows, rho, reg, w in blocks(cols, block):
        sel = slice((-rows.start) % q, None, q)
        keep["rho"].append(rho[sel].copy()), keep["w"].append(w[sel].copy())   # copies: a view would
        for k, v in reg.items():                                               # keep the whole block
            keep[k].append(v[sel].copy())
        lo, hi = min(lo, rho.min()), max(hi, rho.max())
    keep = {k: np.concatenate(v) for k, v in keep.items()}
    rr = np.array([lo, hi])
    kernels = default_kernels(rr)
    warm = KernelEstimator(dict(kernels), solver="scalable", noise_variance=1e-6, accuracy=accuracy)
    warm.fit(keep["rho"], {k: keep[k] for k in ("velocity", "acceleration", "snap")}, keep["w"])
    t_pass1 = time.perf_counter() - t0
    print(f"pass 1 (subsample of {keep['w'].size}): {t_pass1:.1f} s, snap length scale "
          f"{warm.kernels_['snap'].length_scale:.3g}", file=sys.stderr, flush=True)
    # pass 2: statistics of every sample with the subsample's basis, then tune on them
    start, basis, passes = dict(warm.kernels_), warm._block("snap").basis, 1
    for _ in range(3):
        bases = {name: (None if isinstance(k, ConstantKernel) else basis) for name, k in kernels.items()}
        st = None
        for rows, rho, reg, w in blocks(cols, block):
            part = WeightStatistics.from_samples(rho, reg, w, bases)
            st = part if st is None else _add(st, part)
        passes += 1
        # start from the subsample's tuning (its variances are in the subsample's units: close)
        est = KernelEstimator(dict(start), solver="scalable", noise_variance=warm.noise_variance_,
                              accuracy=accuracy).fit_statistics(st)
        if est.basis_note_ is None:
            break
        start = dict(est.kernels_)
        basis = HilbertBasis.for_data(rr, est.kernels_["snap"].length_scale, accuracy=accuracy)
        print(f"  basis refitted for length scale {est.kernels_['snap'].length_scale:.3g}", file=sys.stderr)
    wall = time.perf_counter() - t0
    grid = np.linspace(lo, hi, 101)
    truth = TwoMassSpringDamper().theta_snap(grid)
    err = float(np.max(np.abs(est.predict("snap", grid) - truth)) / np.max(truth))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return dict(n=int(N), block=block, passes=passes, wall_seconds=wall, pass1_seconds=t_pass1,
                peak_bytes=int(peak), theta_snap_error=err, hyperparameters=est.hyperparameters(),
                theta_acceleration=float(est.predict("acceleration", grid[:1])[0]),
                basis_note=est.basis_note_, load=float(os.getloadavg()[0]))


def _add(a, b):
    """Statistics of the rows of ``a`` and then ``b`` (sums of squares and ranges added as well)."""
    return a.merge(b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("write")
    p.add_argument("folder")
    p.add_argument("--n", type=float, default=1e8)
    p.add_argument("--tile", default=None, help="an .npz record (t, r, rho, u, y) to repeat instead of constructing one")
    p = sub.add_parser("identify")
    p.add_argument("folder")
    p.add_argument("--block", type=int, default=2**20)
    p.add_argument("--subsample", type=int, default=200000)
    args = ap.parse_args(argv)
    if args.cmd == "write":
        write(args.folder, int(args.n), tile=args.tile)
        return 0
    r = identify(args.folder, args.block, args.subsample)
    print(f"N = {r['n']}: {r['wall_seconds']:.1f} s wall ({r['passes']} passes over the data, pass 1 "
          f"{r['pass1_seconds']:.1f} s), peak {r['peak_bytes'] / 2**20:.0f} MiB, theta_snap error "
          f"{r['theta_snap_error']:.2e}, theta_acceleration {r['theta_acceleration']:.6g}, "
          f"basis M = {r['hyperparameters'].get('snap_basis_functions')}, load {r['load']:.1f}")
    print(r["hyperparameters"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
