"""Reading, checking and writing measured records.

A record is a set of equally long, uniformly sampled signals stored as

* ``.csv``: one header row with the column names, then one comma-separated row
  per sample (blank lines and lines starting with ``#`` after the header are
  skipped; a header written as ``# t,r,rho,...`` by :func:`numpy.savetxt` is
  accepted),
* ``.npz``: one 1-D array per column (an ``(N, 1)`` or ``(1, N)`` array is
  flattened), or
* a folder holding one ``.npy`` file per column (``t.npy``, ``r.npy``, ...),
  read memory-mapped (``np.load(mmap_mode='r')``) for records larger than
  memory: every check on such a record runs block-wise (:data:`BLOCK` rows at a
  time).

Columns (SI units): ``t`` time [s], ``r`` reference position [m], ``rho``
scheduling variable (or ``rho_1``, ``rho_2``, ... for a scheduling variable of
several dimensions: ``record.rho`` then has shape ``(N, d)``), ``u`` actuator
force [N], ``y`` measured position [m], and the optional integer column
``experiment``: rows with the same value form one contiguous experiment (each
starting at rest); :meth:`Record.experiments` yields them. Extra columns are
ignored.

Every problem with a file is raised as :class:`~lpvff.errors.DataError` with a
single-line message naming the file and, where relevant, the column and row.
Rows are counted from 0 over the samples (the first data row is row 0); for a
csv file the message also gives the line number in the file.
"""

from __future__ import annotations

import dataclasses
import math
import mmap
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lpvff.errors import DataError, LpvffError

__all__ = [
    "Record",
    "load_record",
    "load_reference",
    "save_record",
    "check_rho_spread",
    "column_range",
    "constant_value",
    "refuse_constant",
    "check_output_path",
    "atomic_write",
    "StagedFiles",
    "write_csv",
    "quantisation_step",
    "check_json_depth",
    "MAX_JSON_DEPTH",
    "COLUMNS",
    "REFERENCE_COLUMNS",
    "EXPERIMENT",
    "JITTER_TOLERANCE",
    "BLOCK",
]

#: All columns of a measured record, in their canonical order.
COLUMNS = ("t", "r", "rho", "u", "y")
#: The columns a reference file needs.
REFERENCE_COLUMNS = ("t", "r", "rho")
#: Name of the optional integer column that numbers the experiments of a file.
EXPERIMENT = "experiment"
#: Accepted relative deviation of a time step from the median time step.
JITTER_TOLERANCE = 1e-4
#: Saturation: a run at the extreme value of ``u`` is refused when it is at
#: least this fraction of the record *and* at least SATURATION_MIN_RUN samples.
SATURATION_FRACTION = 0.01
SATURATION_MIN_RUN = 10
#: A quantised ``u`` (values on a grid of step q) sits on its extreme level for
#: many samples at every smooth peak. Such a run is refused as saturation only
#: when a quadratic through the samples on both sides of it rises above the level
#: by more than this many steps q (a clipped force would have gone on rising).
SATURATION_EXCESS_STEPS = 3.0
#: Fewest samples of one experiment.
MIN_EXPERIMENT_SAMPLES = 10
#: Fewest samples of a measured record (load_record's default), of a reference (load_reference's).
MIN_SAMPLES = 100
MIN_REFERENCE_SAMPLES = 10
#: A column is quantised when the gaps between its sorted distinct values are whole multiples of
#: the smallest to within this (judged on at least MIN_QUANTUM_SAMPLES values).
QUANTUM_TOL = 1e-3
MIN_QUANTUM_SAMPLES = 8
#: Rows per block of the block-wise checks (a memory-mapped record is never
#: read into memory as a whole).
BLOCK = 1 << 20

#: A column whose range is at most this fraction of its magnitude (at least 1) is constant: the
#: spread is rounding of one value, not a signal (the one judgement, :func:`constant_value`).
CONSTANT_RTOL = 1e-9
#: A scheduling variable needs at least this many distinct values (in its first block) for a
#: rho-dependent parameter: fewer cannot tell a function of rho from a few constants.
MIN_RHO_VALUES = 5

#: Deepest nesting of a JSON input (model spec or model file) that is read; a model file is a
#: few levels deep, and Python's JSON reader and the code that walks the result recurse per level.
MAX_JSON_DEPTH = 64

_SUPPORTED = (".csv", ".npz")
_JSON_STRING = re.compile(r'"(?:\\.|[^"\\])*"')
_RHO_K = re.compile(r"rho_(\d+)")


def _blocks(start: int, stop: int, size: int | None = None, of=()) -> Iterator[tuple[int, int]]:
    """``(lo, hi)`` rows of consecutive blocks; the pages of the memory-mapped columns ``of`` are
    handed back (:func:`release`) after each block, so that a pass holds one block of them."""
    size = size or BLOCK
    for lo in range(start, stop, size):
        yield lo, min(stop, lo + size)
        release(*of)


# --------------------------------------------------------------------------
# the record
# --------------------------------------------------------------------------


def _as_vector(name: str, value, source: str = "") -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        where = f"{source}: " if source else ""
        raise DataError(f"{where}column '{name}' is not real-valued numeric data (dtype {arr.dtype})")
    if arr.ndim != 1:
        if arr.ndim >= 1 and sum(s != 1 for s in arr.shape) <= 1:
            arr = arr.reshape(-1)
        else:
            where = f"{source}: " if source else ""
            raise DataError(
                f"{where}column '{name}' must be one-dimensional, got an array of shape {arr.shape}"
            )
    # a float64 memory map stays a (read-only) view of the file
    return np.ascontiguousarray(arr, dtype=np.float64)


def _file_column(name: str, raw, source: str) -> np.ndarray:
    """A column as read from a file: an integer ``experiment`` column as it is (an int64 memory map
    stays one: no 0.8 GB float copy of a 1e8-row labelling), every other one by :func:`_as_vector`."""
    if name == EXPERIMENT and raw.dtype == np.int64 and raw.ndim == 1:
        return raw
    return _as_vector(name, raw, source)


