"""A record identified in batches of whole experiments (lpvff.identification.batches).

The record: 48 closed-loop experiments of the paper's plant (feedback only) over the 0.2 -> 0.8 ->
0.2 m move of tests/test_faults.py, each with its own position noise (1e-7 m), written as a folder
of .npy columns and read back memory-mapped. The batch sizes are scaled down (a record of more than
50,000 rows goes in batches of about 30,000 rows, with a pilot of about 30,000 rows) so that the
batched path runs on a record a test can simulate.
"""
import os

import numpy as np
import pytest

from lpvff.data.faults import screen
from lpvff.data.io import Record, experiment_slices, load_record, save_record
from lpvff.gp.estimator import WeightStatistics
from lpvff.identification import batches
from lpvff.identification.identify import IdentifyOptions, identify, prepare_experiments
from lpvff.model.spec import ModelSpec, force_integral
from lpvff.studies.benchmark import BenchmarkSettings
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, multi_move

SIGMA = 1e-7
K = 48
SIZES = {"samples": 50_000, "pilot_samples": 30_000, "batch_samples": 30_000}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    s = BenchmarkSettings()
    tr = multi_move((0.2, 0.8, 0.2), Bounds(0.5, 1.0, 4.0, 16.0), Ts=s.Ts, dwell=0.5)
    n = int(round(tr.duration / s.Ts)) + 1
    noise = SIGMA * np.random.default_rng(11).standard_normal((K, n))
    d = simulate(tr, None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, noise=noise)
    cols = {"t": np.tile(d.t, K), "r": np.tile(d.r, K), "rho": np.tile(d.r, K), "u": d.u.reshape(-1),
            "y": d.y.reshape(-1), "experiment": np.repeat(np.arange(K), n)}
    path = tmp_path_factory.mktemp("batches") / "record"
    save_record(str(path), cols)
    return str(path), n


@pytest.fixture(scope="module")
def record(folder):
    return load_record(folder[0])


@pytest.fixture(scope="module")
def batched(record):
    plan = batches.batch_plan(record, **SIZES)
    return plan, batches.identify_in_batches(record, plan, processes=1)


def test_the_plan_covers_the_record_in_whole_experiments(record, batched):
    plan, _ = batched
    assert len(plan.batches) >= 4
    assert plan.batches[0][0] == 0 and plan.batches[-1][1] == record.n
    assert all(a[1] == b[0] for a, b in zip(plan.batches, plan.batches[1:]))       # contiguous
    starts = {a for _, a, _ in record.experiment_bounds()}
    assert all(a in starts for a, _ in plan.batches)                               # whole experiments
    assert batches.MAX_NUISANCE < len(plan.pilot) < K


def test_in_memory_when_short_few_experiments_or_a_fit_the_batches_do_not_cover(record):
    assert batches.batch_plan(record, **{**SIZES, "samples": record.n}) is None
    few = record.rows(0, record.experiment_bounds()[batches.MAX_NUISANCE][1])     # 20 experiments
    assert batches.batch_plan(few, samples=1000) is None
    assert batches.batch_plan(record, options=IdentifyOptions(noise_model="increments"), **SIZES) is None
    assert batches.batch_plan(record, options=IdentifyOptions(solver="exact"), **SIZES) is None


def test_batches_reduce_to_the_statistics_of_the_whole_record(record, batched):
    """The merged statistics of the batches equal one reduction of every prepared row (an independent
    path: the whole record prepared at once by identify's preprocessing, then one from_samples)."""
    plan, (ident, _, _) = batched
    est = ident.estimator
    bases = {b.name: b.basis for b in est.blocks}
    merged = batches._merge_tree([r.stats for r in batches._stream(record, plan, ident.processing, bases, 1, None)])

    whole, _ = screen(Record(t=np.array(record.t), r=np.array(record.r), rho=np.array(record.rho),
                             u=np.array(record.u), y=np.array(record.y), experiment=np.array(record.experiment)))
    spec = ModelSpec.paper()
    parts = experiment_slices(whole.n, whole.experiment)
    w = np.concatenate([force_integral(whole.t[s], whole.u[s], 2) for s in parts])
    prep = prepare_experiments(spec, whole.t, whole.y, w, parts, ident.processing.cutoff_hz, IdentifyOptions())
    idx = np.concatenate(prep.idx)
    one = WeightStatistics.from_samples(whole.rho[idx], {c: np.concatenate(v) for c, v in prep.REG.items()},
                                        np.concatenate(prep.W), bases)
    assert merged.n == one.n == idx.size == ident.processing.sample_index.size
    np.testing.assert_array_equal(ident.processing.sample_index, idx)
    # R is unique up to the signs of its rows: compare R^T R and R^T z, scaled to unit columns
    d = 1 / np.sqrt(np.diag(one.R.T @ one.R))
    np.testing.assert_allclose(d[:, None] * (merged.R.T @ merged.R) * d, d[:, None] * (one.R.T @ one.R) * d,
                               atol=1e-11)
    zs = np.linalg.norm(one.z)
    np.testing.assert_allclose(d * (merged.R.T @ merged.z) / zs, d * (one.R.T @ one.z) / zs, atol=1e-11)
    assert merged.r0 == pytest.approx(one.r0, rel=1e-6)
    for name in one.sum_squares:
        assert merged.sum_squares[name] == pytest.approx(one.sum_squares[name], rel=1e-12)


