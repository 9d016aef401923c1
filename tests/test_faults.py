"""Fault injection: records with the faults of real test rigs, and what lpvff.data.faults.screen does.

The clean record is a closed-loop simulation of the paper's plant (feedback only) over a
0.2 -> 0.8 -> 0.2 m move with 0.5 s rests: 2951 samples at Ts = 2 ms, simulated once noise-free
and once with white position noise of 1e-7 m (the controller sees the noise).
"""
import os
import tracemalloc

import numpy as np
import pytest

from lpvff.studies.benchmark import BenchmarkSettings
from lpvff.data.io import Record, load_record, save_record
from lpvff.errors import DataError
from lpvff.data.faults import screen
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, multi_move

# the record of the issue (a move bounded by v 0.5, a 1, j 4, snap 16): the benchmark's settings
# otherwise, independent of the snap bound the benchmark calibrates
BOUNDS = Bounds(0.5, 1.0, 4.0, 16.0)

SIGMA = 1e-7


@pytest.fixture(scope="module")
def clean():
    """{0: noise-free record, SIGMA: noisy record} of the same closed-loop experiment."""
    s = BenchmarkSettings()
    tr = multi_move((0.2, 0.8, 0.2), BOUNDS, Ts=s.Ts, dwell=0.5)
    n = int(round(tr.duration / s.Ts)) + 1
    noise = np.vstack([np.zeros(n), SIGMA * np.random.default_rng(7).standard_normal(n)])
    d = simulate(tr, None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, noise=noise)
    return {sig: Record(t=d.t, r=d.r, rho=d.r.copy(), u=d.u[k].copy(), y=d.y[k].copy(), source="rec.csv")
            for k, sig in enumerate((0.0, SIGMA))}


def with_(rec, **cols):
    return rec.replace(**cols)


def only(report, fault):
    found = report.of(fault)
    assert len(found) == 1, report.as_dict()
    return found[0]


# ------------------------------------------------------------------ clean records


@pytest.mark.parametrize("sigma", [0.0, SIGMA])
def test_clean_record_has_no_fault(clean, sigma):
    rec = clean[sigma]
    out, report = screen(rec)
    assert out is rec
    assert [f.fault for f in report.findings] == []
    assert report.warnings == []


# ------------------------------------------------------------------ glitches


@pytest.mark.parametrize("sigma", [0.0, SIGMA])
def test_spike_in_y_is_found_and_repaired_to_within_the_noise(clean, sigma):
    rec = clean[sigma]
    y = rec.y.copy()
    y[1234] += 50e-6
    out, report = screen(with_(rec, y=y))
    g = only(report, "glitch")
    assert (g.column, g.rows, g.action) == ("y", (1234,), "repaired")
    assert g.size == pytest.approx(50e-6, abs=6 * sigma + 5e-8)
    assert "row 1234" in g.message and "rec.csv" in g.message
    # the repaired y is the clean y to within the noise; the input is left alone
    assert np.max(np.abs(out.y - rec.y)) < 5 * sigma + 5e-8
    assert y[1234] - rec.y[1234] == pytest.approx(50e-6)
    assert report.of("join") == [] and report.of("drift") == []


def test_encoder_glitch_seen_by_the_controller_repairs_y_only():
    """The loop reacted to the false position: y is repaired, u (the force applied) is kept."""
    s = BenchmarkSettings()
    tr = multi_move((0.2, 0.8, 0.2), BOUNDS, Ts=s.Ts, dwell=0.5)
    n = int(round(tr.duration / s.Ts)) + 1
    noise = SIGMA * np.random.default_rng(7).standard_normal(n)
    noise[1234] += 50e-6
    d = simulate(tr, None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, noise=noise)
    rec = Record(t=d.t, r=d.r, rho=d.r, u=d.u, y=d.y)
    assert np.max(np.abs(np.diff(d.u, 2)[1230:1240])) > 0.01   # the force did react
    out, report = screen(rec)
    assert [(f.fault, f.column, f.rows) for f in report.findings] == [("glitch", "y", (1234,))]
    np.testing.assert_array_equal(out.u, rec.u)
    assert np.max(np.abs(out.y - d.y_true)) < 5 * SIGMA