def _as_rho(value, source: str = "") -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim == 2 and arr.shape[1] >= 1 and arr.shape[0] != 1:
        if arr.dtype.kind not in "biuf":
            where = f"{source}: " if source else ""
            raise DataError(f"{where}column 'rho' is not real-valued numeric data (dtype {arr.dtype})")
        return np.ascontiguousarray(arr, dtype=np.float64)
    return _as_vector("rho", arr, source)


def _experiment_bounds(e: np.ndarray, path: str = "",
                       where: Callable[[int], str] | None = None) -> list[tuple[int, int, int]]:
    """``[(label, start, stop), ...]`` of the contiguous experiments; refuses a bad column."""
    where = where or (lambda i: f"row {i}")
    src = f"{path}: " if path else ""
    n = e.size
    bounds: list[list[int]] = []
    seen: dict[int, int] = {}
    for lo, hi in _blocks(0, n, of=(e,)):
        blk = np.asarray(e[lo:hi])
        if blk.dtype.kind == "f":
            bad = ~np.isfinite(blk) | (blk != np.round(blk)) | (np.abs(blk) > 2.0**53)
            if bad.any():
                i = lo + int(np.argmax(bad))
                raise DataError(
                    f"{src}column '{EXPERIMENT}' is not an integer at {where(i)} (value {float(e[i]):.17g}); "
                    f"it numbers the experiments"
                )
        elif blk.dtype.kind not in "biu":
            raise DataError(f"{src}column '{EXPERIMENT}' is not integer data (dtype {blk.dtype})")
        blk = blk.astype(np.int64, copy=False)
        change = np.flatnonzero(np.diff(blk)) + 1
        starts = ([0] if lo == 0 or int(blk[0]) != bounds[-1][0] else []) + change.tolist()
        for s in starts:
            label = int(blk[s])
            if bounds:
                bounds[-1][2] = lo + s
            if label in seen:
                raise DataError(
                    f"{src}column '{EXPERIMENT}' is not contiguous: experiment {label} (from row "
                    f"{seen[label]}) starts again at {where(lo + s)}; the rows of one experiment "
                    f"must be contiguous"
                )
            seen[label] = lo + s
            bounds.append([label, lo + s, n])
    return [tuple(b) for b in bounds]


def experiment_slices(n: int, experiment=None) -> list[slice]:
    """Contiguous row ranges of the experiments (one slice when ``experiment`` is None); a
    non-integer or non-contiguous column is refused naming the row (the one splitter)."""
    if experiment is None:
        return [slice(0, n)]
    e = np.asarray(experiment)
    if e.shape != (n,):
        raise DataError(f"the experiment column has {e.size} rows, the record {n}")
    return [slice(int(a), int(b)) for _, a, b in _experiment_bounds(e)]


def _as_experiment(value, n: int, source: str = "") -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 1:
        arr = _as_vector(EXPERIMENT, arr, source)
    if arr.dtype.kind not in "biuf":
        src = f"{source}: " if source else ""
        raise DataError(f"{src}column '{EXPERIMENT}' is not integer data (dtype {arr.dtype})")
    if arr.dtype == np.int64:
        return arr
    _experiment_bounds(arr, source)  # refuses non-integer values, naming the row
    return arr.astype(np.int64)


