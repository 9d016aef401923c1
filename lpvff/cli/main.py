"""The ``python -m lpvff`` command line (see the command-line contract).

Sub-commands: ``benchmark``, ``identify``, ``diagnose``. On success each exits
0; on bad input it prints one line ``lpvff <command>: error: <message>`` to
stderr and exits 2, writing no file. Output files are staged as temporary
files next to their destination and renamed into place only once every
computation has succeeded.

Start-up time matters for a command that identifies a clean record in about a second: the
modules only one command needs (the benchmark's python-control and matplotlib, the diagnosis,
the plotting) are imported inside that command's function (``tests/test_layers.py`` allows this
in the command-line layer only, and still checks the direction of every import).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence

import numpy as np

from lpvff import __version__
from lpvff.data.io import (Record, StagedFiles, check_json_depth, check_output_path, load_record,
                          load_reference, write_csv)
from lpvff.errors import DataError, LpvffError
from lpvff.data.faults import screen
from lpvff.identification.batches import batch_plan, identify_in_batches, identify_record, record_steps
from lpvff.identification.identify import IdentifyOptions, to_json
from lpvff.model.spec import ModelSpec, Reference, load_model
from lpvff.cli.progress import Progress
from lpvff.signals import lowpass

EXIT_OK = 0
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130      # 128 + SIGINT: the shell's code for a command stopped by Ctrl-C
FIGURE_DPI = 110
"""Resolution of the PNG figures that --plot writes."""

__all__ = ["main", "build_parser", "to_jsonable", "EXIT_OK", "EXIT_ERROR"]


# --------------------------------------------------------------------------
# argument parsing
# --------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are a single stderr line."""

    def error(self, message):  # noqa: D102 - argparse hook
        message = " ".join(str(message).split())
        self.exit(EXIT_ERROR, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="lpvff",
        description="Kernel-based identification of LPV feedforward for motion systems "
        "(van Haren, Blanken & Oomen, IFAC 2023).",
    )
    parser.add_argument("--version", action="version", version=f"lpvff {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--quiet", action="store_true",
                        help="no progress line on stderr (it is shown only when stderr is a terminal)")
    sub = parser.add_subparsers(dest="command", metavar="{benchmark,identify,diagnose,feedforward,export}",
                                required=True)

    p = sub.add_parser(
        "benchmark", parents=[common],
        help="run the paper's Section 5 example and print the RMS table",
        description="Simulate the paper's Section 5 example, identify, apply LTI / static LPV / "
        "dynamic LPV feedforward in closed loop and print the tracking-error RMS table.",
    )
    p.add_argument("--json", metavar="FILE", help="write the results as JSON to FILE")
    p.set_defaults(func=cmd_benchmark)

    p = sub.add_parser(
        "identify", parents=[common],
        help="identify dynamic-LPV feedforward from closed-loop data",
        description="Identify the dynamic-LPV feedforward parameters theta_velocity, "
        "theta_acceleration and theta_snap(rho) from a closed-loop record DATA "
        "(.csv or .npz with columns t, r, rho, u, y).",
    )
    p.add_argument("data", metavar="DATA", help="measured record (.csv or .npz)")
    p.add_argument(
        "--solver", choices=("exact", "scalable"), default="scalable",
        help="'exact' (dense, small records) or 'scalable' (default; long and noisy records)",
    )
    p.add_argument("--json", metavar="FILE",
                   help="write the identified model as JSON to FILE (also a model file for feedforward/export)")
    p.add_argument("--model", metavar="SPEC",
                   help="JSON model spec declaring the terms in w (default: the paper's eq. 23a)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="draw theta(rho) with its 95%% band and where the record excites it")
    p.add_argument("--method", choices=("lowpass", "raw", "filtered_output"), default="lowpass",
                   help="noise handling: 'lowpass' (default: the same low-pass on w and y, decimated; raw "
                   "when the record is effectively noise-free), 'raw' (every sample, Procedure 1), "
                   "'filtered_output' (low-pass y only, Remark 7)")
    p.add_argument("--noise-model", choices=("w", "increments"), default=None,
                   help="white equation error on w (the paper's) or on its increments (the force); "
                   "default: the spec's ('increments' when it declares friction)")
    p.add_argument("--strict", action="store_true",
                   help="exit non-zero (writing nothing) when the fit says the model does not describe the data")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", metavar="N", type=int, default=None,
                       help="run the block reduction on a local dask.distributed cluster of N worker processes")
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run the block reduction on the running dask.distributed scheduler at ADDRESS")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser(
        "feedforward", parents=[common],
        help="the feedforward force of a model file for a reference",
        description="Write the feedforward force u_ff = d^n/dt^n w_ff of MODEL (a model file written by "
        "identify --json or diagnose --json) for the reference in REF (columns t, r, and rho or rho_1, "
        "rho_2, ...), with one column per term.",
    )
    p.add_argument("model", metavar="MODEL", help="model file (JSON)")
    p.add_argument("reference", metavar="REF", help="reference (.csv/.npz with t, r, rho)")
    p.add_argument("--output", metavar="FILE", required=True, help="CSV with columns t, u_ff, u_<term>...")
    p.add_argument("--cutoff", metavar="HZ", type=float, default=None,
                   help="low-pass the reference (zero phase) at HZ before differentiating it (a measured or "
                   "quantised reference; default: none)")
    p.add_argument("--variant", choices=("dynamic", "static", "lti"), default="dynamic",
                   help="dynamic LPV (default, exact chain rule), static LPV, or LTI (rho frozen mid-range)")
    p.add_argument("--extrapolate", action="store_true",
                   help="write the feedforward for a reference that leaves the model's rho range by more than "
                   "5 %% of it (refused without this flag), with a warning: theta there is the prior's extrapolation")
    p.set_defaults(func=cmd_feedforward)

    p = sub.add_parser(
        "export", parents=[common],
        help="a lookup table of theta and its derivatives for a drive",
        description="Write theta, theta' and theta'' of every term of MODEL on a grid over its rho "
        "range and print the largest relative error of linear interpolation between the grid points.",
    )
    p.add_argument("model", metavar="MODEL", help="model file (JSON)")
    p.add_argument("--output", metavar="FILE", required=True, help="CSV lookup table")
    p.add_argument("--points", metavar="N", type=int, default=None,
                   help="grid points (default 201; 51 per dimension for several scheduling variables)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "diagnose", parents=[common],
        help="find and add the effects the baseline model lacks",
        description="Identify the baseline model, find what in the residual it lacks "
        "(coulomb_friction, force_offset, cogging, delay, ...), add it and repeat while "
        "the evidence supports another effect.",
    )
    p.add_argument("data", metavar="DATA", help="measured record (.csv or .npz)")
    p.add_argument("--validation", metavar="VAL", help="validation record, same columns as DATA")
    p.add_argument(
        "--reference", metavar="REF",
        help="reference (columns t, r, rho) for --feedforward; default: DATA's own reference",
    )
    p.add_argument("--json", metavar="FILE", help="write the diagnosis as JSON to FILE")
    p.add_argument(
        "--feedforward", metavar="FILE",
        help="write a CSV with columns t,u_ff_before,u_ff_after for the reference",
    )
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of the diagnosis")
    p.add_argument("--model", metavar="SPEC",
                   help="start from this declared model spec (any terms, integrations 1 or 2, several rho) "
                   "instead of the paper's; the search then runs on the one estimator's evidence on every sample")
    p.set_defaults(func=cmd_diagnose)
    return parser