def test_force_with_a_snap_feedforward_is_not_a_glitch():
    """With the true dynamic-LPV feedforward u steps at every snap break: no false outlier."""
    from lpvff.model.paper import true_feedforwards
    from lpvff.systems.plant import TwoMassSpringDamper

    s = BenchmarkSettings()
    tr = multi_move((0.2, 0.8, 0.2), BOUNDS, Ts=s.Ts, dwell=0.5)
    n = int(round(tr.duration / s.Ts)) + 1
    ff = true_feedforwards(TwoMassSpringDamper())["dynamic_lpv"]
    noise = SIGMA * np.random.default_rng(3).standard_normal(n)
    d = simulate(tr, ff, controller=s.controller, Ts=s.Ts, substeps=s.substeps, noise=noise)
    rec = Record(t=d.t, r=d.r, rho=d.r, u=d.u, y=d.y)
    out, report = screen(rec)
    assert out is rec and not report
    u = d.u.copy()
    u[1500] += 0.05
    _, report = screen(rec.replace(u=u))
    assert only(report, "glitch").rows == (1500,)


def test_two_sample_glitch_repaired(clean):
    rec = clean[SIGMA]
    y = rec.y.copy()
    y[2000:2002] -= [8e-6, 5e-6]
    out, report = screen(with_(rec, y=y))
    g = only(report, "glitch")
    assert g.rows == (2000,) and "2 samples" in g.message
    assert np.max(np.abs(out.y - rec.y)) < 5 * SIGMA


def test_glitch_in_u_repaired(clean):
    rec = clean[SIGMA]
    u = rec.u.copy()
    u[700] += 0.5
    out, report = screen(with_(rec, u=u))
    g = only(report, "glitch")
    assert (g.column, g.rows, g.action) == ("u", (700,), "repaired")
    assert abs(out.u[700] - rec.u[700]) < 0.01


def test_small_spike_below_the_noise_is_left_alone(clean):
    rec = clean[SIGMA]
    y = rec.y.copy()
    y[1234] += 2 * SIGMA
    out, report = screen(with_(rec, y=y))
    assert report.of("glitch") == [] and out is not None


def test_too_many_glitches_refused_naming_rows(clean):
    rec = clean[SIGMA]
    y = rec.y.copy()
    rows = np.arange(100, 2900, 100)   # 28 spikes, more than max(10, 0.1 % of 2951)
    y[rows] += 30e-6
    with pytest.raises(DataError, match=r"rec\.csv: column 'y' has 28 outliers \(glitches\) at rows "
                                        r"100, 200, 300, .*more than the 10"):
        screen(with_(rec, y=y))


# ------------------------------------------------------------------ joins


def joined(rec, k):
    n = rec.n
    return Record(t=np.arange(k * n) * rec.Ts, r=np.tile(rec.r, k), rho=np.tile(rec.rho, k),
                  u=np.tile(rec.u, k), y=np.tile(rec.y, k), source="joined.csv")


@pytest.mark.parametrize("sigma", [0.0, SIGMA])
def test_join_split_into_experiments(clean, sigma):
    rec = clean[sigma]
    jump = rec.y[0] - rec.y[-1]
    assert 1e-6 < abs(jump) < 5e-6        # the loop has not quite settled: a few um at the join
    out, report = screen(joined(rec, 2))
    j = only(report, "join")
    assert (j.column, j.rows, j.action) == ("y", (rec.n,), "split")
    assert j.size == pytest.approx(jump, rel=0.2)
    assert out.n_experiments == 2
    parts = list(out.experiments())
    assert [p.first_row for p in parts] == [0, rec.n]
    np.testing.assert_array_equal(parts[1].y, rec.y)
    assert report.of("glitch") == []


