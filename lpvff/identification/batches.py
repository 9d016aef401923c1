"""Identification of a record too long to hold in memory: in batches of whole experiments (issue 18).

:func:`~lpvff.identification.identify.identify` holds every fitted row of ``w`` and of the
regressors, and the command screens the whole record first: on 1e8 samples (33,333 experiments of
3000 samples) that is 22 GB. Here no more than a batch is held at a time:

1. **Pilot.** An evenly spaced subset of the experiments (about :data:`PILOT_SAMPLES` rows, and more
   than :data:`~lpvff.identification.identify.MAX_NUISANCE` experiments, so that the pilot has no
   per-experiment nuisance constants either) is screened and identified in memory. It fixes the
   processing (cutoff, decimation, noise level), the hyperparameters the full fit starts from, and
   with them the weight-space basis of every term.
2. **Stream.** Each batch of whole experiments (about :data:`BATCH_SAMPLES` rows) is read, screened
   (:func:`~lpvff.data.faults.screen`: its faults are repaired or refused as in a whole-record
   screen, and the messages name file rows), prepared by identify's own preprocessing
   (:func:`~lpvff.identification.identify.prepare_experiments`, with the pilot's processing) and
   reduced to :class:`~lpvff.gp.estimator.WeightStatistics` with those bases. The batches are fixed
   by the record, not by the number of processes, and their statistics are merged pairwise in
   record order: the result is the same, bit for bit, on one process or several.
3. **Fit.** :meth:`~lpvff.gp.estimator.KernelEstimator.fit_statistics` from the pilot's
   hyperparameters. If the tuned length scale then asks for another basis, the stream runs again
   with that basis (at most :data:`BASIS_PASSES` passes in all).

On a ``dask.distributed`` cluster (``identify --workers N`` or ``--scheduler ADDRESS``) this process
reads each batch and scatters it to a worker, which screens, prepares and reduces it; at most two
batches per worker are in flight. A real cluster needs the same Python, numpy, scipy and lpvff on
every worker, a scheduler both sides reach, and the bandwidth for the record itself (a batch of
2e6 rows is about 100 MB); workers that read their own rows from shared storage would send only
their statistics back, but that is not built.

What differs from the in-memory fit, and the summary says so: the length scale is plugged in, not
integrated out (chapter 6's mixture would need a pass over the data per group of length scales; with
this many rows its posterior is narrow); and the fit's check of itself (residual, whiteness,
excitation) is computed with the final model on the pilot's rows, not on every row.
"""
from __future__ import annotations

import multiprocessing
from dataclasses import dataclass, field

import numpy as np

from lpvff.data.faults import FaultReport, Finding, screen
from lpvff.data.io import Record, release
from lpvff.gp.estimator import KernelEstimator, WeightStatistics, basis_for
from lpvff.gp.kernels import ConstantKernel
from lpvff.gp.threads import available_cores, limited_blas
from lpvff.model.spec import ModelSpec, force_integral
from lpvff.identification.identify import (MAX_NUISANCE, Identification, IdentifyOptions, Processing, rho_range_of,
                                           fitted_parts, identify, prepare_experiments, progress_steps,
                                           raw_regressors, to_json)

STREAM_SAMPLES = 5_000_000
"""Records longer than this, of more than :data:`MAX_NUISANCE` experiments, are identified in batches:
the in-memory path holds about 220 bytes a sample (22.4 GB measured on 1e8 samples), over 1 GB here."""

PILOT_SAMPLES = 1_000_000
"""Rows of the pilot: enough to fix the processing and start the hyperparameters near their optimum
(the 333-experiment record of this size identifies in about 3 s)."""

BATCH_SAMPLES = 2_000_000
"""Rows of a batch (whole experiments, at least one): its arrays take some 100 MB while it is prepared."""

BASIS_PASSES = 2
"""Passes over the record at most: one with the pilot's bases, one more if the tuned length scale
asks for another basis."""

PILOT_LIMIT = 4
"""A pilot of more than this many times :data:`PILOT_SAMPLES` rows (few, long experiments: the pilot
needs more than :data:`MAX_NUISANCE` of them) is not made: such a record is identified in memory."""

MAX_PROCESSES = 8
"""Processes that prepare and reduce batches at most (one per core the process may use, up to this)."""