# --------------------------------------------------------------------------
# JSON and staged output files
# --------------------------------------------------------------------------


def to_jsonable(obj, path: str = "result"):
    """Convert ``obj`` to plain JSON types; refuse NaN/inf (LpvffError naming the key)."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        if not math.isfinite(value):
            raise LpvffError(f"the result has a non-finite value ({value}) at {path}; nothing written")
        return value
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biuf":
            if obj.dtype.kind == "f" and not np.all(np.isfinite(obj)):
                bad = np.argwhere(~np.isfinite(obj))[0]
                idx = "".join(f"[{int(i)}]" for i in bad)
                raise LpvffError(
                    f"the result has a non-finite value ({obj[tuple(bad)]}) at {path}{idx}; nothing written"
                )
            return obj.tolist()
        return [to_jsonable(v, f"{path}[{i}]") for i, v in enumerate(obj.tolist())]
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v, f"{path}.{k}") for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{path}[{i}]") for i, v in enumerate(obj)]
    if hasattr(obj, "to_dict") and callable(obj.to_dict):
        return to_jsonable(obj.to_dict(), path)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise LpvffError(f"the result has a value of unsupported type {type(obj).__name__} at {path}")


def _json_text(obj) -> str:
    return json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"


class _Outputs(StagedFiles):
    """Output files of a command: checked up front (before any computation), then staged and renamed
    together at the end (:class:`lpvff.data.io.StagedFiles`)."""

    def __init__(self, inputs: Sequence[str] = ()):
        super().__init__()
        self._inputs = {os.path.realpath(p) for p in inputs if p}
        self._final: dict[str, str] = {}      # flag -> final path

    def declare(self, flag: str, path: str | None) -> str | None:
        """Check an output path before any computation."""
        if path is None:
            return None
        spath = check_output_path(path, f"{flag} file")
        real = os.path.realpath(spath)
        if real in self._inputs:
            raise DataError(f"{flag} {spath}: refusing to overwrite an input file")
        for other_flag, other in self._final.items():
            if os.path.realpath(other) == real:
                raise DataError(f"{flag} and {other_flag} name the same file {spath}")
        self._final[flag] = spath
        return spath


# --------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------


def cmd_benchmark(args) -> int:
    outputs = _Outputs()
    json_path = outputs.declare("--json", args.json)
    from lpvff.studies import benchmark

    progress = Progress(quiet=args.quiet)
    with progress.stage("benchmark: simulate, identify, three closed loops"):
        result = benchmark.run()
    progress.done()
    text = _json_text(result.to_dict())
    try:
        if json_path:
            outputs.stage_text(json_path, text)
        outputs.commit()
    finally:
        outputs.discard()
    print(result.summary())
    if json_path:
        print(f"wrote {json_path}")
    return EXIT_OK


def _warn(prog: str, message: str) -> None:
    print(f"{prog}: warning: {' '.join(message.split())}", file=sys.stderr)


def _with_rounding(ident, record, plan, q: float, source: str):
    """The identification with a coarse DAC's rounding noise in its band, where the fit allows it
    (in memory, noise model w, scalable solver); otherwise as it is, with a warning that says so."""
    from lpvff.identification.rounding import with_rounding_noise

    why = ("it was fitted in batches" if plan is not None else
           "its noise model is not 'w'" if ident.processing.noise_model != "w" else
           "the exact solver has no weight space" if not ident.estimator.all_weights_ else None)
    if why is not None:
        _warn("lpvff identify", f"{source}: the band leaves the DAC's rounding noise out ({why}): it is too narrow")
        return ident
    return with_rounding_noise(ident, record.t, record.y, record.experiment, q)


def cmd_identify(args) -> int:
    outputs = _Outputs(inputs=[args.data, args.model])
    json_path = outputs.declare("--json", args.json)
    plot_path = outputs.declare("--plot", args.plot)
    if plot_path and not plot_path.lower().endswith(".png"):
        raise DataError(f"--plot {plot_path}: the figure is written as PNG; give a .png file name")
    if args.model:
        check_json_depth(args.model, "model spec")
    spec = ModelSpec.load(args.model) if args.model else ModelSpec.paper()
    progress = Progress(quiet=args.quiet)
    with progress.stage(f"reading {args.data}"):
        record = load_record(args.data)
    plan = batch_plan(record, spec, IdentifyOptions(solver=args.solver, method=args.method,
                                                    noise_model=args.noise_model))
    if plan is None:
        with progress.stage(f"screening {args.data} for faults"):
            record, faults = screen(record, purpose="identify")
    cluster = contextlib.nullcontext()
    if args.workers is not None or args.scheduler is not None:
        from lpvff.gp.distributed import reduction_on

        cluster = reduction_on(args.workers, args.scheduler)
    if plan is None:
        with cluster, progress.stage(f"identifying ({record.n} samples, {len(spec.columns)} parameters)",
                                     total=record_steps(record, None)) as step:
            ident, result = identify_record(record, spec=spec, solver=args.solver, method=args.method,
                                            noise_model=args.noise_model, progress=step)
    else:
        # too long to hold: each batch of whole experiments is screened as it is read
        with cluster as client, progress.stage(
                f"identifying ({record.n} samples in {len(plan.batches)} batches, each screened as it is "
                f"read; {len(spec.columns)} parameters)", total=plan.steps) as step:
            ident, result, faults = identify_in_batches(record, plan, client=client, progress=step)
    progress.done()
    coarse = [f for f in faults.of("quantisation", "u") if f.action == "warned"]
    if args.strict and coarse:
        raise LpvffError(f"{coarse[0].message}; nothing written (--strict: the band takes the rounding for white "
                         "noise, which it is not where u changes by less than a step from sample to sample)")
    if coarse:
        ident = _with_rounding(ident, record, plan, float(f"{coarse[0].size:.12g}"), args.data)   # 0.001, not 0.000999..
        result = to_json(ident, n=record.n)
    result = {**result, "faults": faults.as_dict()}
    _check_sign(args.data, spec, result)
    quality = result["fit_quality"]
    if args.strict and not quality["describes_data"]:
        raise LpvffError(f"{args.data}: the model does not describe the data (normalised residual "
                         f"{quality['normalised_residual']:.3g}, whiteness {quality['whiteness']:.2f}); "
                         "nothing written (--strict)")
    text = _json_text(result)
    try:
        if json_path:
            outputs.stage_text(json_path, text)
        if plot_path:
            from lpvff.studies.plotting import identification_figure

            fig = identification_figure(ident)
            outputs.stage_with(plot_path, lambda p: fig.savefig(p, dpi=FIGURE_DPI, format="png"))
        outputs.commit()
    finally:
        outputs.discard()

    print(ident.summary())
    for line in faults.warnings:
        _warn("lpvff identify", line)
    if not quality["describes_data"]:
        _warn("lpvff identify", f"{args.data}: the model does not describe the data: the residual is "
              f"{quality['normalised_residual']:.2g} of w and not white (whiteness "
              f"{quality['whiteness']:.2f}); an effect may be missing (try diagnose), or the record "
              "joins experiments (give them an 'experiment' column, or try --noise-model increments)")
    for p in (json_path, plot_path):
        if p:
            print(f"wrote {p}")
    return EXIT_OK


def _check_sign(data, spec, result) -> None:
    """Refuse a negative mass or inertia, naming the likely cause (u and y of opposite signs).

    The mass (inertia) is the sum of the w-domain terms on the regressor of order 2 - n (``y`` for
    n = 2: w = m y; ``dy/dt`` for n = 1: w = J dq/dt), e.g. J0 + a GP in rho; it is refused when it
    is negative over the whole grid."""
    mass_order = 2 - spec.integrations
    theta = result.get("theta") or {}
    names = [t.name for t in spec.terms
             if t.order == mass_order and getattr(t, "where", "w") == "w" and t.name in theta]
    if not names:
        return
    parts = [np.asarray(theta[n], dtype=float) for n in names]
    if len({p.shape for p in parts}) != 1 or parts[0].size == 0:
        return
    total = np.sum(parts, axis=0)
    if float(np.max(total)) < 0:
        what = "mass" if spec.integrations == 2 else "inertia"
        terms = " + ".join(f"'{n}'" for n in names)
        raise LpvffError(
            f"{data}: the identified {what} (term {terms}) is {float(np.max(total)):.4g} < 0: u and y "
            f"have opposite signs (a drive wired the other way, or an encoder counting backwards); "
            f"flip the sign of u or of y")


RANGE_REFUSE = 0.05
"""A reference that leaves the model's rho range by more than this fraction of the range is refused."""