def test_333_joins_split_in_bounded_memory(clean):
    rec = clean[SIGMA]
    big = joined(rec, 333)                           # 982 683 samples, 39 MB of columns
    tracemalloc.start()
    try:
        out, report = screen(big)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    j = only(report, "join")
    assert list(j.rows) == [k * rec.n for k in range(1, 333)]
    assert out.n_experiments == 333
    assert report.of("glitch") == []
    assert peak < 200e6, f"screening peaked at {peak / 1e6:.0f} MB"


def test_jump_while_moving_refused(clean):
    rec = clean[SIGMA]
    k = int(np.argmax(np.abs(np.diff(rec.r)))) + 1   # full speed
    y = rec.y.copy()
    y[k:] += 20e-6                                   # lost encoder counts
    with pytest.raises(DataError, match=rf"column 'y' jumps by 2e-05 m at row {k} while the axis moves"):
        screen(with_(rec, y=y))


def test_jump_inside_a_declared_experiment_refused(clean):
    rec = clean[SIGMA]
    big = joined(rec, 2)
    declared = big.replace(experiment=np.zeros(big.n, dtype=int))
    with pytest.raises(DataError, match=rf"row {rec.n}, inside experiment 0.*'experiment' column"):
        screen(declared)


def test_declared_experiments_are_screened_one_by_one(clean):
    rec = clean[SIGMA]
    big = joined(rec, 2)
    exp = np.repeat([4, 9], rec.n)
    y = big.y.copy()
    y[rec.n + 500] += 40e-6                          # a glitch in the second experiment
    out, report = screen(big.replace(experiment=exp, y=y))
    assert report.of("join") == []                   # the boundary is declared: no jump inside
    g = only(report, "glitch")
    assert g.rows == (rec.n + 500,)                  # file row, not row of the experiment
    np.testing.assert_array_equal(out.experiment, exp)
    assert np.max(np.abs(out.y - big.y)) < 5 * SIGMA


# ------------------------------------------------------------------ quantisation vs saturation


def test_quantised_force_is_loaded_and_noted_not_refused(clean, tmp_path):
    rec = clean[SIGMA]
    u = np.round(rec.u / 0.01) * 0.01                # a DAC with a 10 mN step
    peak_run = int(np.sum(u == u.max()))
    assert peak_run >= 30                            # what the old saturation check refused
    path = tmp_path / "quantised.npz"
    save_record(path, with_(rec, u=u))
    loaded = load_record(path)
    out, report = screen(loaded)
    q = only(report, "quantisation")
    assert q.column == "u" and q.size == pytest.approx(0.01, rel=1e-6)
    # 10 mN of a 1.8 N range is a coarse DAC: its rounding noise is named
    assert q.action == "warned" and "rounding noise 0.0029 N rms" in q.message
    assert report.of("glitch") == [] and report.warnings == [q.message]


def test_fine_dac_is_only_noted(clean):
    rec = clean[SIGMA]
    u = np.round(rec.u / 1e-5) * 1e-5                 # 17.4 bits over the range used
    out, report = screen(with_(rec, u=u))
    q = only(report, "quantisation")
    assert q.action == "noted" and q.size == pytest.approx(1e-5, rel=1e-6)
    assert report.warnings == [] and report.of("glitch") == []


def test_clipped_quantised_force_is_still_saturation(clean, tmp_path):
    rec = clean[SIGMA]
    limit = 0.7 * rec.u.max()
    u = np.round(np.clip(rec.u, None, limit) / 0.01) * 0.01
    path = tmp_path / "clipped.npz"
    save_record(path, with_(rec, u=u))
    with pytest.raises(DataError, match=r"'u' is saturated: \d+ consecutive samples .* maximum "
                                        r".*clipped actuator\?; its neighbours point to"):
        load_record(path)


