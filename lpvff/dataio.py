"""Reading, checking and writing measured records.

A record is a set of equally long, uniformly sampled signals stored either as

* ``.csv``: one header row with the column names, then one comma-separated row
  per sample (blank lines and lines starting with ``#`` after the header are
  skipped; a header written as ``# t,r,rho,...`` by :func:`numpy.savetxt` is
  accepted), or
* ``.npz``: one 1-D array per column (an ``(N, 1)`` or ``(1, N)`` array is
  flattened).

Columns (SI units): ``t`` time [s], ``r`` reference position [m], ``rho``
scheduling variable, ``u`` actuator force [N], ``y`` measured position [m].
Extra columns are ignored.

Every problem with a file is raised as :class:`~lpvff.errors.DataError` with a
single-line message naming the file and, where relevant, the column and row.
Rows are counted from 0 over the samples (the first data row is row 0); for a
csv file the message also gives the line number in the file.
"""

from __future__ import annotations

import math
import os
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lpvff.errors import DataError

__all__ = [
    "Record",
    "load_record",
    "load_reference",
    "save_record",
    "check_rho_spread",
    "check_output_path",
    "atomic_write",
    "COLUMNS",
    "REFERENCE_COLUMNS",
    "JITTER_TOLERANCE",
]

#: All columns of a measured record, in their canonical order.
COLUMNS = ("t", "r", "rho", "u", "y")
#: The columns a reference file needs.
REFERENCE_COLUMNS = ("t", "r", "rho")
#: Accepted relative deviation of a time step from the median time step.
JITTER_TOLERANCE = 1e-4
#: Saturation: a run at the extreme value of ``u`` is refused when it is at
#: least this fraction of the record *and* at least SATURATION_MIN_RUN samples.
SATURATION_FRACTION = 0.01
SATURATION_MIN_RUN = 10

_SUPPORTED = (".csv", ".npz")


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
    return np.ascontiguousarray(arr, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Record:
    """One measured (or reference) record.

    ``t``, ``r`` and ``rho`` are always present; ``u`` (force) and ``y``
    (measured position) are ``None`` for a reference. All arrays are 1-D
    float64 arrays of equal length (converted on construction).
    """

    t: np.ndarray
    r: np.ndarray
    rho: np.ndarray
    u: np.ndarray | None = None
    y: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        lengths = {}
        for name in COLUMNS:
            value = getattr(self, name)
            if value is None:
                if name in REFERENCE_COLUMNS:
                    raise DataError(f"{self._where()}column '{name}' is required")
                continue
            arr = _as_vector(name, value, self.source)
            object.__setattr__(self, name, arr)
            lengths[name] = arr.size
        if len(set(lengths.values())) > 1:
            desc = ", ".join(f"{k}: {v}" for k, v in lengths.items())
            raise DataError(f"{self._where()}columns have unequal lengths ({desc})")

    def _where(self) -> str:
        return f"{self.source}: " if self.source else ""

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def Ts(self) -> float:
        """Mean sample time [s]."""
        if self.n < 2:
            raise DataError(f"{self._where()}a sample time needs at least 2 samples")
        return float((self.t[-1] - self.t[0]) / (self.n - 1))

    @property
    def columns(self) -> tuple[str, ...]:
        """Names of the columns that are present."""
        return tuple(c for c in COLUMNS if getattr(self, c) is not None)

    def as_dict(self) -> dict[str, np.ndarray]:
        """The present columns as a ``{name: array}`` dict."""
        return {c: getattr(self, c) for c in self.columns}

    def reference(self) -> "Record":
        """This record's reference part (``t``, ``r``, ``rho``; ``u``, ``y`` None)."""
        return Record(t=self.t, r=self.r, rho=self.rho, u=None, y=None, source=self.source)

    def __repr__(self) -> str:
        src = f" from {self.source!r}" if self.source else ""
        ts = f", Ts={self.Ts:.6g}" if self.n >= 2 else ""
        return f"Record(n={self.n}{ts}, columns={','.join(self.columns)}{src})"


# --------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------


def _check_input_path(path) -> tuple[str, str]:
    try:
        spath = os.fspath(path)
    except TypeError:
        raise DataError(f"not a file path: {path!r}") from None
    ext = os.path.splitext(spath)[1].lower()
    if ext not in _SUPPORTED:
        shown = ext if ext else "no extension"
        raise DataError(f"{spath}: unsupported file type ({shown}); use .csv or .npz")
    if not os.path.exists(spath):
        raise DataError(f"{spath}: file not found")
    if os.path.isdir(spath):
        raise DataError(f"{spath}: is a directory, not a data file")
    try:
        if os.path.getsize(spath) == 0:
            raise DataError(f"{spath}: file is empty")
    except OSError as exc:
        raise DataError(f"{spath}: cannot read file ({exc.strerror or exc})") from None
    return spath, ext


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


def _read_csv(path: str, columns: Sequence[str]):
    layout = _CsvLayout(path)
    _require_columns(path, columns, layout.names, header_line=layout.header_line)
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


def _read_npz(path: str, columns: Sequence[str]):
    try:
        archive = np.load(path, allow_pickle=False)
    except PermissionError as exc:
        raise DataError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    except Exception:  # BadZipFile, ValueError, EOFError, UnpicklingError, ...
        raise DataError(f"{path}: not a valid .npz archive") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise DataError(f"{path}: not a .npz archive (holds a single array)")
    with archive:
        names = list(archive.files)
        _require_columns(path, columns, names)
        arrays = {}
        for c in columns:
            try:
                raw = archive[c]
            except ValueError:
                raise DataError(f"{path}: column '{c}' holds Python objects, not numbers") from None
            except Exception as exc:  # corrupted member
                raise DataError(f"{path}: column '{c}' cannot be read ({exc})") from None
            arrays[c] = _as_vector(c, raw, path)

    def where(row: int) -> str:
        return f"row {row}"

    return arrays, where


def _check_arrays(
    path: str,
    arrays: Mapping[str, np.ndarray],
    where: Callable[[int], str],
    min_samples: int,
) -> None:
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
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.argmax(bad))
            raise DataError(f"{path}: column '{c}' has a non-finite value ({a[i]}) at {where(i)}")
    if "t" in arrays:
        _check_time(path, arrays["t"], where)
    if "u" in arrays:
        _check_saturation(path, arrays["u"], where)


