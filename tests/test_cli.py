"""Tests of the command line (lpvff.cli.main) on real results.

The numerical functions the commands call (the benchmark's ``run``, ``identify_record``, ``diagnose``)
are wrapped where the command line looks them up: the wrappers run the real computation (on a small
benchmark, the record the command passes, one shared real diagnosis), record what they were handed,
and on request break the result, so that these tests check argument passing, what is printed against
the result it renders, JSON writing, exit codes, one-line errors and the rule that nothing is written
on failure. Bad-input tests run the real ``python -m lpvff`` in a subprocess: they fail while loading
the data.
"""

import csv
import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from lpvff.studies import benchmark
from lpvff.cli import main as cli
from lpvff.diagnosis import search as diagnosis
from lpvff.cli.main import main, to_jsonable
from lpvff.data.io import Record, save_record
from lpvff.errors import LpvffError, SolverError


# ---------------------------------------------------------------- helpers


def make_columns(n=300, Ts=1e-3):
    t = np.arange(n) * Ts
    r = 0.05 * (1 - np.cos(2 * np.pi * t / (n * Ts)))
    return {"t": t, "r": r, "rho": r.copy(), "u": np.sin(2 * np.pi * 5 * t) + 0.2 * t,
            "y": r + 1e-7 * np.cos(7 * t)}


@pytest.fixture
def data_file(tmp_path):
    path = tmp_path / "data.csv"
    save_record(path, make_columns())
    return path


_HOME = {"identify_record": cli, "diagnose": diagnosis, "run": benchmark}


def install(monkeypatch, **attrs):
    """Replace the numerical functions the command line calls by wrappers (where it looks them up:
    ``identify_record`` in lpvff.cli.main, the lazily imported ``diagnose`` and the benchmark's ``run``
    in their modules)."""
    for k, v in attrs.items():
        monkeypatch.setattr(_HOME[k], k, v)


def one_error_line(err, command):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"lpvff {command}: error: "), err
    assert "Traceback" not in err
    return lines[0]


def listing(directory):
    return sorted(p.name for p in directory.iterdir())


#: The Section 5 example, made small: a 0.2 m move on a 4 ms grid (700 samples), two RK4 substeps
#: per sample, without the true-parameter runs (about 3 s against the full benchmark's 15 s).
SMALL_BENCHMARK = dict(rho_end=0.4, n_samples=700, Ts=4e-3, substeps=2)


@pytest.fixture(scope="module")
def small_benchmark():
    """One real benchmark run (lpvff.studies.benchmark.run) on SMALL_BENCHMARK's settings."""
    settings = dataclasses.replace(benchmark.BenchmarkSettings(), **SMALL_BENCHMARK)
    return benchmark.run(settings, with_true=False)


def real_identify_result(record, spec=None, solver="scalable", **kw):
    """The command's own computation (``identify_record``) on the record the command line passes: the
    tests below wrap it to see what the command line hands over, and read a real result."""
    from lpvff.identification.batches import identify_record

    return identify_record(record, spec=spec, solver=solver, **kw)


class RecordedDiagnosis:
    """A real diagnosis (``real_diagnosis``) as the command line's ``diagnose`` returns it, with the
    arguments it was called with recorded; on request its figure fails to draw or its feedforward has
    the wrong length."""

    def __init__(self, result, record, spec, validation, fail_plot=False, ff_len=None):
        # the real result reports validation errors only when the command line passed a record
        self.result = result if validation is not None else dataclasses.replace(
            result, validation=None, validation_record=None)
        self.record, self.spec, self.validation = record, spec, validation
        self.fail_plot, self.ff_len = fail_plot, ff_len
        self.reference = None

    def to_dict(self):
        return self.result.to_dict()

    def summary(self):
        return self.result.summary()

    def feedforward(self, reference):
        self.reference = reference
        t, before, after = self.result.feedforward(reference)
        n = reference.n if self.ff_len is None else self.ff_len
        return t[:n], before[:n], after[:n]

    def plot(self):
        if self.fail_plot:
            raise ValueError("cannot draw the figure")
        return self.result.plot()