# ------------------------------------------------------------------ time unit


@pytest.mark.parametrize("scale, unit", [(1e3, "milliseconds"), (1e6, "microseconds")])
def test_time_in_wrong_unit_refused_with_the_cause(clean, scale, unit):
    rec = clean[SIGMA]
    with pytest.raises(DataError, match=rf"rec\.csv: column 't': sample time .* far too slow for a "
                                        rf"motion record; y moves smoothly.*{unit}"):
        screen(with_(rec, t=rec.t * scale))


def test_time_as_sample_index_refused(clean):
    rec = clean[SIGMA]
    with pytest.raises(DataError, match="sample index"):
        screen(with_(rec, t=np.arange(rec.n)))


# ------------------------------------------------------------------ drift and constants


@pytest.mark.parametrize("rate", [1e-4, 1e-5])
def test_linear_drift_warned_with_its_rate(clean, rate):
    rec = clean[SIGMA]
    out, report = screen(with_(rec, y=rec.y + rate * rec.t))
    d = only(report, "drift")
    assert d.action == "warned" and d.column == "y" and d.rows[0] == 0
    assert d.size == pytest.approx(rate, rel=0.05)
    assert d.message in report.warnings
    assert report.of("glitch") == [] and report.of("join") == []


def test_constant_y_refused_and_constant_r_warned(clean):
    rec = clean[SIGMA]
    with pytest.raises(DataError, match=r"column 'y' is constant \(0\.2\).*no motion"):
        screen(with_(rec, y=np.full(rec.n, 0.2)))
    out, report = screen(with_(rec, r=np.full(rec.n, 0.2)), purpose="identify")
    assert [f.column for f in report.of("constant")] == ["r"]


def test_one_judgement_of_constant_columns_and_one_verdict_on_rho(clean, tmp_path):
    """Every column is judged constant by one rule (lpvff.data.io.constant_value: a range within 1e-9
    of the magnitude): the same nearly constant column (1e6 + 1e-7 k: rounding, not a signal) is
    refused as y or u, warned about as r, and as rho refused in one line naming it for identify and
    diagnose (also a dimension of several), warned about in a reference."""
    rec = clean[SIGMA]
    flat = 1e6 + 1e-7 * np.arange(rec.n)
    for name in ("y", "u"):
        with pytest.raises(DataError, match=rf"column '{name}' is constant \(1e\+06\)") as info:
            screen(with_(rec, **{name: flat}))
        assert "\n" not in str(info.value)
    path = tmp_path / "flat_u.npz"
    save_record(path, with_(rec, u=flat))
    with pytest.raises(DataError, match=r"column 'u' is constant \(1e\+06\); the record has no excitation"):
        load_record(path)
    _, report = screen(with_(rec, r=flat), purpose="identify")
    assert [(f.column, f.action) for f in report.of("constant")] == [("r", "warned")]
    for purpose in ("identify", "diagnose"):
        with pytest.raises(DataError, match=rf"column 'rho' has \(almost\) no spread.*cannot {purpose}") as info:
            screen(with_(rec, rho=flat), purpose=purpose)
        assert "\n" not in str(info.value)
        with pytest.raises(DataError, match="column 'rho_2' has"):
            screen(with_(rec, rho=np.column_stack([rec.rho, np.full(rec.n, 0.5)])), purpose=purpose)
    _, report = screen(with_(rec, rho=flat).reference(), purpose="reference")
    assert [(f.column, f.action) for f in report.of("constant")] == [("rho", "warned")]
    # a column that moves by more than the rounding of its value is not constant
    _, report = screen(with_(rec, r=rec.r + 1e-6 * np.arange(rec.n)), purpose="identify")
    assert report.of("constant") == []