@dataclass(frozen=True, eq=False)
class Record:
    """One measured (or reference) record.

    ``t``, ``r`` and ``rho`` are always present; ``u`` (force) and ``y``
    (measured position) are ``None`` for a reference. ``t, r, u, y`` are 1-D
    float64 arrays of equal length N (converted on construction; a float64
    memory map stays memory-mapped); ``rho`` is ``(N,)`` for one scheduling
    dimension and ``(N, d)`` for columns ``rho_1..rho_d``. ``experiment`` is
    an int64 array (N) numbering contiguous experiments, or None (the record is
    one experiment). ``first_row`` is the file row of this record's row 0 (non-zero
    for the sub-records of :meth:`experiments`), so that messages can name file rows.
    """

    t: np.ndarray
    r: np.ndarray
    rho: np.ndarray
    u: np.ndarray | None = None
    y: np.ndarray | None = None
    source: str = ""
    experiment: np.ndarray | None = None
    first_row: int = 0

    def __post_init__(self):
        lengths = {}
        for name in COLUMNS:
            value = getattr(self, name)
            if value is None:
                if name in REFERENCE_COLUMNS:
                    raise DataError(f"{self._where()}column '{name}' is required")
                continue
            arr = _as_rho(value, self.source) if name == "rho" else _as_vector(name, value, self.source)
            object.__setattr__(self, name, arr)
            lengths[name] = arr.shape[0]
        if self.experiment is not None:
            arr = _as_experiment(self.experiment, lengths["t"], self.source)
            object.__setattr__(self, "experiment", arr)
            lengths[EXPERIMENT] = arr.size
        if len(set(lengths.values())) > 1:
            desc = ", ".join(f"{k}: {v}" for k, v in lengths.items())
            raise DataError(f"{self._where()}columns have unequal lengths ({desc})")
        object.__setattr__(self, "first_row", int(self.first_row))
        bounds = (_experiment_bounds(self.experiment, self.source) if self.experiment is not None
                  else [(None, 0, self.n)])
        object.__setattr__(self, "_bounds", bounds)

    def _where(self) -> str:
        return f"{self.source}: " if self.source else ""

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def dims(self) -> int:
        """Number of dimensions of the scheduling variable (1 for a column ``rho``)."""
        return 1 if self.rho.ndim == 1 else int(self.rho.shape[1])

    @property
    def rho_names(self) -> tuple[str, ...]:
        """File column names of ``rho``: ``('rho',)`` or ``('rho_1', ..., 'rho_d')``."""
        if self.rho.ndim == 1:
            return ("rho",)
        return tuple(f"rho_{k + 1}" for k in range(self.dims))

    @property
    def Ts(self) -> float:
        """Mean sample time [s] (over the steps within the experiments)."""
        steps = sum(stop - start - 1 for _, start, stop in self._bounds)
        if steps < 1:
            raise DataError(f"{self._where()}a sample time needs at least 2 samples")
        span = sum(float(self.t[stop - 1] - self.t[start]) for _, start, stop in self._bounds)
        return span / steps

    @property
    def columns(self) -> tuple[str, ...]:
        """Names of the columns that are present (``rho`` stands for all its dimensions)."""
        names = tuple(c for c in COLUMNS if getattr(self, c) is not None)
        return names + ((EXPERIMENT,) if self.experiment is not None else ())

    def as_dict(self) -> dict[str, np.ndarray]:
        """The present columns as a ``{name: array}`` dict (``rho`` possibly ``(N, d)``)."""
        return {c: getattr(self, c) for c in self.columns}

    def file_columns(self) -> dict[str, np.ndarray]:
        """The columns as they are written to a file: ``rho`` split into ``rho_1..rho_d``."""
        out = {}
        for c in self.columns:
            if c == "rho" and self.rho.ndim == 2:
                for k, name in enumerate(self.rho_names):
                    out[name] = self.rho[:, k]
            else:
                out[c] = getattr(self, c)
        return out

    def experiment_bounds(self) -> list[tuple[int | None, int, int]]:
        """``[(label, start, stop), ...]``: rows ``start:stop`` form experiment ``label``
        (one entry ``(None, 0, n)`` when the record has no ``experiment`` column)."""
        return list(self._bounds)

    @property
    def n_experiments(self) -> int:
        return len(self._bounds)

    def rows(self, start: int, stop: int) -> "Record":
        """The sub-record of rows ``start:stop`` (views, no copy)."""
        def cut(a):
            return None if a is None else a[start:stop]
        return Record(t=cut(self.t), r=cut(self.r), rho=cut(self.rho), u=cut(self.u),
                      y=cut(self.y), source=self.source, experiment=cut(self.experiment),
                      first_row=self.first_row + start)

    def experiments(self) -> Iterator["Record"]:
        """The experiments as sub-records (contiguous rows; the record itself without a column)."""
        if self.experiment is None:
            yield self
            return
        for _, start, stop in self._bounds:
            yield self.rows(start, stop)

    def replace(self, **changes) -> "Record":
        """A copy with some columns replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def reference(self) -> "Record":
        """This record's reference part (``t``, ``r``, ``rho``; ``u``, ``y`` None)."""
        return Record(t=self.t, r=self.r, rho=self.rho, u=None, y=None, source=self.source,
                      experiment=self.experiment, first_row=self.first_row)

    def __repr__(self) -> str:
        src = f" from {self.source!r}" if self.source else ""
        ts = f", Ts={self.Ts:.6g}" if self.n >= 2 else ""
        exp = f", experiments={self.n_experiments}" if self.experiment is not None else ""
        return f"Record(n={self.n}{ts}, columns={','.join(self.columns)}{exp}{src})"


# --------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------


def _check_input_path(path) -> tuple[str, str]:
    """``(path, kind)`` with kind ``.csv``, ``.npz`` or ``dir`` (a folder of .npy columns)."""
    try:
        spath = os.fspath(path)
    except TypeError:
        raise DataError(f"not a file path: {path!r}") from None
    if os.path.isdir(spath):
        if not any(f.endswith(".npy") for f in _listdir(spath)):
            raise DataError(
                f"{spath}: is a directory without .npy files, not a data file (a folder data "
                f"file holds one .npy file per column: t.npy, r.npy, ...)"
            )
        return spath, "dir"
    ext = os.path.splitext(spath)[1].lower()
    if ext not in _SUPPORTED:
        shown = ext if ext else "no extension"
        raise DataError(
            f"{spath}: unsupported file type ({shown}); use .csv, .npz or a folder of .npy files"
        )
    if not os.path.exists(spath):
        raise DataError(f"{spath}: file not found")
    try:
        if os.path.getsize(spath) == 0:
            raise DataError(f"{spath}: file is empty")
    except OSError as exc:
        raise DataError(f"{spath}: cannot read file ({exc.strerror or exc})") from None
    return spath, ext


def _listdir(path: str) -> list[str]:
    try:
        return sorted(os.listdir(path))
    except OSError as exc:
        raise DataError(f"{path}: cannot read directory ({exc.strerror or exc})") from None


def _resolve_columns(path: str, needed: Sequence[str], available: Sequence[str],
                     header_line=None) -> list[str]:
    """The file columns to read for the ``needed`` canonical columns.

    ``rho`` is either one column ``rho`` or the columns ``rho_1..rho_d``
    (numbered without gaps, not both forms); ``experiment`` is added when present.
    """
    numbered: dict[int, str] = {}
    for name in available:
        m = _RHO_K.fullmatch(name)
        if m:
            k = int(m.group(1))
            if k < 1 or m.group(1) != str(k):
                raise DataError(
                    f"{path}: column '{name}': the dimensions of rho are numbered rho_1, rho_2, ... "
                    f"(no rho_0, no leading zeros)"
                )
            numbered[k] = name
    wants_rho = "rho" in needed
    if numbered and wants_rho:
        if "rho" in available:
            first = numbered[min(numbered)]
            raise DataError(
                f"{path}: has both a column 'rho' and '{first}'; give one column 'rho' or the "
                f"columns rho_1..rho_d, not both"
            )
        gaps = [k for k in range(1, max(numbered) + 1) if k not in numbered]
        if gaps:
            found = ", ".join(numbered[k] for k in sorted(numbered))
            raise DataError(
                f"{path}: column 'rho_{gaps[0]}' is missing (found {found}); the dimensions of rho "
                f"must be numbered rho_1..rho_d without gaps"
            )
    multi = bool(numbered) and wants_rho
    required = [c for c in needed if not (multi and c == "rho")]
    _require_columns(path, required, available, header_line=header_line)
    names = []
    for c in needed:
        if c == "rho" and multi:
            names.extend(numbered[k] for k in sorted(numbered))
        else:
            names.append(c)
    if EXPERIMENT in available:
        names.append(EXPERIMENT)
    return names


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _clean_cell(text: str) -> str:
    text = text.strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "\"'":
        text = text[1:-1].strip()
    return text