class FakeFigure:
    def savefig(self, path, **kw):
        with open(path, "wb") as f:
            f.write(b"\x89PNG fake")


@pytest.fixture(scope="module")
def real_diagnosis():
    """One real diagnosis, shared by the command-line tests: a simulated two-mass axis with Coulomb
    friction (0.3 N), diagnosed from the paper's model, its own record as the validation."""
    from lpvff.diagnosis.search import diagnose
    from lpvff.systems.simulation import simulate
    from lpvff.systems.trajectory import Bounds, multi_move

    traj = multi_move([0.2, 0.8, 0.3], Bounds(0.5, 1, 4, 16), Ts=2e-3, dwell=0.2)
    n = int(round(traj.duration / 2e-3)) + 1
    data = simulate(traj, Ts=2e-3, substeps=2, noise=1e-7 * np.random.default_rng(7).standard_normal(n),
                    disturbance=lambda t, x: -0.3 * np.tanh(x[2] / 1e-3))
    record = Record(**data.as_columns())
    return diagnose(record, validation=record)


@pytest.fixture
def fake_diagnose(monkeypatch, real_diagnosis):
    calls = []

    def diagnose(record, spec=None, validation=None, **kw):
        result = RecordedDiagnosis(real_diagnosis, record, spec, validation, **calls_options)
        calls.append(result)
        return result

    calls_options = {}
    install(monkeypatch, diagnose=diagnose)
    diagnose.calls = calls
    diagnose.options = calls_options
    return diagnose


# ---------------------------------------------------------------- parsing


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "benchmark" in out and "identify" in out and "diagnose" in out
    for command, flags in [("identify", ["--solver", "--json", "exact", "scalable"]),
                           ("diagnose", ["--validation", "--reference", "--json", "--feedforward", "--plot"]),
                           ("benchmark", ["--json"])]:
        with pytest.raises(SystemExit) as info:
            main([command, "--help"])
        assert info.value.code == 0
        out = capsys.readouterr().out
        assert all(f in out for f in flags)