def test_reference_purpose_checks_only_time_and_constants(clean):
    ref = clean[SIGMA].reference()
    out, report = screen(ref, purpose="reference")
    assert out is ref and not report
    with pytest.raises(DataError, match="milliseconds"):
        screen(with_(ref, t=ref.t * 1e3), purpose="reference")
    with pytest.raises(DataError, match="purpose"):
        screen(ref, purpose="fit")


def test_report_is_json_able(clean):
    import json
    rec = clean[SIGMA]
    y = rec.y.copy()
    y[99] += 1e-5
    _, report = screen(with_(rec, y=y))
    d = json.loads(json.dumps(report.as_dict()))
    assert d["findings"][0]["rows"] == [99] and d["findings"][0]["action"] == "repaired"


# ------------------------------------------------------------------ file-level cases

HEADER = "t,r,rho,u,y"


def rows_of(n=300):
    t = np.arange(n) * 1e-3
    r = 0.1 * np.sin(2 * np.pi * t)
    u = np.cos(2 * np.pi * 3 * t) + 0.01 * np.sin(2 * np.pi * 77 * t)
    return [f"{a!r},{b!r},{b!r},{c!r},{b!r}" for a, b, c in zip(t.tolist(), r.tolist(), u.tolist())]


def test_file_empty_and_header_only(tmp_path):
    (tmp_path / "e.csv").write_text("")
    with pytest.raises(DataError, match=r"e\.csv: file is empty"):
        load_record(tmp_path / "e.csv")
    (tmp_path / "h.csv").write_text(HEADER + "\n")
    with pytest.raises(DataError, match=r"h\.csv: no data rows"):
        load_record(tmp_path / "h.csv")


def test_file_with_bom_and_windows_line_endings(tmp_path):
    body = HEADER + "\r\n" + "\r\n".join(rows_of()) + "\r\n"
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + body.encode())
    rec = load_record(path)
    assert rec.n == 300 and rec.t[1] == pytest.approx(1e-3)


def test_file_semicolon_separated(tmp_path):
    path = tmp_path / "semi.csv"
    path.write_text(HEADER.replace(",", ";") + "\n" + "\n".join(r.replace(",", ";") for r in rows_of()))
    with pytest.raises(DataError, match="semi.csv: missing required columns.*comma-separated"):
        load_record(path)


def test_file_string_in_numeric_column_and_inf(tmp_path):
    rows = rows_of()
    cells = rows[42].split(",")
    cells[3] = "n/a"
    path = tmp_path / "s.csv"
    path.write_text(HEADER + "\n" + "\n".join(rows[:42] + [",".join(cells)] + rows[43:]))
    with pytest.raises(DataError, match=r"line 44 \(row 42\), column 'u': non-numeric value 'n/a'"):
        load_record(path)
    cells[3] = "inf"
    path.write_text(HEADER + "\n" + "\n".join(rows[:42] + [",".join(cells)] + rows[43:]))
    with pytest.raises(DataError, match=r"column 'u' has a non-finite value \(inf\) at row 42 \(line 44\)"):
        load_record(path)


def test_file_with_a_constant_column(tmp_path, clean):
    rec = clean[SIGMA]
    path = tmp_path / "cu.npz"
    save_record(path, with_(rec, u=np.full(rec.n, 0.25)))
    with pytest.raises(DataError, match="column 'u' is constant"):
        load_record(path)
    save_record(path, with_(rec, y=np.full(rec.n, 0.3)))
    with pytest.raises(DataError, match="column 'y' is constant"):
        screen(load_record(path))


