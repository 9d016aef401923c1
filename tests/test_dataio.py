"""Tests of lpvff.data.io: reading, checking and writing records."""

import os

import numpy as np
import pytest

from lpvff.data.io import Record, check_rho_spread, load_record, load_reference, save_record
from lpvff.errors import DataError, LpvffError


def make_columns(n=400, Ts=1e-3, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * Ts
    r = 0.1 * np.sin(2 * np.pi * t)
    return {
        "t": t,
        "r": r,
        "rho": r.copy(),
        "u": np.cos(2 * np.pi * 3 * t) + 0.01 * rng.standard_normal(n),
        "y": r + 1e-6 * rng.standard_normal(n),
    }


def write_csv(path, header, rows):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def csv_rows(cols):
    names = list(cols)
    return [",".join(repr(float(cols[c][i])) for c in names) for i in range(len(cols["t"]))]


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_round_trip_mapping(tmp_path, ext):
    cols = make_columns()
    path = tmp_path / f"rec{ext}"
    save_record(path, cols)
    rec = load_record(path)
    for c in ("t", "r", "rho", "u", "y"):
        arr = getattr(rec, c)
        assert arr.dtype == np.float64 and arr.ndim == 1
        np.testing.assert_array_equal(arr, cols[c])
    assert rec.n == 400
    assert rec.Ts == pytest.approx(1e-3)
    assert rec.source == str(path)


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_round_trip_record_and_reference(tmp_path, ext):
    rec = Record(**make_columns())
    path = tmp_path / f"rec{ext}"
    save_record(path, rec)
    again = load_record(path)
    np.testing.assert_array_equal(again.u, rec.u)
    ref = load_reference(path)
    assert ref.u is None and ref.y is None
    np.testing.assert_array_equal(ref.r, rec.r)


def test_reference_needs_only_t_r_rho(tmp_path):
    cols = make_columns(n=20)
    path = tmp_path / "ref.csv"
    save_record(path, {k: cols[k] for k in ("t", "r", "rho")})
    ref = load_reference(path)
    assert ref.n == 20 and ref.u is None and ref.y is None
    with pytest.raises(DataError, match="'u'"):
        load_record(path, min_samples=10)


def test_extra_columns_ignored_and_order_free(tmp_path):
    cols = make_columns()
    shuffled = {"y": cols["y"], "extra": np.zeros(400), "u": cols["u"], "t": cols["t"],
                "rho": cols["rho"], "r": cols["r"]}
    for ext in (".csv", ".npz"):
        path = tmp_path / f"x{ext}"
        save_record(path, shuffled)
        rec = load_record(path)
        np.testing.assert_array_equal(rec.y, cols["y"])


def test_integer_npz_converted_to_float(tmp_path):
    n = 200
    path = tmp_path / "int.npz"
    np.savez(path, t=np.arange(n), r=np.arange(n) % 17, rho=np.arange(n) % 13,
             u=np.arange(n) % 7 - 3, y=np.arange(n) % 5)
    rec = load_record(path)
    assert all(getattr(rec, c).dtype == np.float64 for c in ("t", "r", "rho", "u", "y"))


def test_column_vector_npz_flattened(tmp_path):
    cols = make_columns()
    path = tmp_path / "col.npz"
    np.savez(path, **{k: v[:, None] for k, v in cols.items()})
    rec = load_record(path)
    assert rec.t.shape == (400,)
    np.testing.assert_array_equal(rec.u, cols["u"])


def test_two_column_npz_refused(tmp_path):
    cols = make_columns()
    cols["u"] = np.column_stack([cols["u"], cols["u"]])
    path = tmp_path / "wide.npz"
    np.savez(path, **cols)
    with pytest.raises(DataError, match=r"'u'.*\(400, 2\)"):
        load_record(path)


def test_numpy_savetxt_comment_header_accepted(tmp_path):
    cols = make_columns()
    path = tmp_path / "np.csv"
    np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), fmt="%.17g")  # header written as '# t,r,...'
    rec = load_record(path)
    np.testing.assert_array_equal(rec.rho, cols["rho"])


# ---------------------------------------------------------------- time base