def _split(line: str) -> list[str]:
    cells = [_clean_cell(c) for c in line.rstrip("\r\n").split(",")]
    return cells


class _CsvLayout:
    """Where the header and the data rows of a csv file are."""

    def __init__(self, path: str):
        self.path = path
        self.names: list[str] = []
        self.header_line = 0  # 1-based line number of the header
        self.data_start = 0   # number of raw lines before the first data line
        self.trailing_comma = False
        self._scan_header()

    def _lines(self):
        with open(self.path, encoding="utf-8-sig", newline="") as f:
            yield from f

    def _scan_header(self):
        comments: list[tuple[int, str]] = []
        try:
            for lineno, raw in enumerate(self._lines(), start=1):
                line = raw.strip()
                if not line:
                    continue
                if line.startswith("#"):
                    comments.append((lineno, line.lstrip("#").strip()))
                    continue
                cells = _split(line)
                if all(_is_number(c) for c in cells if c) and any(cells):
                    # first real line is numeric: the header, if any, was a comment
                    named = [(n, c) for n, c in comments if c and not all(_is_number(x) for x in _split(c))]
                    if not named:
                        raise DataError(
                            f"{self.path}: no header row (line {lineno} is numeric); the first "
                            f"line must name the columns, e.g. {','.join(COLUMNS)}"
                        )
                    self.header_line, header = named[-1]
                    self.data_start = lineno - 1
                else:
                    self.header_line, header = lineno, line
                    self.data_start = lineno
                break
            else:
                if comments:
                    raise DataError(f"{self.path}: no data rows (only comments)")
                raise DataError(f"{self.path}: file is empty")
        except UnicodeDecodeError:
            raise DataError(f"{self.path}: not a text (UTF-8) csv file") from None
        except OSError as exc:
            raise DataError(f"{self.path}: cannot read file ({exc.strerror or exc})") from None
        names = _split(header)
        if len(names) > 1 and names[-1] == "":
            names = names[:-1]
            self.trailing_comma = True
        if any(n == "" for n in names):
            k = names.index("")
            raise DataError(f"{self.path}: header (line {self.header_line}) has an empty name in field {k + 1}")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise DataError(
                f"{self.path}: header (line {self.header_line}) names column(s) more than once: {', '.join(dup)}"
            )
        self.names = names

    def data_lines(self):
        """Yield (line number, stripped line) of every data row."""
        for lineno, raw in enumerate(self._lines(), start=1):
            if lineno <= self.data_start:
                continue
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            yield lineno, line

    def line_of(self, row: int) -> int | None:
        """File line number of data row ``row`` (0-based)."""
        try:
            for k, (lineno, _) in enumerate(self.data_lines()):
                if k == row:
                    return lineno
        except (OSError, UnicodeDecodeError):
            pass
        return None


def _read_csv_slow(layout: _CsvLayout, wanted: Sequence[int]) -> np.ndarray:
    """Line-by-line parse that names the offending line, row and column."""
    names = layout.names
    ncol = len(names)
    rows: list[list[float]] = []
    for row, (lineno, line) in enumerate(layout.data_lines()):
        cells = _split(line)
        if layout.trailing_comma and len(cells) == ncol + 1 and cells[-1] == "":
            cells = cells[:-1]
        if len(cells) != ncol:
            raise DataError(
                f"{layout.path}: line {lineno} (row {row}) has {len(cells)} fields, "
                f"the header has {ncol} ({','.join(names)})"
            )
        values = []
        for j in wanted:
            cell = cells[j]
            try:
                values.append(float(cell))
            except ValueError:
                what = "an empty cell" if cell == "" else f"non-numeric value {cell[:40]!r}"
                raise DataError(
                    f"{layout.path}: line {lineno} (row {row}), column '{names[j]}': {what}"
                ) from None
        rows.append(values)
    if not rows:
        return np.empty((0, len(wanted)))
    return np.asarray(rows, dtype=np.float64)


def _read_csv(layout: _CsvLayout, columns: Sequence[str]):
    path = layout.path
    wanted = [layout.names.index(c) for c in columns]
    data = None
    if not layout.trailing_comma:
        try:
            with open(path, encoding="utf-8-sig", newline="") as f, warnings.catch_warnings():
                warnings.simplefilter("ignore")
                full = np.loadtxt(
                    f, delimiter=",", skiprows=layout.data_start, ndmin=2,
                    dtype=np.float64, comments="#",
                )
            if full.shape[0] == 0 or full.shape[1] == len(layout.names):
                data = full[:, wanted] if full.size else np.empty((0, len(wanted)))
        except (ValueError, IndexError, UnicodeDecodeError):
            data = None
        except OSError as exc:
            raise DataError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    if data is None:
        try:
            data = _read_csv_slow(layout, wanted)
        except UnicodeDecodeError:
            raise DataError(f"{path}: not a text (UTF-8) csv file") from None
        except OSError as exc:
            raise DataError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    arrays = {c: np.ascontiguousarray(data[:, k]) for k, c in enumerate(columns)}
    del data

    def where(row: int) -> str:
        lineno = layout.line_of(row)
        return f"row {row} (line {lineno})" if lineno is not None else f"row {row}"

    return arrays, where