def test_the_result_does_not_depend_on_the_number_of_processes(record, batched):
    plan, (one, res1, _) = batched
    two, res2, _ = batches.identify_in_batches(record, plan, processes=2)
    assert res1["hyperparameters"] == res2["hyperparameters"]
    g = one.grid()
    for c in ("velocity", "acceleration", "snap"):
        np.testing.assert_array_equal(one.theta(c, g), two.theta(c, g))


def test_batched_fit_agrees_with_the_in_memory_fit(record, batched):
    """The same record identified whole, in memory: the constants agree within their posterior bands
    (both fits see the same rows; they differ in the length scale's treatment and start)."""
    _, (ident, result, _) = batched
    whole = identify(record.t, record.u, record.y, record.rho, experiment=record.experiment)
    assert ident.processing.sample_index.size == whole.processing.sample_index.size
    for c in ("velocity", "acceleration"):
        a, sa = ident.theta(c, ident.rho[:1], return_std=True)
        b, sb = whole.theta(c, whole.rho[:1], return_std=True)
        assert abs(a[0] - b[0]) < 3 * np.hypot(sa[0], sb[0]), c
    assert result["method"]["batches"]["batches"] >= 4
    assert "in batches:" in ident.summary()


def test_a_glitch_in_one_batch_is_repaired_and_named_by_its_file_row(folder, record, batched, tmp_path):
    _, (clean, _, _) = batched
    n = folder[1]
    row = 37 * n + 1500
    cols = {c: np.array(v) for c, v in record.file_columns().items()}
    cols["y"][row] += 2e-5
    save_record(str(tmp_path / "glitch"), cols)
    bad = load_record(str(tmp_path / "glitch"))
    ident, _, faults = batches.identify_in_batches(bad, batches.batch_plan(bad, **SIZES), processes=1)
    (g,) = faults.of("glitch", "y")
    assert g.rows == (row,) and g.action == "repaired" and f"row {row}" in g.message
    a, sa = ident.theta("acceleration", ident.rho[:1], return_std=True)
    assert abs(a[0] - clean.theta("acceleration", clean.rho[:1])[0]) < 3 * sa[0]


def test_the_command_identifies_a_long_record_in_batches(folder, monkeypatch, tmp_path, capsys):
    """``python -m lpvff identify`` on a record above the batch threshold (scaled down here): the
    summary and the JSON say it was reduced in batches, and the model is the batched fit's."""
    import json

    from lpvff.cli.main import main

    for name, value in (("STREAM_SAMPLES", SIZES["samples"]), ("PILOT_SAMPLES", SIZES["pilot_samples"]),
                        ("BATCH_SAMPLES", SIZES["batch_samples"])):
        monkeypatch.setattr(batches, name, value)
    out = tmp_path / "model.json"
    assert main(["identify", folder[0], "--json", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "in batches:" in printed
    res = json.loads(out.read_text())
    assert res["method"]["batches"]["batches"] >= 4 and res["n"] == K * folder[1]
    direct, _, _ = batches.identify_in_batches(load_record(folder[0]),
                                               batches.batch_plan(load_record(folder[0]), **SIZES))
    assert res["theta"]["acceleration"][0] == pytest.approx(direct.theta_acceleration, rel=1e-12)


def test_batches_on_a_dask_cluster_equal_the_in_process_ones(record, batched):
    """identify --workers 2 on a record identified in batches: the batches reduce on a LocalCluster of
    two processes (each batch read here and sent), and the result is the in-process one, bit for bit."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        if not os.environ.get("CI"):     # CI installs it: there the test must run
            pytest.skip("dask.distributed is not installed (pip install dask distributed)")
        raise
    from lpvff.gp.distributed import reduction_on

    plan, (one, res1, _) = batched
    with reduction_on(workers=2) as client:
        two, res2, _ = batches.identify_in_batches(record, plan, client=client)
    assert res1["hyperparameters"] == res2["hyperparameters"]
    g = one.grid()
    for c in ("velocity", "acceleration", "snap"):
        np.testing.assert_array_equal(one.theta(c, g), two.theta(c, g))


@pytest.mark.parametrize("experiment", [36, 37])        # one in the pilot (every second one), one not
def test_a_jump_inside_an_experiment_is_refused_naming_its_file_row(folder, record, tmp_path, experiment):
    from lpvff.errors import DataError

    n = folder[1]
    row = experiment * n + 1200
    cols = {c: np.array(v) for c, v in record.file_columns().items()}
    cols["y"][row:(experiment + 1) * n] += 1e-3
    save_record(str(tmp_path / "jump"), cols)
    bad = load_record(str(tmp_path / "jump"))
    plan = batches.batch_plan(bad, **SIZES)
    assert (experiment * n, (experiment + 1) * n) in plan.pilot or experiment % 2
    with pytest.raises(DataError, match=f"at row {row}, inside experiment {experiment}"):
        batches.identify_in_batches(bad, plan, processes=1)