def jittered(rel, at=137):
    cols = make_columns()
    dt = np.full(399, 1e-3)
    dt[at] *= 1 + rel
    cols["t"] = np.concatenate([[0.0], np.cumsum(dt)])
    return cols


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_jitter_below_tolerance_accepted(tmp_path, ext):
    path = tmp_path / f"j{ext}"
    save_record(path, jittered(5e-5))
    load_record(path)


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_jitter_above_tolerance_refused(tmp_path, ext):
    path = tmp_path / f"j{ext}"
    save_record(path, jittered(2e-4))
    with pytest.raises(DataError, match=r"'t'.*not uniformly sampled.*row 138") as info:
        load_record(path)
    assert "step 0.0010002 s" in str(info.value)  # the offending step is reported
    if ext == ".csv":
        assert "line 140" in str(info.value)


def test_time_not_increasing(tmp_path):
    cols = make_columns()
    cols["t"][50], cols["t"][51] = cols["t"][51], cols["t"][50]
    path = tmp_path / "s.npz"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"'t'.*not strictly increasing.*row 51"):
        load_record(path)


def test_repeated_time_refused(tmp_path):
    cols = make_columns()
    cols["t"][51] = cols["t"][50]
    path = tmp_path / "s.npz"
    save_record(path, cols)
    with pytest.raises(DataError, match="strictly increasing"):
        load_record(path)


# ---------------------------------------------------------------- malformed csv


def test_non_numeric_cell_reports_line_and_column(tmp_path):
    cols = make_columns()
    rows = csv_rows(cols)
    cells = rows[10].split(",")
    cells[2] = "abc"
    rows[10] = ",".join(cells)
    path = write_csv(tmp_path / "bad.csv", ",".join(cols), rows)
    with pytest.raises(DataError, match=r"line 12 \(row 10\), column 'rho'.*'abc'"):
        load_record(path)


def test_empty_cell(tmp_path):
    cols = make_columns()
    rows = csv_rows(cols)
    cells = rows[3].split(",")
    cells[4] = ""
    rows[3] = ",".join(cells)
    path = write_csv(tmp_path / "bad.csv", ",".join(cols), rows)
    with pytest.raises(DataError, match=r"row 3.*column 'y'.*empty"):
        load_record(path)


def test_wrong_field_count(tmp_path):
    cols = make_columns()
    rows = csv_rows(cols)
    rows[7] += ",1.0"
    path = write_csv(tmp_path / "bad.csv", ",".join(cols), rows)
    with pytest.raises(DataError, match=r"line 9 \(row 7\) has 6 fields"):
        load_record(path)


def test_missing_header(tmp_path):
    cols = make_columns()
    path = tmp_path / "nohead.csv"
    path.write_text("\n".join(csv_rows(cols)) + "\n")
    with pytest.raises(DataError, match="no header"):
        load_record(path)


def test_semicolon_separated_hint(tmp_path):
    cols = make_columns()
    path = tmp_path / "semi.csv"
    path.write_text(";".join(cols) + "\n" + "\n".join(r.replace(",", ";") for r in csv_rows(cols)))
    with pytest.raises(DataError, match="comma-separated"):
        load_record(path)


def test_quoted_cells_and_blank_lines(tmp_path):
    cols = make_columns()
    rows = ['"' + r.replace(",", '","') + '"' for r in csv_rows(cols)]
    rows.insert(5, "")
    path = write_csv(tmp_path / "q.csv", ",".join(f'"{c}"' for c in cols), rows)
    rec = load_record(path)
    np.testing.assert_array_equal(rec.u, cols["u"])


def test_empty_and_header_only_files(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(DataError, match="empty"):
        load_record(empty)
    head = tmp_path / "head.csv"
    head.write_text("t,r,rho,u,y\n")
    with pytest.raises(DataError, match="no data rows"):
        load_record(head)


def test_binary_garbage(tmp_path):
    path = tmp_path / "bin.csv"
    path.write_bytes(b"\xff\xfe\x00\x81garbage\x00")
    with pytest.raises(DataError, match="bin.csv"):
        load_record(path)
    npz = tmp_path / "bin.npz"
    npz.write_bytes(b"not a zip file at all")
    with pytest.raises(DataError, match="not a valid .npz"):
        load_record(npz)


# ---------------------------------------------------------------- content checks


def test_missing_columns_named(tmp_path):
    cols = make_columns()
    del cols["y"], cols["rho"]
    path = tmp_path / "m.csv"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"missing required columns 'rho', 'y'"):
        load_record(path)