def _require_columns(path: str, columns: Sequence[str], available: Sequence[str], header_line=None):
    missing = [c for c in columns if c not in available]
    if not missing:
        return
    have = ",".join(available) if available else "none"
    plural = "s" if len(missing) > 1 else ""
    msg = f"{path}: missing required column{plural} {', '.join(repr(m) for m in missing)} (found: {have})"
    lower = {a.lower(): a for a in available}
    close = [f"{lower[m.lower()]!r} for {m!r}" for m in missing if m.lower() in lower]
    if close:
        msg += f"; names are case-sensitive ({', '.join(close)})"
    elif header_line is not None and len(available) == 1 and any(s in available[0] for s in ";\t "):
        msg += "; the file must be comma-separated"
    raise DataError(msg)


def _read_npz(path: str, needed: Sequence[str]):
    try:
        archive = np.load(path, allow_pickle=False)
    except PermissionError as exc:
        raise DataError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    except Exception:  # BadZipFile, ValueError, EOFError, UnpicklingError, ...
        raise DataError(f"{path}: not a valid .npz archive") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise DataError(f"{path}: not a .npz archive (holds a single array)")
    with archive:
        columns = _resolve_columns(path, needed, list(archive.files))
        arrays = {}
        for c in columns:
            try:
                raw = archive[c]
            except ValueError:
                raise DataError(f"{path}: column '{c}' holds Python objects, not numbers") from None
            except Exception as exc:  # corrupted member
                raise DataError(f"{path}: column '{c}' cannot be read ({exc})") from None
            arrays[c] = _file_column(c, raw, path)

    def where(row: int) -> str:
        return f"row {row}"

    return arrays, where


def _read_folder(path: str, needed: Sequence[str]):
    files = {f[:-4]: os.path.join(path, f) for f in _listdir(path) if f.endswith(".npy")}
    columns = _resolve_columns(path, needed, list(files))
    arrays = {}
    for c in columns:
        try:
            raw = np.load(files[c], mmap_mode="r", allow_pickle=False)
        except PermissionError as exc:
            raise DataError(
                f"{path}: column '{c}' ({c}.npy) cannot be read ({exc.strerror or exc})"
            ) from None
        except Exception:  # bad magic, truncated header, an object array, ...
            raise DataError(f"{path}: column '{c}' ({c}.npy) is not a valid .npy file of numbers") from None
        arrays[c] = _file_column(c, raw, path)

    def where(row: int) -> str:
        return f"row {row}"

    return arrays, where


def _check_arrays(
    path: str,
    arrays: Mapping[str, np.ndarray],
    where: Callable[[int], str],
    min_samples: int,
) -> list[tuple[int | None, int, int]]:
    """All content checks of a file's columns (block-wise); returns the experiment bounds."""
    lengths = {c: a.size for c, a in arrays.items()}
    if len(set(lengths.values())) > 1:
        desc = ", ".join(f"{c}: {n}" for c, n in lengths.items())
        raise DataError(f"{path}: columns have unequal lengths ({desc})")
    n = next(iter(lengths.values())) if lengths else 0
    if n == 0:
        raise DataError(f"{path}: no data rows")
    if n < min_samples:
        raise DataError(f"{path}: too short: {n} samples, at least {min_samples} needed")
    for c, a in arrays.items():
        for lo, hi in _blocks(0, n, of=(a,)):
            bad = ~np.isfinite(a[lo:hi])
            if bad.any():
                i = lo + int(np.argmax(bad))
                raise DataError(f"{path}: column '{c}' has a non-finite value ({a[i]}) at {where(i)}")
    if EXPERIMENT in arrays:
        bounds = _experiment_bounds(arrays[EXPERIMENT], path, where)
        for label, start, stop in bounds:
            if stop - start < MIN_EXPERIMENT_SAMPLES:
                raise DataError(
                    f"{path}: experiment {label} ({where(start)} to row {stop - 1}) has "
                    f"{stop - start} samples, at least {MIN_EXPERIMENT_SAMPLES} needed"
                )
    else:
        bounds = [(None, 0, n)]
    if "t" in arrays:
        _check_time(path, arrays["t"], where, bounds)
    if "u" in arrays:
        _check_saturation(path, arrays["u"], where)
    release(*arrays.values())
    return bounds


def _check_time(path: str, t: np.ndarray, where: Callable[[int], str],
                bounds: Sequence[tuple[int | None, int, int]] | None = None) -> None:
    """Strictly increasing and uniform within each experiment, one step for all of them.

    The reference step is the median step over the first :data:`BLOCK` rows of the
    first experiment (the median over the whole record for a record of that size).
    """
    bounds = bounds or [(None, 0, t.size)]
    _, s0, e0 = bounds[0]
    if e0 - s0 < 2:
        return
    h = float(np.median(np.diff(t[s0:min(e0, s0 + BLOCK + 1)])))
    last = 0
    for label, start, stop in bounds:
        inside = f" (experiment {label})" if label is not None else ""
        if stop - last > BLOCK:           # hand back the pages read, a block at a time
            release(t)
            last = stop
        for lo, hi in _blocks(start, stop - 1):
            seg = np.asarray(t[lo:hi + 1])
            dt = np.diff(seg)
            nonpos = dt <= 0
            if nonpos.any():
                i = lo + int(np.argmax(nonpos)) + 1
                hint = ""
                if label is None and t[i] < t[i - 1]:
                    hint = ("; if experiments were joined here, number them in an integer "
                            f"'{EXPERIMENT}' column")
                raise DataError(
                    f"{path}: column 't' is not strictly increasing at {where(i)}{inside} "
                    f"(t = {t[i]:.12g} after {t[i - 1]:.12g}){hint}"
                )
            dev = np.abs(dt - h) > JITTER_TOLERANCE * h
            if dev.any():
                k = int(np.argmax(dev))
                i = lo + k + 1
                raise DataError(
                    f"{path}: column 't' is not uniformly sampled at {where(i)}{inside}: step "
                    f"{dt[k]:.9g} s vs median step {h:.9g} s (relative deviation "
                    f"{abs(dt[k] - h) / h:.2g} > {JITTER_TOLERANCE:g}; resample, or write t with "
                    f"more digits)"
                )