def _check_time(path: str, t: np.ndarray, where: Callable[[int], str]) -> None:
    if t.size < 2:
        return
    dt = np.diff(t)
    nonpos = dt <= 0
    if nonpos.any():
        i = int(np.argmax(nonpos)) + 1
        raise DataError(
            f"{path}: column 't' is not strictly increasing at {where(i)} "
            f"(t = {t[i]:.12g} after {t[i - 1]:.12g})"
        )
    h = float(np.median(dt))
    dev = np.abs(dt - h) > JITTER_TOLERANCE * h
    if dev.any():
        i = int(np.argmax(dev)) + 1
        raise DataError(
            f"{path}: column 't' is not uniformly sampled at {where(i)}: step {dt[i - 1]:.9g} s vs "
            f"median step {h:.9g} s (relative deviation {abs(dt[i - 1] - h) / h:.2g} > "
            f"{JITTER_TOLERANCE:g}; resample, or write t with more digits)"
        )


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """Length and start index of the longest run of True in ``mask``."""
    if not mask.any():
        return 0, -1
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    edges = np.diff(padded)
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    lengths = ends - starts
    k = int(np.argmax(lengths))
    return int(lengths[k]), int(starts[k])


def _check_saturation(path: str, u: np.ndarray, where: Callable[[int], str]) -> None:
    n = u.size
    lo, hi = float(u.min()), float(u.max())
    if lo == hi:
        raise DataError(f"{path}: column 'u' is constant ({hi:.6g}); the record has no excitation")
    limit = max(SATURATION_MIN_RUN, math.ceil(SATURATION_FRACTION * n))
    for label, value in (("maximum", hi), ("minimum", lo)):
        run, start = _longest_run(u == value)
        if run >= limit:
            raise DataError(
                f"{path}: column 'u' is saturated: {run} consecutive samples sit exactly at its "
                f"{label} {value:.6g} from {where(start)} (clipped actuator?)"
            )