def _table_csv(columns, rows) -> str:
    arr = np.asarray(rows, dtype=float)
    if not np.all(np.isfinite(arr)):
        r, c = np.argwhere(~np.isfinite(arr))[0]
        raise LpvffError(f"the result has a non-finite value in column '{columns[c]}' at row {int(r)}; nothing written")
    buf = io.StringIO()
    write_csv(buf, {c: arr[:, j] for j, c in enumerate(columns)})
    return buf.getvalue()


def _beyond_range(model, rho) -> str:
    """How far ``rho`` leaves the model's range: in rho units and as % of the range, per dimension."""
    rho = np.asarray(rho, dtype=float).reshape(rho.shape[0], -1)
    ranges = [model.rho_range] if model.dim == 1 else list(model.rho_range)
    parts = []
    for k, (lo, hi) in enumerate(ranges):
        lo, hi = float(lo), float(hi)
        below, above = lo - float(rho[:, k].min()), float(rho[:, k].max()) - hi
        name = "rho" if model.dim == 1 else f"rho_{k + 1}"
        for side, d in (("below", below), ("above", above)):
            if d > 0:
                parts.append(f"{name} up to {d:.4g} {side} it ({100 * d / (hi - lo):.3g} % of the range)")
    return "; ".join(parts) if parts else "at the edge of the range"