def _runs_at(a: np.ndarray, value: float, min_len: int) -> list[tuple[int, int]]:
    """``[(start, length), ...]`` of the runs of ``a == value`` at least ``min_len`` long (block-wise)."""
    runs: list[tuple[int, int]] = []
    open_start = -1  # start of a run that reaches the end of the previous block
    n = a.size
    for lo, hi in _blocks(0, n, of=(a,)):
        mask = np.asarray(a[lo:hi]) == value
        padded = np.concatenate(([False], mask, [False])).astype(np.int8)
        edges = np.diff(padded)
        starts = (np.flatnonzero(edges == 1) + lo).tolist()
        ends = (np.flatnonzero(edges == -1) + lo).tolist()
        if open_start >= 0:
            if starts and starts[0] == lo:
                starts[0] = open_start
            elif lo - open_start >= min_len:
                runs.append((open_start, lo - open_start))
            open_start = -1
        if ends and ends[-1] == hi and hi < n:
            open_start = starts.pop()
            ends.pop()
        runs.extend((s, e - s) for s, e in zip(starts, ends) if e - s >= min_len)
    return runs


def quantisation_step(x, max_samples: int | None = None) -> float | None:
    """The step q of a quantised signal (all values on a grid ``x0 + k q``), or None.

    Judged on the first ``max_samples`` values: the signal counts as quantised
    when all gaps between its sorted distinct values are whole multiples (to
    1e-3) of the smallest one.
    """
    s = np.asarray(x[:max_samples or BLOCK], dtype=float)
    if s.size < MIN_QUANTUM_SAMPLES:
        return None
    v = np.unique(s)
    if v.size < 3:
        return None
    span = float(v[-1] - v[0])
    keep = np.concatenate(([True], np.diff(v) > 1e-9 * span))
    v = v[keep]
    gaps = np.diff(v)
    if gaps.size < 2:
        return None
    q = float(gaps.min())
    ratio = gaps / q
    if np.all(np.abs(ratio - np.round(ratio)) < QUANTUM_TOL):
        return q
    return None