def test_case_hint(tmp_path):
    cols = make_columns()
    cols["T"] = cols.pop("t")
    path = tmp_path / "m.npz"
    save_record(path, cols)
    with pytest.raises(DataError, match="case-sensitive"):
        load_record(path)


def test_unequal_lengths(tmp_path):
    cols = make_columns()
    cols["u"] = cols["u"][:-3]
    path = tmp_path / "len.npz"
    np.savez(path, **cols)
    with pytest.raises(DataError, match=r"unequal lengths.*u: 397"):
        load_record(path)


def test_too_short(tmp_path):
    path = tmp_path / "short.csv"
    save_record(path, make_columns(n=50))
    with pytest.raises(DataError, match="too short: 50 samples, at least 100"):
        load_record(path)
    assert load_record(path, min_samples=50).n == 50


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_non_finite(tmp_path, bad, ext):
    cols = make_columns()
    cols["y"][77] = bad
    path = tmp_path / f"nan{ext}"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"column 'y' has a non-finite value .* row 77"):
        load_record(path)


def test_saturated_force_refused(tmp_path):
    cols = make_columns(n=2000)
    u = 2.0 * np.sin(2 * np.pi * 0.7 * cols["t"])
    cols["u"] = np.clip(u, -1.5, 1.5)
    path = tmp_path / "sat.npz"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"'u' is saturated: \d+ consecutive samples .* 1\.5"):
        load_record(path)


def test_short_run_at_extreme_accepted(tmp_path):
    cols = make_columns(n=2000)
    u = cols["u"]
    u[100:109] = u.max() + 1.0  # 9 samples at the maximum: below the 10-sample limit
    path = tmp_path / "ok.npz"
    save_record(path, cols)
    load_record(path)
    u[100:115] = u.max()  # 15 samples but < 1 % of 2000
    save_record(path, cols)
    load_record(path)