@pytest.mark.parametrize("argv", [[], ["identify"], ["identify", "x.csv", "--solver", "fast"], ["frobnicate"]])
def test_usage_errors_exit_2_one_line(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "error" in err


# ---------------------------------------------------------------- benchmark


def test_benchmark_prints_table_and_writes_json(monkeypatch, small_benchmark, tmp_path, capsys):
    install(monkeypatch, run=lambda: small_benchmark)
    out_json = tmp_path / "bench.json"
    assert main(["benchmark", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert small_benchmark.summary() in out
    # the printed table, read back, against the result's runs: the tracking error of each closed
    # loop recomputed here from its reference and true position, the paper's values and the ratio
    rows = {line.split()[0]: line.split() for line in out.splitlines()
            if line.split() and line.split()[0] in benchmark.PAPER_RMS}
    assert set(rows) == {"lti", "static_lpv", "dynamic_lpv"}
    for name, run in small_benchmark.runs.items():
        rms = float(np.sqrt(np.mean((run.r - run.y_true) ** 2)))
        ours, paper, ratio = (float(v) for v in rows[name][1:4])
        assert ours == pytest.approx(rms, rel=5e-3)
        assert paper == benchmark.PAPER_RMS[name]
        assert ratio == pytest.approx(rms / paper, rel=5e-3)
    # theta3's largest relative error, recomputed from the identified model and the true plant
    rho = small_benchmark.model.grid(201)
    true = small_benchmark.plant.theta_snap(rho)
    err = float(np.max(np.abs(small_benchmark.model.theta("snap", rho) - true) / np.abs(true)))
    printed = [line for line in out.splitlines() if line.startswith("theta3 max relative error:")]
    assert len(printed) == 1 and float(printed[0].split(":")[1]) == pytest.approx(err, rel=5e-3)
    data = json.loads(out_json.read_text())
    assert set(data) == {"rms", "paper_rms", "theta3_max_relative_error", "settings"}
    assert data["rms"] == small_benchmark.rms() and data["paper_rms"] == benchmark.PAPER_RMS
    assert data["theta3_max_relative_error"] == pytest.approx(err, rel=1e-12)
    assert data["settings"]["n_samples"] == 700 and data["settings"]["Ts"] == 4e-3
    assert listing(tmp_path) == ["bench.json"]


def test_benchmark_without_json_writes_nothing(monkeypatch, small_benchmark, tmp_path, capsys):
    install(monkeypatch, run=lambda: small_benchmark)
    monkeypatch.chdir(tmp_path)
    assert main(["benchmark"]) == 0
    assert listing(tmp_path) == []


def test_benchmark_nan_refused(monkeypatch, small_benchmark, tmp_path, capsys):
    # a closed loop that diverged: its true position is NaN, so is its RMS
    lti = small_benchmark.runs["lti"]
    broken = dataclasses.replace(lti, y_true=np.full_like(lti.y_true, np.nan))
    bad = dataclasses.replace(small_benchmark, runs={**small_benchmark.runs, "lti": broken})
    install(monkeypatch, run=lambda: bad)
    out_json = tmp_path / "bench.json"
    assert main(["benchmark", "--json", str(out_json)]) == 2
    line = one_error_line(capsys.readouterr().err, "benchmark")
    assert "rms.lti" in line
    assert listing(tmp_path) == []


def test_benchmark_missing_output_directory_checked_first(monkeypatch, small_benchmark, tmp_path, capsys):
    called = []
    install(monkeypatch, run=lambda: called.append(1) or small_benchmark)
    assert main(["benchmark", "--json", str(tmp_path / "nodir" / "b.json")]) == 2
    line = one_error_line(capsys.readouterr().err, "benchmark")
    assert "does not exist" in line
    assert called == []


# ---------------------------------------------------------------- identify


def test_identify_passes_record_and_solver(monkeypatch, data_file, tmp_path, capsys):
    seen = {}

    def identify_record(record, spec=None, solver="scalable", **kw):
        seen["record"], seen["solver"] = record, solver
        seen["ident"], res = real_identify_result(record, spec, solver)
        return seen["ident"], res

    install(monkeypatch, identify_record=identify_record)
    out_json = tmp_path / "model.json"
    assert main(["identify", str(data_file), "--solver", "exact", "--json", str(out_json)]) == 0
    assert isinstance(seen["record"], Record) and seen["record"].n == 300
    assert seen["solver"] == "exact"
    out = capsys.readouterr().out
    data = json.loads(out_json.read_text())
    assert set(data) >= {"rho", "theta", "hyperparameters", "log_marginal_likelihood", "solver", "n"}
    assert set(data["theta"]) == {"velocity", "acceleration", "snap"}
    assert data["solver"] == "exact" and data["n"] == 300
    assert isinstance(data["rho"], list) and len(data["rho"]) == len(data["theta"]["snap"])
    # what is printed is the identification rendering itself; read back, its numbers are those of
    # the JSON the command wrote (to_json: a separate path from the same fit)
    assert seen["ident"].summary() in out
    assert f"fitted of {data['n']} samples" in out and "solver exact" in out
    lines = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith("    ")}
    for name, value in data["hyperparameters"].items():
        assert float(lines[name][1]) == pytest.approx(value, rel=1e-5), name
    for name in ("velocity", "acceleration"):     # constants: the same value on every grid point
        assert float(lines[name][1]) == pytest.approx(data["theta"][name][0], rel=1e-5), name
    lml = [line for line in out.splitlines() if "log marginal likelihood" in line]
    assert float(lml[0].split("likelihood")[1].split()[0]) == pytest.approx(data["log_marginal_likelihood"], rel=1e-7)
    fit = [line for line in out.splitlines() if line.startswith("  fit: normalised residual ")]
    assert float(fit[0].split()[3]) == pytest.approx(data["fit_quality"]["normalised_residual"], rel=0.05)


def test_identify_default_solver_is_scalable(monkeypatch, data_file, capsys):
    seen = {}

    def identify_record(record, spec=None, solver="scalable", **kw):
        seen["solver"] = solver
        return real_identify_result(record, spec, solver)

    install(monkeypatch, identify_record=identify_record)
    assert main(["identify", str(data_file)]) == 0
    assert seen["solver"] == "scalable"


@pytest.mark.parametrize("exc", [SolverError("problem too large for the exact solver: n = 1000000"),
                                 ValueError("matrix is not positive definite"),
                                 np.linalg.LinAlgError("Singular matrix")])
def test_identify_numerical_error_is_one_line_and_writes_nothing(monkeypatch, data_file, tmp_path, capsys, exc):
    def identify_record(record, spec=None, solver="scalable", **kw):
        raise exc

    install(monkeypatch, identify_record=identify_record)
    out_json = tmp_path / "model.json"
    assert main(["identify", str(data_file), "--json", str(out_json)]) == 2
    line = one_error_line(capsys.readouterr().err, "identify")
    assert str(exc) in line
    assert not out_json.exists()
    assert listing(tmp_path) == ["data.csv"]


def test_identify_failure_keeps_existing_output(monkeypatch, data_file, tmp_path, capsys):
    def identify_record(record, spec=None, solver="scalable", **kw):
        ident, res = real_identify_result(record, spec, solver)
        res["theta"]["snap"] = np.array(res["theta"]["snap"], dtype=float)
        res["theta"]["snap"][3] = np.inf          # a result the command line must refuse to write
        return ident, res

    install(monkeypatch, identify_record=identify_record)
    out_json = tmp_path / "model.json"
    out_json.write_text("old")
    assert main(["identify", str(data_file), "--json", str(out_json)]) == 2
    line = one_error_line(capsys.readouterr().err, "identify")
    assert "theta.snap[3]" in line
    assert out_json.read_text() == "old"
    assert listing(tmp_path) == ["data.csv", "model.json"]


@pytest.mark.parametrize("command", ["identify", "diagnose"])
def test_identify_and_diagnose_refuse_constant_rho(monkeypatch, tmp_path, capsys, command):
    cols = make_columns()
    cols["rho"][:] = 0.5
    path = tmp_path / "flat.npz"
    save_record(path, cols)
    called = []
    install(monkeypatch, **{"identify_record" if command == "identify" else "diagnose":
                            lambda *a, **k: called.append(1)})
    assert main([command, str(path)]) == 2
    line = one_error_line(capsys.readouterr().err, command)
    assert "column 'rho' has (almost) no spread" in line and str(path) in line
    assert called == []


def test_identify_refuses_to_overwrite_input(monkeypatch, data_file, capsys):
    install(monkeypatch, identify_record=real_identify_result)
    before = data_file.read_text()
    assert main(["identify", str(data_file), "--json", str(data_file)]) == 2
    one_error_line(capsys.readouterr().err, "identify")
    assert data_file.read_text() == before


# ---------------------------------------------------------------- diagnose


def read_ff(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "u_ff_before", "u_ff_after"]
    return np.array(rows[1:], dtype=float)


def test_diagnose_writes_all_outputs(fake_diagnose, data_file, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    args = ["diagnose", str(data_file), "--json", str(out / "d.json"),
            "--feedforward", str(out / "ff.csv"), "--plot", str(out / "d.png")]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert listing(out) == ["d.json", "d.png", "ff.csv"]
    data = json.loads((out / "d.json").read_text())
    # what is printed is the result's own summary; the JSON its to_dict (the simulated friction found)
    assert fake_diagnose.calls[0].summary() in text
    assert data["effect"] == "coulomb_friction"
    assert data["steps"][0]["parameters"]["coulomb"] == pytest.approx(0.3, rel=0.03)
    assert f"{data['steps'][0]['evidence']:9.4g}".strip() in text
    assert "validation" not in data
    ff = read_ff(out / "ff.csv")
    # default reference: DATA's own t, r, rho
    ref = fake_diagnose.calls[0].reference
    assert ref.u is None and ref.y is None and ref.n == 300
    np.testing.assert_array_equal(ff[:, 0], make_columns()["t"])
    # the columns are the two models' forces for that reference (written with full precision)
    _, before, after = fake_diagnose.calls[0].result.feedforward(ref)
    np.testing.assert_allclose(ff[:, 1], before, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ff[:, 2], after, rtol=1e-12, atol=1e-15)
    assert (out / "d.png").read_bytes().startswith(b"\x89PNG")


def test_diagnose_reference_and_validation(fake_diagnose, data_file, tmp_path, capsys):
    cols = make_columns(n=40, Ts=2e-3)
    ref_path = tmp_path / "ref.npz"
    save_record(ref_path, {k: cols[k] for k in ("t", "r", "rho")})
    val_path = tmp_path / "val.npz"
    save_record(val_path, make_columns(n=250))
    ff_path = tmp_path / "ff.csv"
    json_path = tmp_path / "d.json"
    assert main(["diagnose", str(data_file), "--validation", str(val_path), "--reference", str(ref_path),
                 "--feedforward", str(ff_path), "--json", str(json_path)]) == 0
    call = fake_diagnose.calls[0]
    assert call.validation.n == 250 and call.record.n == 300
    ff = read_ff(ff_path)
    assert ff.shape == (40, 3)
    np.testing.assert_allclose(ff[:, 0], cols["t"])
    data = json.loads(json_path.read_text())
    assert set(data["validation"]) == {"rms_before", "rms_after", "relative_error_before", "relative_error_after"}
    assert "validation" in capsys.readouterr().out


def test_diagnose_plot_failure_writes_nothing(fake_diagnose, data_file, tmp_path, capsys):
    fake_diagnose.options["fail_plot"] = True
    assert main(["diagnose", str(data_file), "--json", str(tmp_path / "d.json"),
                 "--feedforward", str(tmp_path / "ff.csv"), "--plot", str(tmp_path / "d.png")]) == 2
    assert "cannot draw" in one_error_line(capsys.readouterr().err, "diagnose")
    assert listing(tmp_path) == ["data.csv"]  # no outputs, no temp files left


def test_diagnose_feedforward_wrong_length_refused(fake_diagnose, data_file, tmp_path, capsys):
    fake_diagnose.options["ff_len"] = 10
    assert main(["diagnose", str(data_file), "--json", str(tmp_path / "d.json"),
                 "--feedforward", str(tmp_path / "ff.csv")]) == 2
    one_error_line(capsys.readouterr().err, "diagnose")
    assert listing(tmp_path) == ["data.csv"]


def test_diagnose_bad_validation_file_before_computing(fake_diagnose, data_file, tmp_path, capsys):
    assert main(["diagnose", str(data_file), "--validation", str(tmp_path / "missing.csv"),
                 "--json", str(tmp_path / "d.json")]) == 2
    line = one_error_line(capsys.readouterr().err, "diagnose")
    assert "missing.csv" in line and "not found" in line
    assert fake_diagnose.calls == []
    assert listing(tmp_path) == ["data.csv"]


def test_diagnose_same_output_twice_refused(fake_diagnose, data_file, tmp_path, capsys):
    same = str(tmp_path / "x.csv")
    assert main(["diagnose", str(data_file), "--json", same, "--feedforward", same]) == 2
    one_error_line(capsys.readouterr().err, "diagnose")
    assert fake_diagnose.calls == []


def test_write_error_reported_as_one_line(fake_diagnose, data_file, tmp_path, capsys, monkeypatch):
    def broken_replace(src, dst):
        raise PermissionError(13, "Permission denied", dst)

    monkeypatch.setattr(os, "replace", broken_replace)
    assert main(["diagnose", str(data_file), "--json", str(tmp_path / "d.json")]) == 2
    assert "Permission denied" in one_error_line(capsys.readouterr().err, "diagnose")
    assert listing(tmp_path) == ["data.csv"]


# ---------------------------------------------------------------- JSON conversion


def test_to_jsonable():
    obj = {"a": np.arange(3), "b": (np.float32(1.5), np.bool_(True)), "c": {"d": np.int8(4)}, "e": None}
    assert to_jsonable(obj) == {"a": [0, 1, 2], "b": [1.5, True], "c": {"d": 4}, "e": None}
    json.dumps(to_jsonable(obj), allow_nan=False)
    with pytest.raises(LpvffError, match=r"x\.y\[1\]\[0\]"):
        to_jsonable({"x": {"y": np.array([[1.0, 2.0], [np.nan, 3.0]])}})


# ---------------------------------------------------------------- bad input files, real subprocess


def _bad_files(tmp):
    """name -> (path, expected substring in the error line)."""
    cols = make_columns(n=300)
    out = {}

    c = dict(cols)
    del c["u"]
    save_record(tmp / "nou.csv", c)
    out["missing_column"] = (tmp / "nou.csv", "'u'")

    c = {k: v.copy() for k, v in cols.items()}
    c["y"][123] = np.nan
    save_record(tmp / "nan.csv", c)
    out["nan"] = (tmp / "nan.csv", "'y'")

    c = {k: v.copy() for k, v in cols.items()}
    c["t"][[40, 41]] = c["t"][[41, 40]]
    save_record(tmp / "unsorted.npz", c)
    out["unsorted_time"] = (tmp / "unsorted.npz", "strictly increasing")

    c = {k: v.copy() for k, v in cols.items()}
    c["t"][200:] += 0.3e-3
    save_record(tmp / "jitter.csv", c)
    out["nonuniform_time"] = (tmp / "jitter.csv", "uniformly sampled")

    save_record(tmp / "short.csv", make_columns(n=30))
    out["too_short"] = (tmp / "short.csv", "too short")

    out["missing_file"] = (tmp / "nope.csv", "not found")

    (tmp / "data.xlsx").write_bytes(b"PK\x03\x04")
    out["bad_extension"] = (tmp / "data.xlsx", ".xlsx")

    save_record(tmp / "text.csv", cols)
    lines = (tmp / "text.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[3] = "oops"
    lines[5] = ",".join(cells)
    (tmp / "text.csv").write_text("\n".join(lines) + "\n")
    out["text_cell"] = (tmp / "text.csv", "'u'")
    return out


BAD_CASES = ["missing_column", "nan", "unsorted_time", "nonuniform_time", "too_short",
             "missing_file", "bad_extension", "text_cell"]


@pytest.fixture(scope="module")
def bad_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    return tmp, _bad_files(tmp)


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lpvff", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("case", BAD_CASES)
def test_identify_bad_file_subprocess(bad_dir, case):
    tmp, cases = bad_dir
    path, expected = cases[case]
    out_json = tmp / f"{case}.json"
    proc = run_cli("identify", path, "--json", out_json, cwd=tmp)
    assert proc.returncode == 2, proc.stderr
    line = one_error_line(proc.stderr, "identify")
    assert expected in line
    assert path.name in line
    assert proc.stdout == ""
    assert not out_json.exists()
    assert not any(p.name.startswith(f".{case}.json") for p in tmp.iterdir())


def test_diagnose_bad_reference_subprocess(bad_dir, tmp_path):
    tmp, cases = bad_dir
    good = tmp_path / "good.npz"
    save_record(good, make_columns())
    ff = tmp_path / "ff.csv"
    ref, expected = cases["unsorted_time"]
    proc = run_cli("diagnose", good, "--reference", ref, "--feedforward", ff, cwd=tmp_path)
    assert proc.returncode == 2
    line = one_error_line(proc.stderr, "diagnose")
    assert expected in line and ref.name in line
    assert listing(tmp_path) == ["good.npz"]


def test_no_command_subprocess(tmp_path):
    proc = run_cli(cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr


def test_diagnose_model_spec_reaches_the_one_search_with_plot(fake_diagnose, data_file, tmp_path):
    """--model SPEC goes to the same diagnose (as its spec), and --plot is drawn for every spec."""
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"terms": [{"name": "acceleration", "regressor": "position"}]}))
    assert main(["diagnose", str(data_file), "--model", str(spec), "--plot", str(tmp_path / "d.png")]) == 0
    assert [t.name for t in fake_diagnose.calls[0].spec.terms] == ["acceleration"]
    assert (tmp_path / "d.png").exists()


# ---------------------------------------------------------------- feedforward outside the range


def _snap_model_file(tmp_path):
    from lpvff.gp.basis import HilbertBasis
    from lpvff.gp.functions import BasisExpansion, constant
    from lpvff.model.spec import FeedforwardModel, ModelSpec

    model = FeedforwardModel(ModelSpec.paper(), {
        "velocity": constant(0.1), "acceleration": constant(1.5),
        "snap": BasisExpansion(HilbertBasis(0.5, 0.6, 12), 1e-5 * np.linspace(1, 2, 12))}, (0.2, 0.8))
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"model": model.to_dict()}))
    return path, model