def _clip_excess(u: np.ndarray, start: int, length: int, value: float, sign: float) -> float:
    """How far a quadratic through the samples beside a run at ``value`` rises beyond it."""
    n = u.size
    m = min(max(length // 2, SATURATION_MIN_RUN), 5 * SATURATION_MIN_RUN)  # the shoulders only
    left = np.arange(max(0, start - m), start)
    right = np.arange(start + length, min(n, start + length + m))
    idx = np.concatenate([left, right])
    if left.size < 3 or right.size < 3:
        return math.inf  # the run touches an end of the record: cannot tell
    centre = start + (length - 1) / 2
    coef = np.polyfit(idx - centre, np.asarray(u[idx], dtype=float), 2)
    inside = np.arange(start, start + length) - centre
    return float(np.max(sign * (np.polyval(coef, inside) - value)))


def _check_saturation(path: str, u: np.ndarray, where: Callable[[int], str]) -> None:
    n = u.size
    refuse_constant(f"{path}: ", "u", u)
    lo, hi = column_range(u)
    limit = max(SATURATION_MIN_RUN, math.ceil(SATURATION_FRACTION * n))
    q = None
    for label, value, sign in (("maximum", hi, 1.0), ("minimum", lo, -1.0)):
        runs = _runs_at(u, value, limit)
        if not runs:
            continue
        if q is None:
            q = quantisation_step(u) or 0.0
        for start, run in sorted(runs, key=lambda r: -r[1]):
            if q > 0:
                excess = _clip_excess(u, start, run, value, sign)
                if excess <= SATURATION_EXCESS_STEPS * q:
                    continue  # a smooth peak of a quantised force, not a clip
                beyond = (f"; its neighbours point to {value + sign * excess:.6g}"
                          if math.isfinite(excess) else "")
            else:
                beyond = ""
            raise DataError(
                f"{path}: column 'u' is saturated: {run} consecutive samples sit exactly at its "
                f"{label} {value:.6g} from {where(start)} (clipped actuator?{beyond})"
            )


def load_record(path, columns: Sequence[str] = COLUMNS, min_samples: int = MIN_SAMPLES) -> Record:
    """Read and check a record from a ``.csv`` or ``.npz`` file or a folder of ``.npy`` files.

    ``columns`` are the required columns (``t``, ``r`` and ``rho`` are always
    required; ``u`` and ``y`` are returned as ``None`` unless requested; the
    optional ``experiment`` column is read when present). A folder's columns stay
    memory-mapped (except ``rho_1..rho_d``, which are stacked into one array).
    Raises :class:`DataError` with a one-line message on any problem.
    """
    columns = tuple(dict.fromkeys(columns))
    unknown = [c for c in columns if c not in COLUMNS]
    if unknown:
        raise DataError(f"unknown column(s) requested: {', '.join(unknown)}; known: {','.join(COLUMNS)}")
    needed = tuple(c for c in COLUMNS if c in columns or c in REFERENCE_COLUMNS)
    spath, kind = _check_input_path(path)
    if kind == ".csv":
        layout = _CsvLayout(spath)
        names = _resolve_columns(spath, needed, layout.names, header_line=layout.header_line)
        arrays, where = _read_csv(layout, names)
    elif kind == ".npz":
        arrays, where = _read_npz(spath, needed)
    else:
        arrays, where = _read_folder(spath, needed)
    _check_arrays(spath, arrays, where, int(min_samples))
    rho_cols = [c for c in arrays if _RHO_K.fullmatch(c)]
    rho = np.column_stack([arrays[c] for c in rho_cols]) if rho_cols else arrays["rho"]
    return Record(
        t=arrays["t"], r=arrays["r"], rho=rho,
        u=arrays.get("u"), y=arrays.get("y"), source=spath,
        experiment=arrays.get(EXPERIMENT),
    )


def load_reference(path, min_samples: int = MIN_REFERENCE_SAMPLES) -> Record:
    """Read a reference file: only ``t``, ``r`` and ``rho`` are needed (``u``, ``y`` None)."""
    return load_record(path, columns=REFERENCE_COLUMNS, min_samples=min_samples)


def release(*columns) -> None:
    """Hand the pages of memory-mapped columns back to the kernel (``madvise(MADV_DONTNEED)``).

    A folder's columns are memory maps: every page that a check or a batch reads stays in the
    process's resident memory until the map is unmapped, so a pass over a 1e8-row folder would hold
    the whole file (0.8 GB a column).  After a pass, the pages are dropped from the process (the file
    stays in the page cache and is read again on the next touch); other arrays are left alone."""
    if not hasattr(mmap, "MADV_DONTNEED"):
        return
    for col in columns:
        obj, m = col, None
        while obj is not None and m is None:      # a view's base chain ends at the map
            m = obj if isinstance(obj, mmap.mmap) else getattr(obj, "_mmap", None)
            obj = getattr(obj, "base", None)
        if isinstance(m, mmap.mmap):
            try:
                m.madvise(mmap.MADV_DONTNEED)
            except (OSError, ValueError):    # a closed or special map: nothing to hand back
                pass


def column_range(col) -> tuple[float, float]:
    """``(min, max)`` of a column, block by block (a memory-mapped column is never read whole)."""
    n = col.shape[0]
    return (min(float(np.min(col[a:b])) for a, b in _blocks(0, n, of=(col,))),
            max(float(np.max(col[a:b])) for a, b in _blocks(0, n, of=(col,))))


def constant_value(col) -> float | None:
    """The one judgement of a constant column: its value when its range is at most
    :data:`CONSTANT_RTOL` of its magnitude (at least 1), else None."""
    lo, hi = column_range(col)
    return lo if hi - lo <= CONSTANT_RTOL * max(1.0, abs(lo), abs(hi)) else None


_NOTHING = {"y": "no motion (is the encoder connected?)", "u": "no excitation"}


def refuse_constant(src: str, name: str, col, rows: tuple[int, int] | None = None) -> None:
    """Refuse a constant measured column (``y``: no motion, ``u``: no excitation) in one line."""
    value = constant_value(col)
    if value is not None:
        where = f" over rows {rows[0]}-{rows[1]}" if rows else ""
        raise DataError(f"{src}column '{name}' is constant ({value:.6g}){where}; the record has {_NOTHING[name]}")


def check_rho_spread(record: Record, what: str = "identify") -> None:
    """Refuse a record whose scheduling variable ``rho`` (or one of its dimensions) is constant
    (:func:`constant_value`) or takes fewer than :data:`MIN_RHO_VALUES` values: the verdict on rho
    for identify and diagnose (:func:`lpvff.data.faults.screen` applies it)."""
    rho = np.asarray(record.rho)
    src = f"{record.source}: " if record.source else ""
    if rho.shape[0] == 0:
        raise DataError(f"{src}column 'rho' is empty; cannot {what}")
    cols = [rho] if rho.ndim == 1 else [rho[:, k] for k in range(rho.shape[1])]
    for name, col in zip(record.rho_names, cols):
        lo, hi = column_range(col)
        distinct = int(np.unique(col[:BLOCK]).size)
        if constant_value(col) is not None or distinct < MIN_RHO_VALUES:
            raise DataError(
                f"{src}column '{name}' has (almost) no spread (range {hi - lo:.3g}, {distinct} distinct "
                f"value{'s' if distinct != 1 else ''}); cannot {what} a rho-dependent model"
            )


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------


def check_json_depth(path, what: str = "model file", limit: int = MAX_JSON_DEPTH) -> None:
    """Refuse, in one line, a JSON file nested more than ``limit`` levels deep (before it is parsed:
    the parser and the code that walks its result would recurse once per level)."""
    spath = os.fspath(path)
    try:
        with open(spath, "rb") as f:
            raw = f.read()
    except OSError:
        return                          # the reader names a missing or unreadable file itself
    text = _JSON_STRING.sub('""', raw.decode("utf-8", errors="replace"))
    b = np.frombuffer(text.encode("utf-8", errors="replace"), dtype=np.uint8)
    step = (np.isin(b, (ord("["), ord("{"))).astype(np.int64)
            - np.isin(b, (ord("]"), ord("}"))).astype(np.int64))
    depth = int(np.max(np.cumsum(step))) if step.size else 0
    if depth > limit:
        raise DataError(f"{spath}: the {what} is nested {depth} levels deep (more than {limit}); "
                        f"not a {what} (a model file is a few levels deep)")


def check_output_path(path, what: str = "output") -> str:
    """Refuse an output path whose directory does not exist, or that is a directory."""
    try:
        spath = os.fspath(path)
    except TypeError:
        raise DataError(f"not a file path for the {what}: {path!r}") from None
    if spath == "":
        raise DataError(f"empty file name for the {what}")
    parent = os.path.dirname(spath) or "."
    if not os.path.isdir(parent):
        raise DataError(f"cannot write {what} {spath}: directory {parent} does not exist")
    if os.path.isdir(spath):
        raise DataError(f"cannot write {what} {spath}: it is a directory")
    return spath


class StagedFiles:
    """Files written as temporary files beside their final paths and renamed into place together
    (:meth:`commit`), or removed (:meth:`discard`): a failure half-way leaves no output and no
    temporary file.  The one staged writer of the package (:func:`atomic_write`, the command line)."""

    def __init__(self):
        self._staged: list[tuple[str, str]] = []  # (temp path, final path)

    def _temp(self, final: str) -> str:
        parent = os.path.dirname(final) or "."
        base = os.path.basename(final)
        ext = os.path.splitext(base)[1]
        fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=f".tmp{ext}", dir=parent)
        os.close(fd)
        self._staged.append((tmp, final))
        return tmp

    def stage_file(self, final, write: Callable, binary: bool = False) -> None:
        """Stage ``final`` written by ``write(open temporary file)``."""
        tmp = self._temp(os.fspath(final))
        mode = "wb" if binary else "w"
        kwargs = {} if binary else {"encoding": "utf-8", "newline": "\n"}
        with open(tmp, mode, **kwargs) as f:
            write(f)

    def stage_text(self, final, text: str) -> None:
        self.stage_file(final, lambda f: f.write(text))

    def stage_with(self, final, write: Callable[[str], object]) -> None:
        """Stage a file written by ``write(temporary path)`` (e.g. a matplotlib figure)."""
        final = os.fspath(final)
        tmp = self._temp(final)
        write(tmp)
        if not os.path.exists(tmp) or os.path.getsize(tmp) == 0:
            raise LpvffError(f"nothing was written for {final}")

    def commit(self) -> None:
        for tmp, final in self._staged:
            os.replace(tmp, final)
        self._staged = []

    def discard(self) -> None:
        for tmp, _ in self._staged:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        self._staged = []


def atomic_write(path, write: Callable, binary: bool = False) -> None:
    """Write ``path`` through a temporary file in the same directory, then rename (:class:`StagedFiles`).

    ``write`` receives the open temporary file. On any failure the temporary
    file is removed and ``path`` is left untouched.
    """
    staged = StagedFiles()
    try:
        staged.stage_file(path, write, binary)
        staged.commit()
    finally:
        staged.discard()


def write_csv(f, columns: Mapping) -> None:
    """Write equal-length columns ``{name: array}`` as CSV to the open text file ``f``: a header line,
    then every value with 17 significant digits (a float round-trips), in blocks of rows.  The one CSV
    writer of the package (data files, and the command line's feedforward and lookup tables)."""
    names = list(columns)
    f.write(",".join(names) + "\n")
    n = np.size(next(iter(columns.values()))) if names else 0
    for lo, hi in _blocks(0, n):
        table = np.column_stack([np.asarray(columns[c], dtype=float).reshape(-1)[lo:hi] for c in names])
        np.savetxt(f, table, fmt="%.17g", delimiter=",")


def _mapping_of(record_or_mapping) -> dict[str, np.ndarray]:
    if isinstance(record_or_mapping, Record):
        return record_or_mapping.file_columns()
    if not isinstance(record_or_mapping, Mapping):
        raise DataError("save_record needs a Record or a mapping of column name to array")
    out = {}
    for name, value in record_or_mapping.items():
        name = str(name)
        if not name or "," in name or "\n" in name or os.sep in name:
            raise DataError(f"invalid column name {name!r}")
        arr = np.asarray(value)
        if name == EXPERIMENT and arr.dtype.kind in "biu":
            out[name] = arr.reshape(-1).astype(np.int64)
        elif name == "rho" and arr.ndim == 2 and arr.shape[0] != 1 and arr.shape[1] > 1:
            for k in range(arr.shape[1]):
                out[f"rho_{k + 1}"] = _as_vector(f"rho_{k + 1}", arr[:, k])
        else:
            out[name] = _as_vector(name, value)
    lengths = {c: a.size for c, a in out.items()}
    if len(set(lengths.values())) > 1:
        desc = ", ".join(f"{c}: {n}" for c, n in lengths.items())
        raise DataError(f"columns have unequal lengths ({desc})")
    if not out:
        raise DataError("save_record: no columns to write")
    return out


def _save_folder(spath: str, arrays: Mapping[str, np.ndarray]) -> None:
    parent = os.path.dirname(os.path.abspath(spath))
    if not os.path.isdir(parent):
        raise DataError(f"cannot write record {spath}: directory {parent} does not exist")
    if os.path.exists(spath) and not os.path.isdir(spath):
        raise DataError(f"cannot write record {spath}: it exists and is not a folder")
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(spath)}.", suffix=".tmp", dir=parent)
    try:
        for name, arr in arrays.items():
            out = np.lib.format.open_memmap(os.path.join(tmp, f"{name}.npy"), mode="w+",
                                            dtype=arr.dtype, shape=arr.shape)
            for lo, hi in _blocks(0, arr.size):
                out[lo:hi] = arr[lo:hi]
            out.flush()
            del out
        if os.path.isdir(spath):
            shutil.rmtree(spath)
        os.replace(tmp, spath)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def save_record(path, record_or_mapping) -> None:
    """Write a record (or ``{name: array}``) as ``.csv`` (header row), ``.npz``, or a folder.

    A path without an extension (or an existing folder) is written as a folder of
    ``.npy`` files, one per column (block-wise, so a memory-mapped record is
    copied without loading it). A ``rho`` of shape ``(N, d)`` is written as the
    columns ``rho_1..rho_d``; an ``experiment`` column as integers. Values are
    written with 17 significant digits, so a csv round trip is exact. The file is
    replaced atomically.
    """
    try:
        raw = os.fspath(path)
    except TypeError:
        raise DataError(f"not a file path for the record: {path!r}") from None
    ext = os.path.splitext(raw)[1].lower()
    if ext == "" or os.path.isdir(raw):
        _save_folder(raw, _mapping_of(record_or_mapping))
        return
    spath = check_output_path(path, "record")
    if ext not in _SUPPORTED:
        raise DataError(
            f"{spath}: unsupported file type ({ext}); use .csv, .npz or a path without "
            f"extension (a folder of .npy files)"
        )
    arrays = _mapping_of(record_or_mapping)
    if ext == ".csv":
        atomic_write(spath, lambda f: write_csv(f, arrays))
    else:
        atomic_write(spath, lambda f: np.savez(f, **arrays), binary=True)