def load_record(path, columns: Sequence[str] = COLUMNS, min_samples: int = 100) -> Record:
    """Read and check a record from a ``.csv`` or ``.npz`` file.

    ``columns`` are the required columns (``t``, ``r`` and ``rho`` are always
    required; ``u`` and ``y`` are returned as ``None`` unless requested).
    Raises :class:`DataError` with a one-line message on any problem.
    """
    columns = tuple(dict.fromkeys(columns))
    unknown = [c for c in columns if c not in COLUMNS]
    if unknown:
        raise DataError(f"unknown column(s) requested: {', '.join(unknown)}; known: {','.join(COLUMNS)}")
    needed = tuple(c for c in COLUMNS if c in columns or c in REFERENCE_COLUMNS)
    spath, ext = _check_input_path(path)
    if ext == ".csv":
        arrays, where = _read_csv(spath, needed)
    else:
        arrays, where = _read_npz(spath, needed)
    _check_arrays(spath, arrays, where, int(min_samples))
    return Record(
        t=arrays["t"], r=arrays["r"], rho=arrays["rho"],
        u=arrays.get("u"), y=arrays.get("y"), source=spath,
    )


def load_reference(path, min_samples: int = 10) -> Record:
    """Read a reference file: only ``t``, ``r`` and ``rho`` are needed (``u``, ``y`` None)."""
    return load_record(path, columns=REFERENCE_COLUMNS, min_samples=min_samples)


def check_rho_spread(record: Record, what: str = "identify") -> None:
    """Refuse a record whose scheduling variable ``rho`` (almost) does not vary."""
    rho = np.asarray(record.rho, dtype=float)
    src = f"{record.source}: " if record.source else ""
    if rho.size == 0:
        raise DataError(f"{src}column 'rho' is empty; cannot {what}")
    span = float(np.ptp(rho))
    scale = max(1.0, float(np.max(np.abs(rho))))
    distinct = int(np.unique(rho).size)
    if span <= 1e-9 * scale or distinct < 5:
        raise DataError(
            f"{src}column 'rho' has (almost) no spread (range {span:.3g}, {distinct} distinct "
            f"value{'s' if distinct != 1 else ''}); cannot {what} a rho-dependent model"
        )


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------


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


def atomic_write(path, write: Callable, binary: bool = False) -> None:
    """Write ``path`` through a temporary file in the same directory, then rename.

    ``write`` receives the open temporary file. On any failure the temporary
    file is removed and ``path`` is left untouched.
    """
    spath = os.fspath(path)
    parent = os.path.dirname(spath) or "."
    base = os.path.basename(spath)
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=".tmp", dir=parent)
    try:
        mode = "wb" if binary else "w"
        kwargs = {} if binary else {"encoding": "utf-8", "newline": "\n"}
        with os.fdopen(fd, mode, **kwargs) as f:
            write(f)
        os.replace(tmp, spath)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _mapping_of(record_or_mapping) -> dict[str, np.ndarray]:
    if isinstance(record_or_mapping, Record):
        return record_or_mapping.as_dict()
    if not isinstance(record_or_mapping, Mapping):
        raise DataError("save_record needs a Record or a mapping of column name to array")
    out = {}
    for name, value in record_or_mapping.items():
        name = str(name)
        if not name or "," in name or "\n" in name:
            raise DataError(f"invalid column name {name!r}")
        out[name] = _as_vector(name, value)
    lengths = {c: a.size for c, a in out.items()}
    if len(set(lengths.values())) > 1:
        desc = ", ".join(f"{c}: {n}" for c, n in lengths.items())
        raise DataError(f"columns have unequal lengths ({desc})")
    if not out:
        raise DataError("save_record: no columns to write")
    return out


def save_record(path, record_or_mapping) -> None:
    """Write a record (or ``{name: 1-D array}``) as ``.csv`` (header row) or ``.npz``.

    Values are written with 17 significant digits, so a csv round trip is exact.
    The file is replaced atomically.
    """
    spath = check_output_path(path, "record")
    ext = os.path.splitext(spath)[1].lower()
    if ext not in _SUPPORTED:
        raise DataError(f"{spath}: unsupported file type ({ext or 'no extension'}); use .csv or .npz")
    arrays = _mapping_of(record_or_mapping)
    if ext == ".csv":
        names = list(arrays)
        table = np.column_stack([arrays[c] for c in names])

        def write(f):
            f.write(",".join(names) + "\n")
            np.savetxt(f, table, fmt="%.17g", delimiter=",")

        atomic_write(spath, write)
    else:
        atomic_write(spath, lambda f: np.savez(f, **arrays), binary=True)