def test_1e7_row_folder_is_checked_block_wise(tmp_path):
    """1e7 rows (400 MB of columns) in a folder of .npy files: memory-mapped, checked in blocks."""
    n = 10_000_000
    folder = tmp_path / "big"
    folder.mkdir()
    for name in ("t", "r", "rho", "u", "y"):
        arr = np.lib.format.open_memmap(folder / f"{name}.npy", mode="w+", dtype=np.float64, shape=(n,))
        for lo in range(0, n, 1 << 20):
            k = np.arange(lo, min(n, lo + (1 << 20)))
            arr[lo:lo + k.size] = (k * 1e-4 if name == "t" else
                                   np.sin(k * 1e-5 * (1 + "truy".find(name[0]))))
        arr.flush()
        del arr
    tracemalloc.start()
    try:
        rec = load_record(folder)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert rec.n == n and rec.Ts == pytest.approx(1e-4)
    assert not rec.y.flags.owndata and not rec.y.flags.writeable   # a view of the file
    assert peak < 100e6, f"load_record peaked at {peak / 1e6:.0f} MB for 400 MB of columns"
    del rec


# ------------------------------------------------------------------ measured records (false alarms)


@pytest.fixture(scope="module")
def emps_records():
    from lpvff.data.datasets import load_emps
    try:
        return load_emps("estimation"), load_emps("validation")
    except DataError as exc:
        if os.environ.get("CI"):
            pytest.fail(str(exc))
        pytest.skip(str(exc))


def test_measured_emps_records_raise_no_false_alarm(emps_records):
    """Real rig data (1 kHz, encoder grid 5e-8 m, 5 V pulses in the validation set) screen clean,
    and a 3 um glitch put into them is found at its row."""
    est, val = emps_records
    for rec in (est, val):
        out, report = screen(rec)
        assert out is rec
        assert [f.fault for f in report.findings if f.fault != "quantisation"] == []
        y = rec.y.copy()
        y[5000] += 3e-6
        fixed, report = screen(rec.replace(y=y))
        assert only(report, "glitch").rows == (5000,)
        assert abs(fixed.y[5000] - rec.y[5000]) < 3e-7
    q = screen(est)[1].of("quantisation")
    assert [f.column for f in q] == ["y"] and q[0].size == pytest.approx(5e-8, rel=1e-6)


# ------------------------------------------------------------------ many legitimate steps of u