def cmd_feedforward(args) -> int:
    outputs = _Outputs(inputs=[args.model, args.reference])
    out_path = outputs.declare("--output", args.output)
    check_json_depth(args.model)
    model = load_model(args.model)
    ref_rec, _ = screen(load_reference(args.reference), purpose="reference")
    rho = np.asarray(ref_rec.rho, dtype=float)
    if (rho.ndim == 1) != (model.dim == 1) or (rho.ndim == 2 and rho.shape[1] != model.dim):
        raise DataError(f"{args.reference}: the reference has {1 if rho.ndim == 1 else rho.shape[1]} scheduling "
                        f"variable(s), the model {model.dim}")
    outside = model.outside_range(rho)
    far = bool(outside) and not model.within_range(rho, RANGE_REFUSE)
    if far and not args.extrapolate:
        raise DataError(f"{args.reference}: {outside}: more than {100 * RANGE_REFUSE:g} % beyond it, where "
                        "theta is the prior's extrapolation; refused (--extrapolate writes it anyway)")
    r, rho_f = ref_rec.r, rho
    if args.cutoff is not None:
        if not 0 < args.cutoff < 0.5 / ref_rec.Ts:
            raise DataError(f"--cutoff {args.cutoff:g} Hz must lie between 0 and the Nyquist frequency {0.5 / ref_rec.Ts:g} Hz")
        r = lowpass(ref_rec.t, r, args.cutoff)
        rho_f = np.apply_along_axis(lambda c: lowpass(ref_rec.t, c, args.cutoff), 0, rho)
    ref = Reference.from_samples(ref_rec.t, r, rho_f)
    forces = model.force(ref, args.variant)
    names = [t.name for t in model.spec.terms]
    cols = ["t", "u_ff"] + [f"u_{n}" for n in names]
    text = _table_csv(cols, np.column_stack([ref.t, forces["u_ff"]] + [forces[n] for n in names]))
    try:
        outputs.stage_text(out_path, text)
        outputs.commit()
    finally:
        outputs.discard()
    if outside:
        beyond = _beyond_range(model, rho)
        _warn("lpvff feedforward", f"{args.reference}: {outside}: {beyond}; theta there is the prior's "
              f"extrapolation{' (--extrapolate)' if far else ''}")
    u = forces["u_ff"]
    print(f"feedforward ({args.variant}) of {args.model} for {args.reference}: {ref.t.size} samples, "
          f"u_ff from {u.min():.4g} to {u.max():.4g}, rms {np.sqrt(np.mean(u**2)):.4g}")
    for n in names:
        print(f"  u_{n + ':':<14s} rms {np.sqrt(np.mean(forces[n] ** 2)):.4g}")
    print(f"wrote {out_path}")
    return EXIT_OK