def test_feedforward_outside_the_range_is_refused_unless_extrapolate(tmp_path, capsys):
    """A reference 12 % of the range beyond it: refused in one line; with --extrapolate written, with
    a warning that says how far (in rho and in % of the range) and that theta is the prior's there."""
    from lpvff.model.spec import Reference

    path, model = _snap_model_file(tmp_path)
    t = np.arange(2000) * 1e-3
    r = 0.5 + 0.372 * np.sin(np.pi * t / t[-1]) ** 2          # up to 0.872: 0.072 = 12 % beyond 0.8
    ref = tmp_path / "ref.csv"
    save_record(ref, {"t": t, "r": r, "rho": r})
    out = tmp_path / "ff.csv"
    assert main(["feedforward", str(path), str(ref), "--output", str(out)]) == 2
    line = one_error_line(capsys.readouterr().err, "feedforward")
    assert "more than 5 % beyond it" in line and "--extrapolate" in line
    assert not out.exists()
    assert main(["feedforward", str(path), str(ref), "--output", str(out), "--extrapolate"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lpvff feedforward: warning: "), err
    assert "rho up to 0.072 above it (12 % of the range)" in err[0]
    assert "prior's extrapolation" in err[0]
    # what is written is the model's force there (the same exact chain rule as inside the range)
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    expected = model.force(Reference.from_samples(t, r, r))["u_ff"]
    np.testing.assert_allclose(table[:, 1], expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("command", ["feedforward", "export", "identify", "diagnose"])
def test_a_model_file_nested_1000_levels_deep_is_one_line(tmp_path, data_file, capsys, command):
    deep = tmp_path / "deep.json"
    deep.write_text('{"terms": ' + "[" * 1000 + "]" * 1000 + ', "note": "[[[ in a string ]]"}')
    ref = tmp_path / "ref.csv"
    save_record(ref, {k: v for k, v in make_columns().items() if k in ("t", "r", "rho")})
    argv = {"feedforward": ["feedforward", str(deep), str(ref), "--output", str(tmp_path / "o.csv")],
            "export": ["export", str(deep), "--output", str(tmp_path / "o.csv")],
            "identify": ["identify", str(data_file), "--model", str(deep)],
            "diagnose": ["diagnose", str(data_file), "--model", str(deep)]}[command]
    assert main(argv) == 2
    line = one_error_line(capsys.readouterr().err, command)
    assert "nested 1001 levels deep (more than 64)" in line and "deep.json" in line


def test_json_depth_ignores_brackets_in_strings(tmp_path):
    from lpvff.data.io import check_json_depth

    path = tmp_path / "s.json"
    path.write_text(json.dumps({"a": "[" * 500 + '\\"{' * 100, "b": [[1]]}))
    check_json_depth(path)                     # depth 3: the brackets are inside a string
    path.write_text(json.dumps({"a": "x"}) [:-1] + ', "b": ' + "[" * 65 + "]" * 65 + "}")
    with pytest.raises(LpvffError, match="nested 66 levels"):
        check_json_depth(path)


def _rigid_record(sign=1.0, q=None):
    """A mass of 1.5 kg (velocity damping 0.1) moved 0.3 m by a minimum-jerk move between rests:
    u is its exact force."""
    t = np.arange(3001) * 1e-3
    tau = np.clip((t - 0.5) / 2.0, 0, 1)
    y = 0.2 + 0.3 * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    v = 0.3 / 2.0 * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)
    a = 0.3 / 4.0 * (60 * tau - 180 * tau**2 + 120 * tau**3)
    u = 1.5 * a + 0.1 * v
    if q is not None:
        u = np.round(u / q) * q
    return {"t": t, "r": y, "rho": y.copy(), "u": sign * u, "y": y + 1e-9 * np.sin(37 * t)}


def test_opposite_signs_of_u_and_y_are_refused_naming_the_cause(tmp_path, capsys):
    good, bad = tmp_path / "good.npz", tmp_path / "bad.npz"
    save_record(good, _rigid_record())
    save_record(bad, _rigid_record(-1.0))
    out = tmp_path / "m.json"
    assert main(["identify", str(good), "--json", str(out), "--quiet"]) == 0
    mass = json.loads(out.read_text())["theta"]["acceleration"]
    assert np.allclose(mass, 1.5, rtol=1e-3)             # the sign check passes a true mass
    capsys.readouterr()
    out.unlink()
    assert main(["identify", str(bad), "--json", str(out), "--quiet"]) == 2
    line = one_error_line(capsys.readouterr().err, "identify")
    assert "the identified mass (term 'acceleration') is -1.5" in line
    assert "u and y have opposite signs" in line and not out.exists()


def test_coarse_dac_is_refused_with_strict(tmp_path, capsys):
    path = tmp_path / "q.npz"
    save_record(path, _rigid_record(q=0.01))             # a DAC with a 10 mN step
    out = tmp_path / "m.json"
    assert main(["identify", str(path), "--json", str(out), "--quiet", "--strict"]) == 2
    line = one_error_line(capsys.readouterr().err, "identify")
    assert "quantised to a step of 0.01 N" in line and "--strict" in line and not out.exists()
    assert main(["identify", str(path), "--json", str(out), "--quiet"]) == 0
    assert "rounding noise" in capsys.readouterr().err
    # written with the rounding noise in the band, the mean untouched
    res = json.loads(out.read_text())
    assert res["method"]["rounding_step"] == 0.01                  # the step found, to 12 digits
    from lpvff.identification.identify import identify
    from lpvff.identification.rounding import with_rounding_noise

    cols = _rigid_record(q=0.01)
    plain = identify(cols["t"], cols["u"], cols["y"], cols["rho"])
    wide = with_rounding_noise(plain, cols["t"], cols["y"], None, 0.01)
    rho = np.asarray(res["rho"])
    m, sd = plain.theta("acceleration", rho, return_std=True)
    _, sd_wide = wide.theta("acceleration", rho, return_std=True)
    np.testing.assert_allclose(res["theta"]["acceleration"], m, rtol=1e-9)
    np.testing.assert_allclose(res["theta_std"]["acceleration"], sd_wide, rtol=1e-9)
    assert np.all(sd_wide > sd)


def test_a_record_without_a_coarse_dac_keeps_the_posterior_band(tmp_path):
    path, out = tmp_path / "fine.npz", tmp_path / "m.json"
    save_record(path, _rigid_record())
    assert main(["identify", str(path), "--json", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text())["method"]["rounding_step"] is None


def test_a_coarse_dac_with_the_increments_noise_model_is_warned_that_the_band_is_too_narrow(tmp_path, capsys):
    path, out = tmp_path / "q.npz", tmp_path / "m.json"
    save_record(path, _rigid_record(q=0.01))
    assert main(["identify", str(path), "--json", str(out), "--quiet", "--noise-model", "increments"]) == 0
    err = capsys.readouterr().err
    line = next(ln for ln in err.splitlines() if "rounding noise out" in ln)
    assert line.startswith("lpvff identify: warning: ") and str(path) in line
    assert "the band leaves the DAC's rounding noise out (its noise model is not 'w')" in line
    assert json.loads(out.read_text())["method"]["rounding_step"] is None


def test_identify_workers_zero_is_one_line(data_file, capsys):
    assert main(["identify", str(data_file), "--workers", "0"]) == 2
    assert "--workers must be at least 1" in one_error_line(capsys.readouterr().err, "identify")