def stepping_force_record(n=600_000, every=40, sigma_u=1e-4, seed=5):
    """A record whose force steps every ``every`` samples (a snap feedforward's switches: 2.5 per
    100 samples, 15,000 steps in all) while y stays smooth: more steps than the former screen's cap
    of max(10000, N / 100) flagged places."""
    rng = np.random.default_rng(seed)
    Ts = 1e-3
    t = Ts * np.arange(n)
    y = 0.4 + 0.2 * (1 - np.cos(2 * np.pi * 0.05 * t)) + 1e-7 * rng.standard_normal(n)   # from rest
    levels = 0.2 * rng.standard_normal(n // every + 1)
    u = np.cos(2 * np.pi * 0.3 * t) + np.repeat(levels, every)[:n] + sigma_u * rng.standard_normal(n)
    return Record(t=t, r=y.copy(), rho=y.copy(), u=u, y=y, source="steps.npz")


def test_force_that_steps_at_every_snap_switch_is_screened_clean_and_a_glitch_is_still_found():
    rec = stepping_force_record()
    steps = int(np.sum(np.abs(np.diff(rec.u)) > 0.01))
    assert steps > max(10_000, rec.n // 100)            # what the former screen refused
    out, report = screen(rec)
    assert out is rec and [f.fault for f in report.findings] == []
    # a glitch between two steps, and one a few samples after a step, are still outliers
    u = rec.u.copy()
    u[300_020] += 0.05                                  # mid-level: 500 force noise levels
    u[400_012] -= 0.05                                  # 12 samples after the step at 400_000
    fixed, report = screen(rec.replace(u=u))
    g = only(report, "glitch")
    assert (g.column, g.rows) == ("u", (300_020, 400_012))
    assert np.max(np.abs(fixed.u - rec.u)) < 20 * 1e-4  # repaired to within the noise
    np.testing.assert_array_equal(fixed.y, rec.y)


def test_screen_of_many_experiments_equals_the_screen_of_each():
    """Experiments declared in one file are screened at once, as each would be on its own."""
    rec = stepping_force_record(n=30_000, every=97)
    cut = [0, 9_000, 9_500, 21_000, 30_000]              # one short experiment among them
    exp = np.repeat(np.arange(4), np.diff(cut))
    y = rec.y.copy()
    u = rec.u.copy()
    y[9_200] += 5e-6                                     # a glitch in the short experiment
    u[21_003] += 0.03                                    # one just after an experiment's start
    big = rec.replace(y=y, u=u, experiment=exp)
    _, report = screen(big)
    rows = {(f.column, r) for f in report.of("glitch") for r in f.rows}
    each = set()
    for a, b in zip(cut[:-1], cut[1:]):
        sub = Record(t=big.t[a:b] - big.t[a], r=big.r[a:b], rho=big.rho[a:b], u=u[a:b], y=y[a:b])
        each |= {(f.column, a + r) for f in screen(sub)[1].of("glitch") for r in f.rows}
    assert rows == each == {("y", 9_200), ("u", 21_003)}


# ------------------------------------------------------------------ conventions that name their cause


@pytest.mark.parametrize("factor, hint", [(1e3, r"y in mm with r in m\?"), (1e-3, r"r in mm with y in m\?")])
def test_r_and_y_on_different_scales_are_refused_naming_the_units(clean, factor, hint):
    rec = clean[SIGMA]
    with pytest.raises(DataError, match=rf"rec\.csv: columns 'r' and 'y' are on different scales: .*"
                                        rf"times as much\); {hint}"):
        screen(with_(rec, y=rec.y * factor))


def test_a_record_that_starts_in_motion_is_named(clean):
    """The first 0.7 s cut off: the record starts at full speed; the warning names the speed."""
    rec = clean[SIGMA]
    k = int(np.argmax(np.abs(np.diff(rec.r))))
    cut = rec.rows(k, rec.n)
    cut = cut.replace(t=cut.t - cut.t[0], first_row=0)
    _, report = screen(cut)
    f = only(report, "start_in_motion")
    assert f.action == "warned" and f.rows == (0,)
    assert f.size == pytest.approx(abs(rec.r[k + 1] - rec.r[k]) / rec.Ts, rel=1e-9)
    assert "starts in motion" in f.message and "100 % of its peak speed" in f.message
    assert screen(rec)[1].of("start_in_motion") == []                      # the full record: at rest


def test_encoder_freeze_while_moving_is_found_named_and_repaired(clean):
    """y held for 25 samples at full speed (the encoder stalls, then catches up): named a freeze
    (not lost counts), repaired by a polynomial through the neighbours to within the motion's scale."""
    rec = clean[SIGMA]
    k = int(np.argmax(np.abs(np.diff(rec.r)))) - 12
    y = rec.y.copy()
    y[k + 1:k + 26] = y[k]
    out, report = screen(with_(rec, y=y))
    f = only(report, "freeze")
    assert (f.column, f.rows, f.action) == ("y", (k + 1,), "repaired")
    assert "encoder freeze" in f.message and "stands still for 25 samples" in f.message
    assert report.of("join") == []
    # the repair: the frozen stretch moved 12 mm; the polynomial puts it back to within 1 um
    assert abs(rec.y[k + 25] - rec.y[k]) > 1e-2
    assert np.max(np.abs(out.y - rec.y)) < 1e-6
    # the old symptom: without the freeze check the catch-up was refused as lost encoder counts
    long = y.copy()
    long[k + 1:k + 400] = y[k]
    with pytest.raises(DataError, match=r"freezes at .* for 399 samples .* encoder freeze"):
        screen(with_(rec, y=long))


def test_a_still_encoder_at_rest_is_not_a_freeze(clean):
    rec = clean[SIGMA]
    y = np.round(rec.y / 1e-6) * 1e-6            # a 1 um encoder: constant for long at the rests
    _, report = screen(with_(rec, y=y))
    assert report.of("freeze") == []