def cmd_export(args) -> int:
    outputs = _Outputs(inputs=[args.model])
    out_path = outputs.declare("--output", args.output)
    check_json_depth(args.model)
    model = load_model(args.model)
    cols, rows, err = model.export_table(args.points)
    text = _table_csv(cols, rows)
    try:
        outputs.stage_text(out_path, text)
        outputs.commit()
    finally:
        outputs.discard()
    print(f"lookup table of {args.model}: {rows.shape[0]} rows, columns {', '.join(cols)}")
    print(f"largest relative error of linear interpolation between the grid points: {err:.3g}")
    print(f"wrote {out_path}")
    return EXIT_OK


def _feedforward_csv(t, before, after, n_expected: int) -> str:
    cols = {}
    for name, v in (("t", t), ("u_ff_before", before), ("u_ff_after", after)):
        arr = np.asarray(v, dtype=float).reshape(-1) if np.ndim(v) else np.asarray([v], dtype=float)
        if not np.all(np.isfinite(arr)):
            i = int(np.argmax(~np.isfinite(arr)))
            raise LpvffError(f"the feedforward '{name}' has a non-finite value at row {i}; nothing written")
        cols[name] = arr
    lengths = {k: a.size for k, a in cols.items()}
    if len(set(lengths.values())) != 1 or lengths["t"] != n_expected:
        desc = ", ".join(f"{k}: {v}" for k, v in lengths.items())
        raise LpvffError(
            f"the feedforward has the wrong length ({desc}; the reference has {n_expected} samples)"
        )
    buf = io.StringIO()
    write_csv(buf, cols)
    return buf.getvalue()


