"""Reader of the robot recordings (lpvff.data.robot): units, link-side conversion, contract files, errors."""
import os

import numpy as np
import pytest
import scipy.io

from lpvff.data import datasets, robot as rb
from lpvff.errors import DataError
from lpvff.identification.identify import identify
from lpvff.model.spec import ModelSpec, Reference, Term

DATA = None   # the folder of the recordings, set by need_data() (found by lpvff.data.datasets)


def need_data():
    """Find the recordings through lpvff.data.datasets; skip (fail when CI is set) if none is reachable."""
    global DATA
    try:
        DATA = os.fspath(datasets.robot_paths()["A"].parent)
    except DataError as exc:
        if os.environ.get("CI"):
            pytest.fail(str(exc))
        pytest.skip(str(exc))
    return DATA


@pytest.fixture(scope="module")
def run_a():
    need_data()
    return rb.load_run(f"{DATA}/run_A.mat")


def test_link_side_units(run_a):
    raw = scipy.io.loadmat(f"{DATA}/run_A.mat", squeeze_me=True, struct_as_record=False)
    rec = raw["rec"]
    # torque on the link side is the motor torque times the gear ratio (axis 1: 1798/7)
    assert np.allclose(run_a.gear, rb.GEAR_RATIOS, rtol=1e-12)
    assert np.allclose(run_a.tau[0], rec.act_torque_abs_nm[0] * 1798 / 7, rtol=1e-12)
    # angles in rad; the velocity is the derivative of the angle (to 1 % of its RMS)
    assert np.allclose(run_a.q, np.deg2rad(rec.act_pos_mot_deg), rtol=1e-12)
    dq = np.gradient(run_a.q[0], run_a.Ts)
    assert np.std(dq - run_a.qd[0]) < 0.01 * np.std(run_a.qd[0])
    assert np.allclose(run_a.motor_angle(1), run_a.q[0] * 1798 / 7)
    assert abs(run_a.Ts - 0.004) < 1e-8 and run_a.n == 2501


def test_source_model_torque_is_the_feedforward_of_the_reference(run_a):
    # the source's model torque follows the measured axis-1 torque (correlation 0.95 in this run)
    assert np.corrcoef(run_a.tau[0], run_a.tau_model[0])[0, 1] > 0.9
    # and its M11 (m_all row 1) varies with the pose by more than a factor 1.4 in this run
    assert run_a.inertia_model[0].max() / run_a.inertia_model[0].min() > 1.4


def test_contract_columns_and_experiments(run_a, tmp_path):
    cols = rb.contract_columns(run_a)
    assert list(cols) == ["t", "r", "rho_1", "rho_2", "u", "y"]
    assert np.array_equal(cols["u"], run_a.tau[0]) and np.array_equal(cols["rho_2"], run_a.q[2])
    trimmed = rb.contract_columns(run_a, margin=0.1)
    assert trimmed["t"].size < cols["t"].size and trimmed["t"][0] == 0.0
    p = tmp_path / "ab.csv"
    rb.write_contract_csv(p, [run_a, run_a])
    with open(p) as f:
        header = f.readline().strip().split(",")
    table = np.loadtxt(p, delimiter=",", skiprows=1)
    assert header == ["t", "r", "rho_1", "rho_2", "u", "y", "experiment"]
    assert table.shape == (2 * run_a.n, 7)
    assert np.allclose(np.diff(table[:, 0]), run_a.Ts, rtol=1e-9)          # time continues uniformly
    assert set(table[:, 6]) == {0.0, 1.0} and np.all(np.diff(table[:, 6]) >= 0)