def test_file_not_found_and_extension(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_record(tmp_path / "nope.csv")
    other = tmp_path / "data.txt"
    other.write_text("t,r,rho,u,y\n")
    with pytest.raises(DataError, match=r"unsupported file type \(\.txt\)"):
        load_record(other)
    with pytest.raises(DataError, match="unsupported"):
        save_record(tmp_path / "x.mat", make_columns())


def test_errors_are_one_line_value_errors(tmp_path):
    cols = make_columns()
    cols["rho"][5] = np.nan
    path = tmp_path / "x.npz"
    save_record(path, cols)
    with pytest.raises(LpvffError) as info:
        load_record(path)
    assert isinstance(info.value, ValueError)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_save_record_refuses_missing_directory(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        save_record(tmp_path / "nodir" / "x.csv", make_columns())


# ---------------------------------------------------------------- rho spread and Record


def test_rho_spread():
    cols = make_columns()
    check_rho_spread(Record(**cols))
    cols["rho"] = np.full(400, 0.3)
    with pytest.raises(DataError, match="'rho'.*no spread"):
        check_rho_spread(Record(**cols, source="c.csv"), "identify")
    cols["rho"] = np.arange(400) % 3.0  # only 3 distinct values
    with pytest.raises(DataError, match="3 distinct"):
        check_rho_spread(Record(**cols))
    cols["rho"] = 1e6 + 1e-7 * np.arange(400)  # negligible relative spread
    with pytest.raises(DataError):
        check_rho_spread(Record(**cols))


def test_record_converts_and_validates():
    rec = Record(t=[0, 1, 2, 3], r=[0, 0, 1, 1], rho=[0, 1, 2, 3])
    assert rec.t.dtype == np.float64 and rec.u is None and rec.n == 4 and rec.Ts == 1.0
    with pytest.raises(DataError, match="unequal"):
        Record(t=[0, 1, 2], r=[0, 0], rho=[0, 1, 2])


# ---------------------------------------------------------------- experiments


def with_experiments(labels=(3, 1, 2, 7), n=400, restart_t=False):
    cols = make_columns(n=n)
    k = n // len(labels)
    cols["experiment"] = np.repeat(np.asarray(labels), k)
    if restart_t:
        cols["t"] = np.tile(np.arange(k) * 1e-3, len(labels))
    return cols


@pytest.mark.parametrize("ext", [".csv", ".npz", ""])
def test_experiment_column_round_trip_and_sub_records(tmp_path, ext):
    cols = with_experiments()
    path = tmp_path / f"e{ext}"
    save_record(path, cols)
    rec = load_record(path)
    assert rec.experiment.dtype == np.int64
    np.testing.assert_array_equal(rec.experiment, cols["experiment"])
    assert rec.experiment_bounds() == [(3, 0, 100), (1, 100, 200), (2, 200, 300), (7, 300, 400)]
    parts = list(rec.experiments())
    assert [p.first_row for p in parts] == [0, 100, 200, 300]
    assert all(p.n == 100 and np.all(p.experiment == lab) for p, lab in zip(parts, (3, 1, 2, 7)))
    np.testing.assert_array_equal(parts[2].y, cols["y"][200:300])
    save_record(tmp_path / f"again{ext}", rec)        # a Record writes its experiment column too
    np.testing.assert_array_equal(load_record(tmp_path / f"again{ext}").experiment, cols["experiment"])


def test_no_experiment_column_is_one_experiment():
    rec = Record(**make_columns())
    assert rec.experiment is None and rec.n_experiments == 1
    assert list(rec.experiments()) == [rec]


def test_time_may_restart_at_an_experiment(tmp_path):
    path = tmp_path / "restart.npz"
    save_record(path, with_experiments(restart_t=True))
    rec = load_record(path)
    assert rec.Ts == pytest.approx(1e-3)               # steps across boundaries do not count
    cols = with_experiments(restart_t=True)
    del cols["experiment"]
    save_record(path, cols)
    with pytest.raises(DataError, match=r"not strictly increasing at row 100 .*'experiment' column"):
        load_record(path)


def test_jitter_inside_an_experiment_names_it(tmp_path):
    cols = with_experiments(restart_t=True)
    cols["t"][250] += 3e-7
    path = tmp_path / "j.npz"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"not uniformly sampled at row 250 \(experiment 2\)"):
        load_record(path)


def test_non_contiguous_experiment_refused_naming_the_row(tmp_path):
    cols = with_experiments(labels=(1, 2, 1, 3))
    path = tmp_path / "nc.csv"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"nc\.csv: column 'experiment' is not contiguous: experiment 1 "
                                        r"\(from row 0\) starts again at row 200 \(line 202\)"):
        load_record(path)


def test_non_integer_experiment_refused_naming_the_row(tmp_path):
    cols = with_experiments(labels=(0, 1))
    cols["experiment"] = cols["experiment"].astype(float)
    cols["experiment"][333] = 1.5
    path = tmp_path / "ni.csv"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"column 'experiment' is not an integer at row 333 \(line 335\) "
                                        r"\(value 1\.5\)"):
        load_record(path)


def test_too_short_experiment_refused(tmp_path):
    cols = make_columns()
    cols["experiment"] = np.r_[np.zeros(395, int), np.ones(5, int)]
    path = tmp_path / "short.npz"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"experiment 1 \(row 395 to row 399\) has 5 samples"):
        load_record(path)


def test_record_constructor_checks_experiment():
    cols = make_columns()
    with pytest.raises(DataError, match="not contiguous"):
        Record(**cols, experiment=np.r_[np.zeros(100), np.ones(100), np.zeros(200)])
    with pytest.raises(DataError, match="unequal"):
        Record(**cols, experiment=np.zeros(10, int))


# ---------------------------------------------------------------- rho of several dimensions