def cmd_diagnose(args) -> int:
    outputs = _Outputs(inputs=[args.data, args.validation, args.reference, args.model])
    json_path = outputs.declare("--json", args.json)
    ff_path = outputs.declare("--feedforward", args.feedforward)
    plot_path = outputs.declare("--plot", args.plot)

    record, faults = screen(load_record(args.data), purpose="diagnose")
    validation, vfaults = screen(load_record(args.validation), purpose="diagnose") if args.validation else (None, None)
    if args.reference:
        reference = load_reference(args.reference)
    else:
        reference = Record(t=record.t, r=record.r, rho=record.rho, u=None, y=None, source=record.source)

    from lpvff.diagnosis.search import diagnose

    if args.model:
        check_json_depth(args.model, "model spec")
    spec = ModelSpec.load(args.model) if args.model else None
    progress = Progress(quiet=args.quiet)
    with progress.stage(f"diagnosing ({record.n} samples), fits") as step:
        result = diagnose(record, spec=spec, validation=validation, progress=step)
    progress.done()
    summary = dict(result.to_dict())
    summary["faults"] = faults.as_dict()
    if vfaults is not None:
        summary["validation_faults"] = vfaults.as_dict()
    text = _json_text(summary)
    try:
        if ff_path:
            t, before, after = result.feedforward(reference)
            csv_text = _feedforward_csv(t, before, after, reference.n)
        if json_path:
            outputs.stage_text(json_path, text)
        if ff_path:
            outputs.stage_text(ff_path, csv_text)
        if plot_path:
            outputs.stage_with(plot_path, lambda path: result.plot().savefig(path, dpi=FIGURE_DPI, format="png"))
        outputs.commit()
    finally:
        outputs.discard()

    print(result.summary())
    for line in faults.warnings + (vfaults.warnings if vfaults is not None else []):
        _warn("lpvff diagnose", line)
    for p in (json_path, ff_path, plot_path):
        if p:
            print(f"wrote {p}")
    return EXIT_OK


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 success, 2 error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = f"lpvff {args.command}"
    try:
        return args.func(args)
    except (LpvffError, ValueError) as exc:
        message = _one_line(exc)
    except MemoryError:
        message = "out of memory (for a long record use --solver scalable)"
    except RecursionError:
        message = "an input is nested too deeply to read (RecursionError); a model file is a few levels deep"
    except OSError as exc:
        reason = exc.strerror or _one_line(exc)
        message = f"{exc.filename}: {reason}" if getattr(exc, "filename", None) else reason
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"{prog}: error: {message}", file=sys.stderr)
    return EXIT_ERROR