def test_errors_are_one_line_data_errors(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        rb.load_run(tmp_path / "missing.mat")
    bad = tmp_path / "bad.mat"
    bad.write_text("not a mat file")
    with pytest.raises(DataError, match="not a readable MATLAB file"):
        rb.load_run(bad)
    norec = tmp_path / "norec.mat"
    scipy.io.savemat(norec, {"x": np.ones(3)})
    with pytest.raises(DataError, match="struct 'rec'"):
        rb.load_run(norec)
    short = tmp_path / "short.mat"
    scipy.io.savemat(short, {"rec": {"time_cont": np.arange(5.0), "act_pos_mot_deg": np.zeros((6, 4))}})
    with pytest.raises(DataError, match="rec.act_pos_mot_deg' has shape"):
        rb.load_run(short)


# ------------------------------------------------------------------ identification on the recordings
def _columns(keys, absolute=True):
    """Axis 1 of runs ``keys`` (motion interval +- 0.1 s) as arrays; rho = (q2, q2 + q3) when absolute."""
    parts = [rb.contract_columns(rb.load_run(f"{DATA}/run_{k}.mat"), margin=0.1) for k in keys]
    out = {c: np.concatenate([p[c] for p in parts]) for c in ("t", "r", "u", "y")}
    out["t"] = np.arange(out["t"].size) * 0.004
    q2 = np.concatenate([p["rho_1"] for p in parts])
    q3 = np.concatenate([p["rho_2"] for p in parts])
    out["rho"] = np.column_stack([q2, q2 + q3 if absolute else q3])
    out["experiment"] = np.concatenate([np.full(p["t"].size, i) for i, p in enumerate(parts)]) if len(parts) > 1 else None
    m = rb.motion_interval(rb.load_run(f"{DATA}/run_{keys[-1]}.mat"))
    return out, slice(int(round(0.1 / 0.004)), int(round(0.1 / 0.004)) + m.stop - m.start)


def _spec(lpv: bool) -> ModelSpec:
    terms = [Term("inertia", "velocity")] + ([Term("inertia_rho", "velocity", "se")] if lpv else []) + [
        Term("viscous", "position"), Term("coulomb", "coulomb"), Term("offset", "offset")]
    return ModelSpec(tuple(terms), integrations=1, noise="increments")


def _lowpassed_error(u, u_hat, sl):
    from scipy import signal
    b, a = signal.butter(4, 10, fs=250.0)
    e, uu = signal.filtfilt(b, a, u - u_hat)[sl], signal.filtfilt(b, a, u)[sl]
    return float(np.linalg.norm(e) / np.linalg.norm(uu))


def test_lpv_inertia_beats_constant_inertia_on_an_unseen_run():
    """J(q2, q2 + q3) = J0 + GP from runs A and B: its feedforward of run C's reference is at least 15 %
    better (10 Hz low-passed relative torque error during motion) than the constant-inertia one.
    Measured: 0.075 against 0.100 (book chapter 7); a constant inertia cannot reach it on C."""
    need_data()
    est, _ = _columns("AB")
    val, sl = _columns("C")
    ref = Reference.from_samples(val["t"], val["r"], val["rho"])
    err = {}
    for lpv in (False, True):
        ident = identify(est["t"], est["u"], est["y"], est["rho"], spec=_spec(lpv), experiment=est["experiment"],
                         method="raw")
        err[lpv] = _lowpassed_error(val["u"], ident.model.force(ref)["u_ff"], sl)
    assert err[True] < 0.85 * err[False], err
    assert err[True] < 0.09, err


def test_noise_on_the_increments_has_far_more_evidence_than_noise_on_w():
    """Torque noise integrates to a random walk in w = int tau: on every sample of A+B, the evidence of
    white noise on the increments (plus log|det| of the difference map) exceeds that of white noise
    on w by more than 1000 nats (measured: about 17800)."""
    need_data()
    est, _ = _columns("AB")
    ev = {}
    for nm in ("increments", "w"):
        ident = identify(est["t"], est["u"], est["y"], est["rho"], spec=_spec(False), experiment=est["experiment"],
                         method="raw", noise_model=nm, stick_fraction=0.0)
        jac = ident.estimator.operator.log_jacobian() if nm == "increments" else 0.0
        ev[nm] = ident.estimator.log_marginal_likelihood_physical() + jac
        if nm == "increments":
            # stick_fraction = 0 keeps every sample but the first of each experiment
            assert ident.processing.sample_index.size == est["t"].size - 2
    assert ev["increments"] - ev["w"] > 1000, ev


def test_band_of_a_parameter_split_over_two_terms_needs_their_joint_posterior():
    """J = J0 + g(rho): the parts are strongly anti-correlated (the data fix their sum along the
    trajectories), so Identification.theta_sum's band of J on C's path is far narrower than g's alone
    (measured median 22 against 434 kg m^2); the sum of one column is that column (mean and std)."""
    need_data()
    est, _ = _columns("AB")
    val, sl = _columns("C")
    ident = identify(est["t"], est["u"], est["y"], est["rho"], spec=_spec(True), experiment=est["experiment"],
                     method="raw")
    rho = val["rho"][sl]
    m_g, s_g = ident.theta("inertia_rho", rho, return_std=True)
    m1, s1 = ident.theta_sum(["inertia_rho"], rho, return_std=True)
    assert np.allclose(m1, m_g, rtol=1e-10, atol=1e-9) and np.allclose(s1, s_g, rtol=1e-10, atol=1e-9)
    j0 = float(ident.model.theta("inertia", rho[:1])[0])
    m, s = ident.theta_sum(["inertia", "inertia_rho"], rho, return_std=True)
    assert np.allclose(m, j0 + m_g, rtol=1e-10)
    assert np.median(s) < 0.2 * np.median(s_g)


# ------------------------------------------------- a torque of the pose on measured data (chapter 7)
def _axis_records(axis, tmp_path):
    """Runs A+B (two experiments) and C of ``axis`` as screened records, rho = (q2, q2 + q3)."""
    from lpvff.data.faults import screen
    from lpvff.data.io import load_record, save_record

    need_data()
    runs = {k: rb.load_run(f"{DATA}/run_{k}.mat", name=k) for k in "ABC"}
    out = {}
    for keys in ("AB", "C"):
        path = tmp_path / f"axis{axis}_{keys}.csv"
        rb.write_contract_csv(path, [runs[k] for k in keys], axis=axis, margin=0.1)
        cols = load_record(path).file_columns()
        cols["rho_2"] = cols["rho_1"] + cols["rho_2"]
        save_record(path, cols)
        out[keys] = screen(load_record(path), purpose="identify")[0]
    return out


MOTION_SPEC = {"integrations": 1, "noise": "increments", "terms": [
    {"name": "inertia", "regressor": "velocity"}, {"name": "viscous", "regressor": "position"},
    {"name": "coulomb", "regressor": "coulomb"}, {"name": "offset", "regressor": "offset"}]}


def test_diagnose_finds_the_shoulders_torque_of_the_pose_and_not_one_on_the_base_axis(tmp_path):
    """Axis 2 lifts the arm: from a model of the motion alone, diagnose adds a pose_force over rho,
    and the torque error falls on A+B and on run C, which it never fits. Axis 1 turns about the
    vertical (gravity does no work on it): there a pose force is rejected on the held-out blocks."""
    from lpvff.diagnosis.search import diagnose

    spec = ModelSpec.from_dict(MOTION_SPEC, "spec")
    r2 = _axis_records(2, tmp_path)
    out = diagnose(r2["AB"], spec, validation=r2["C"], effects=("pose_force",)).to_dict()
    assert out["effects"] == ["pose_force"] and out["steps"][0]["parameters"]["over"] == "rho"
    assert out["relative_error_after"] < out["relative_error_before"] / 3
    assert out["validation"]["relative_error_after"] < 0.9 * out["validation"]["relative_error_before"]
    r1 = _axis_records(1, tmp_path)
    lpv = dict(MOTION_SPEC, terms=MOTION_SPEC["terms"] + [
        {"name": "inertia_rho", "regressor": "velocity", "kernel": "se"}])
    out1 = diagnose(r1["AB"], ModelSpec.from_dict(lpv, "spec"), effects=("pose_force",)).to_dict()
    assert out1["effects"] == []
    assert all("held-out" in c["rejected"] for c in out1["candidates"] if c["effect"] == "pose_force")
