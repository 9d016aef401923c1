"""Reader of the robot recordings (lpvff.robot): units, link-side conversion, contract files, errors."""
import os

import numpy as np
import pytest
import scipy.io

from lpvff import robot as rb
from lpvff.errors import DataError

DATA = "/work/shared/data/robot"
pytestmark = pytest.mark.skipif(not os.path.isfile(f"{DATA}/run_A.mat"), reason="robot data not present")


@pytest.fixture(scope="module")
def run_a():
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