@dataclass(frozen=True)
class BatchPlan:
    """How a record is identified in batches: the batches' rows, the pilot's experiments, the steps."""

    batches: tuple                     # (start, stop) rows of each batch of whole experiments
    pilot: tuple                       # (start, stop) rows of each pilot experiment
    spec: ModelSpec
    options: IdentifyOptions = field(repr=False)

    @property
    def steps(self) -> int:
        """Progress calls: the pilot, each batch of each pass (counted for one pass), the fit."""
        return len(self.batches) + 2


def batch_plan(record: Record, spec: ModelSpec | None = None, options: IdentifyOptions | None = None,
               samples: int | None = None, pilot_samples: int | None = None,
               batch_samples: int | None = None) -> BatchPlan | None:
    """The plan for identifying ``record`` in batches, or None when it is identified in memory: a record of at
    most ``samples`` rows or of at most :data:`MAX_NUISANCE` experiments; or a fit the batches do not
    cover (the increments noise model, the exact solver, a force-placed or over-``y`` rho-dependent term).
    The sizes default to :data:`STREAM_SAMPLES`, :data:`PILOT_SAMPLES` and :data:`BATCH_SAMPLES`."""
    samples = STREAM_SAMPLES if samples is None else int(samples)
    pilot_samples = PILOT_SAMPLES if pilot_samples is None else int(pilot_samples)
    batch_samples = BATCH_SAMPLES if batch_samples is None else int(batch_samples)
    spec = spec or ModelSpec.paper()
    opts = options or IdentifyOptions()
    bounds = record.experiment_bounds()
    if record.n <= samples or len(bounds) <= MAX_NUISANCE:
        return None
    if (opts.noise_model or spec.noise_model) != "w" or opts.solver != "scalable":
        return None
    if any(t.over == "y" or (t.where == "force" and t.kernel != "constant") for t in spec.terms):
        return None
    batches, start, stop = [], bounds[0][1], bounds[0][1]
    for _, a, b in bounds:
        if b - start > batch_samples and stop > start:
            batches.append((start, stop))
            start = a
        stop = b
    batches.append((start, stop))
    step = max(1, min(len(bounds) * int(np.mean([b - a for _, a, b in bounds])) // pilot_samples,
                      len(bounds) // (MAX_NUISANCE + 1)))
    pilot = tuple((a, b) for _, a, b in bounds[::step])
    if sum(b - a for a, b in pilot) > PILOT_LIMIT * pilot_samples:
        return None          # experiments so long that the pilot would hold most of the record
    return BatchPlan(tuple(batches), pilot, spec, opts.with_(progress=None))


# ---------------------------------------------------------------- one batch
_RECORD: Record | None = None
"""The record the batch processes read (set before they are forked, so that they inherit it)."""


def _read(record: Record, a: int, b: int) -> Record:
    """Rows ``a:b`` (whole experiments) as an in-memory record, its file rows kept in ``first_row`` (so
    that messages name them); a memory-mapped column's pages are handed back after the copy."""
    def take(col):
        if col is None:
            return None
        out = np.array(col[a:b])
        release(col)
        return out

    return Record(t=take(record.t), r=take(record.r), rho=take(record.rho), u=take(record.u), y=take(record.y),
                  source=record.source, experiment=take(record.experiment), first_row=record.first_row + a)


@dataclass(frozen=True)
class _Reduced:
    """What one batch gives back: its statistics, faults, fitted rows, rho range and experiments."""

    stats: WeightStatistics
    findings: tuple
    rows: np.ndarray
    rho_low: np.ndarray
    rho_high: np.ndarray
    experiments: int


def _prepared_rows(rec: Record, spec: ModelSpec, processing: Processing, opts: IdentifyOptions):
    """identify's preprocessing of one screened batch, with the pilot's processing: the fitted rows
    (batch indices), rho, w and the regressors there."""
    parts, _ = fitted_parts(rec.t, rec.y, rec.experiment)
    t, y = rec.t, rec.y
    w = np.concatenate([force_integral(t[s], rec.u[s], spec.integrations, opts.held_steps) for s in parts])
    if processing.method == "raw":
        reg, _ = raw_regressors(spec, t, y, parts, processing.cutoff_hz)
        return np.arange(rec.n), rec.rho, w, reg
    prep = prepare_experiments(spec, t, y, w, parts, processing.cutoff_hz, opts, "w")
    idx = np.concatenate(prep.idx)
    return idx, rec.rho[idx], np.concatenate(prep.W), {c: np.concatenate(v) for c, v in prep.REG.items()}


def _reduce_rows(rec: Record, start: int, spec, processing, opts, bases, threads: int | None = 1) -> _Reduced:
    """Screen, prepare and reduce one batch ``rec`` (rows ``start:`` of the record): here, in a forked
    process, or on a dask worker (one thread each: the processes use the cores; None: here, alone,
    the reduction's own threads)."""
    with limited_blas():
        rec, faults = screen(rec, purpose="identify")
        idx, rho, w, reg = _prepared_rows(rec, spec, processing, opts)
        stats = WeightStatistics.from_samples(rho, reg, w, bases, threads=threads)
    rho_all = rec.rho.reshape(rec.n, -1)
    return _Reduced(stats, faults.findings, start + idx, rho_all.min(axis=0), rho_all.max(axis=0),
                    rec.n_experiments)


def _reduce(task, threads: int | None = 1) -> _Reduced:
    """One batch in a forked process: its rows read from the record it inherited."""
    (a, b), *rest = task
    return _reduce_rows(_read(_RECORD, a, b), a, *rest, threads=threads)


def _merge_tree(parts: list) -> WeightStatistics:
    """Pairwise merge in record order (rounding grows with the logarithm of the number of batches)."""
    while len(parts) > 1:
        parts = [parts[i].merge(parts[i + 1]) if i + 1 < len(parts) else parts[i] for i in range(0, len(parts), 2)]
    return parts[0]


def _processes(requested: int | None, batches: int) -> int:
    if requested is not None:
        return max(1, min(int(requested), batches))
    return max(1, min(available_cores(), MAX_PROCESSES, batches))


def _stream(record: Record, plan: BatchPlan, processing: Processing, bases: dict, processes: int, progress,
            client=None):
    """Every batch reduced with ``bases``, in record order: on ``processes`` forked processes (or in this
    one), or on the workers of the dask ``client`` (this process reads each batch and sends it; at most
    two batches per worker are in flight)."""
    global _RECORD
    rest = (plan.spec, processing, plan.options, bases)

    def done(r):
        out.append(r)
        if progress is not None:
            progress()

    out: list = []
    if client is not None:
        window = 2 * max(1, len(client.scheduler_info().get("workers", {})))
        pending: list = []
        for a, b in plan.batches:
            # sent once, not inside the task graph; a key of its own (hash=False), held with its task
            rows = client.scatter(_read(record, a, b), hash=False)
            pending.append((rows, client.submit(_reduce_rows, rows, a, *rest, pure=False)))
            if len(pending) >= window:
                done(pending.pop(0)[1].result())
        for _, f in pending:
            done(f.result())
        return out
    tasks = [((a, b), *rest) for a, b in plan.batches]
    _RECORD = record
    try:
        if processes > 1 and "fork" in multiprocessing.get_all_start_methods():
            with multiprocessing.get_context("fork").Pool(processes) as pool:
                for r in pool.imap(_reduce, tasks):
                    done(r)
        else:
            for task in tasks:
                done(_reduce(task, threads=None))
    finally:
        _RECORD = None
    return out


def _merged_findings(found: list) -> tuple:
    """One finding per (fault, column, action) over the batches: the rows of all, the first one's
    message (with how many batches more reported it), the largest size."""
    groups: dict = {}
    for f in found:
        groups.setdefault((f.fault, f.column, f.action), []).append(f)
    out = []
    for (fault, column, action), fs in groups.items():
        if len(fs) == 1:
            out.append(fs[0])
            continue
        sizes = [f.size for f in fs if f.size is not None]
        out.append(Finding(fault, column, tuple(r for f in fs for r in f.rows), action,
                           f"{fs[0].message} (and the same in {len(fs) - 1} more batches)",
                           max(sizes, key=abs) if sizes else None))
    return tuple(out)


def _box(reduced: list, record: Record) -> np.ndarray:
    """The lowest and highest rho of every row of the batches: ``[lo, hi]`` (one scheduling variable) or a
    (2, d) array, as :func:`~lpvff.gp.estimator.basis_for` and ``_rho_range`` take data."""
    lo, hi = np.min([r.rho_low for r in reduced], axis=0), np.max([r.rho_high for r in reduced], axis=0)
    return np.vstack([lo, hi]) if record.rho.ndim == 2 else np.array([lo[0], hi[0]])


def identify_in_batches(record: Record, plan: BatchPlan, processes: int | None = None, client=None,
                        progress=None):
    """Identify ``record`` by ``plan`` (:func:`batch_plan`): ``(Identification, JSON dict, FaultReport)``.

    ``processes`` (default: one per core, at most :data:`MAX_PROCESSES`) prepare and reduce the
    batches, or the workers of a ``dask.distributed`` ``client`` (``identify --workers`` and
    ``--scheduler``); the result does not depend on which, or on how many."""
    spec, opts = plan.spec, plan.options
    # each pilot experiment screened on its own, so that a message names its file rows
    screened = [screen(_read(record, a, b), purpose="identify")[0] for a, b in plan.pilot]
    t, u, y, rho = (np.concatenate([getattr(e, c) for e in screened]) for c in ("t", "u", "y", "rho"))
    pilot = identify(t, u, y, rho, spec=spec, experiment=np.repeat(np.arange(len(screened)), [e.n for e in screened]),
                     options=opts.with_(integrate=False))
    if progress is not None:
        progress()
    p_est, processing = pilot.estimator, pilot.processing
    kernels, noise = dict(p_est.kernels_), float(p_est.noise_variance_)
    bases = {b.name: b.basis for b in p_est.blocks}
    n_proc = _processes(processes, len(plan.batches))
    for attempt in range(BASIS_PASSES):
        reduced = _stream(record, plan, processing, bases, n_proc, progress if attempt == 0 else None, client)
        stats = _merge_tree([r.stats for r in reduced])
        est = KernelEstimator(kernels, noise_variance=noise, noise_variance_bounds=p_est.noise_variance_bounds,
                              solver="scalable", optimize=opts.optimize, n_restarts=0,
                              random_state=opts.random_state, accuracy=p_est.accuracy)
        est.fit_statistics(stats)
        if est.basis_note_ is None or attempt == BASIS_PASSES - 1:
            break
        # the tuned length scale wants another basis: reduce again with the one it asks for
        kernels, noise = dict(est.kernels_), float(est.noise_variance_)
        bases = {name: None if isinstance(k, ConstantKernel) else basis_for(_box(reduced, record), k, est.accuracy)
                 for name, k in kernels.items()}
    if progress is not None:
        progress()
    est._attach_samples(pilot.rho, pilot.regressors, pilot.w)
    rho_range = rho_range_of(_box(reduced, record))
    proc = Processing(processing.method, processing.cutoff_hz, processing.decimation, processing.noise_std,
                      np.concatenate([r.rows for r in reduced]), sum(r.experiments for r in reduced),
                      noise_model="w", samples=record.n, batches=len(plan.batches),
                      pilot_experiments=len(plan.pilot), passes=attempt + 1)
    ident = Identification(spec, est, None, proc, rho_range, pilot.rho, pilot.w, pilot.regressors)
    faults = FaultReport(record.source, record.n, _merged_findings([f for r in reduced for f in r.findings]))
    return ident, to_json(ident, n=record.n), faults


def record_steps(record: Record, plan: BatchPlan | None) -> int:
    """Progress calls of the identify command's computation on ``record`` (in memory or by ``plan``)."""
    if plan is not None:
        return plan.steps
    # identify advances once per piece it integrates: the experiments, long ones split at their rests
    return progress_steps(len(fitted_parts(np.asarray(record.t), np.asarray(record.y), record.experiment)[0]))


def identify_record(record, spec: ModelSpec | None = None, solver: str = "scalable", method: str = "lowpass",
                    noise_model: str | None = None, progress=None):
    """The ``identify`` command's computation on a screened :class:`~lpvff.data.io.Record` in memory:
    ``(Identification, JSON dict)``."""
    ident = identify(record.t, record.u, record.y, record.rho, spec=spec, experiment=record.experiment,
                     solver=solver, method=method, noise_model=noise_model, progress=progress)
    return ident, to_json(ident, n=record.n)