@pytest.mark.parametrize("ext", [".csv", ".npz", ""])
def test_rho_of_several_dimensions(tmp_path, ext):
    cols = make_columns()
    rho = cols.pop("rho")
    cols["rho_1"], cols["rho_2"], cols["rho_3"] = rho, 2 * rho, np.cos(cols["t"])
    path = tmp_path / f"md{ext}"
    save_record(path, cols)
    rec = load_record(path)
    assert rec.rho.shape == (400, 3) and rec.dims == 3
    assert rec.rho_names == ("rho_1", "rho_2", "rho_3")
    np.testing.assert_array_equal(rec.rho[:, 1], 2 * rho)
    check_rho_spread(rec)
    save_record(tmp_path / f"md2{ext}", rec)           # written back as rho_1..rho_3
    np.testing.assert_array_equal(load_record(tmp_path / f"md2{ext}").rho, rec.rho)
    assert load_reference(path).rho.shape == (400, 3)


def test_single_rho_keeps_its_shape(tmp_path):
    path = tmp_path / "one.npz"
    save_record(path, make_columns())
    assert load_record(path).rho.shape == (400,)


def test_rho_and_rho_1_together_refused(tmp_path):
    cols = make_columns()
    cols["rho_1"] = cols["rho"]
    path = tmp_path / "both.csv"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"both\.csv: has both a column 'rho' and 'rho_1'"):
        load_record(path)


def test_gap_in_rho_dimensions_refused(tmp_path):
    cols = make_columns()
    rho = cols.pop("rho")
    cols["rho_1"], cols["rho_3"] = rho, rho
    path = tmp_path / "gap.npz"
    save_record(path, cols)
    with pytest.raises(DataError, match=r"column 'rho_2' is missing \(found rho_1, rho_3\)"):
        load_record(path)
    cols["rho_2"], cols["rho_03"] = rho, rho
    save_record(path, cols)
    with pytest.raises(DataError, match=r"'rho_03'.*leading zeros"):
        load_record(path)


def test_constant_dimension_of_rho_has_no_spread():
    cols = make_columns()
    rec = Record(t=cols["t"], r=cols["r"], rho=np.column_stack([cols["rho"], np.full(400, 0.5)]))
    with pytest.raises(DataError, match="column 'rho_2' has .*no spread"):
        check_rho_spread(rec)


# ---------------------------------------------------------------- folders of .npy files


def test_folder_is_memory_mapped(tmp_path):
    cols = make_columns()
    folder = tmp_path / "rec"
    save_record(folder, cols)
    assert sorted(os.listdir(folder)) == ["r.npy", "rho.npy", "t.npy", "u.npy", "y.npy"]
    rec = load_record(folder)
    assert not rec.u.flags.owndata and not rec.u.flags.writeable
    np.testing.assert_array_equal(rec.u, cols["u"])


def test_folder_errors(tmp_path):
    folder = tmp_path / "rec"
    save_record(folder, make_columns())
    os.remove(folder / "y.npy")
    with pytest.raises(DataError, match=r"rec: missing required column 'y'"):
        load_record(folder)
    (folder / "y.npy").write_bytes(b"not an npy file")
    with pytest.raises(DataError, match=r"column 'y' \(y\.npy\) is not a valid \.npy file"):
        load_record(folder)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="directory without .npy files"):
        load_record(empty)


@pytest.mark.parametrize("what", ["nan", "jitter", "experiment", "saturation"])
def test_checks_are_block_wise_and_exact_across_blocks(tmp_path, monkeypatch, what):
    """With 64-row blocks every check still finds the fault at its row (a fault past a block edge)."""
    import lpvff.data.io as dataio
    monkeypatch.setattr(dataio, "BLOCK", 64)
    cols = make_columns(n=2000)
    if what == "nan":
        cols["y"][1500] = np.nan
        expected = r"'y' has a non-finite value .* row 1500"
    elif what == "jitter":
        cols["t"][1301:] += 3e-7
        expected = r"not uniformly sampled at row 1301"
    elif what == "experiment":
        cols["experiment"] = np.r_[np.zeros(700, int), np.ones(600, int), np.zeros(700, int)]
        expected = r"experiment 0 \(from row 0\) starts again at row 1300"
    else:
        cols["u"][100:160] = 5.0   # a 60-row run at the maximum across the 64-row block edge
        expected = r"saturated: 60 consecutive samples .* from row 100"
    folder = tmp_path / "rec"
    save_record(folder, cols)
    with pytest.raises(DataError, match=expected):
        load_record(folder)
