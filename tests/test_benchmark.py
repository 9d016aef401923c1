"""The Section 5 benchmark end to end (issue 2's acceptance figures). Takes about a minute.

ONE setting is calibrated on the paper (the snap bound d, on the LTI error, benchmarks/calibrate.py);
static and dynamic LPV are predictions.  Measured with the default settings (d = 2.553 m/s^4, exact
solver, `python -c "import lpvff.studies.benchmark as b; print(b.run().rms())"`):
LTI 9.81e-8 m (paper 9.9e-8), static LPV 5.30e-8 m (5.9e-8, ratio 0.90), dynamic LPV 1.84e-9 m
(1.4e-9, ratio 1.31); true-parameter floor of dynamic LPV 1.51e-10 m.
"""
import pytest

from lpvff.studies.benchmark import PAPER_RMS, BenchmarkSettings, run


@pytest.fixture(scope="module")
def result():
    return run()


def test_settings_match_the_paper_where_it_is_specific():
    s = BenchmarkSettings()
    t, R = s.trajectory().sample(s.Ts)
    assert t.size == 1810
    assert abs(R[0].min() - 0.2) < 1e-12 and abs(R[0].max() - 0.8) < 1e-12


def test_ordering_and_within_a_decade_of_the_paper(result):
    rms = result.rms()
    assert rms["lti"] > rms["static_lpv"] >= 10 * rms["dynamic_lpv"]
    for k, v in rms.items():
        assert PAPER_RMS[k] / 10 <= v <= PAPER_RMS[k] * 10, (k, v)


def test_the_calibrated_lti_error_is_the_papers(result):
    # the calibration: LTI with the true parameters at rho_bar, 9.81e-8 m against 9.9e-8 m (-0.9 %)
    assert abs(result.rms()["lti"] / PAPER_RMS["lti"] - 1) < 0.02
    assert result.settings.d == 2.553 and "snap bound" in result.settings.calibrated


def test_static_and_dynamic_lpv_predict_the_paper_within_a_factor_two(result):
    rms = result.rms()
    # measured: static LPV 5.30e-8 / 5.9e-8 = 0.90; dynamic LPV 1.84e-9 / 1.4e-9 = 1.31
    for name in ("static_lpv", "dynamic_lpv"):
        assert 0.5 < rms[name] / PAPER_RMS[name] < 2, (name, rms[name])
    # the true-parameter floor of dynamic LPV (1.51e-10 m) lies below the identified one
    assert result.true_runs["dynamic_lpv"].rms_error() < rms["dynamic_lpv"] / 5


def test_theta3_within_five_percent(result):
    assert result.theta3_relative_error() < 0.05


def test_identified_floor_sits_above_true_parameter_floor(result):
    rms = result.rms()
    assert result.true_runs["dynamic_lpv"].rms_error() < rms["dynamic_lpv"]


def test_json_has_the_contract_keys(result):
    d = result.to_dict()
    assert set(d) >= {"rms", "paper_rms", "theta3_max_relative_error", "settings"}
    assert set(d["rms"]) == {"lti", "static_lpv", "dynamic_lpv"}
    assert d["settings"]["Ts"] == 2e-3 and d["settings"]["n_samples"] == 1810
    assert all(m["stable"] for m in d["settings"]["margins"])
    # every field of BenchmarkSettings is reported, the calibrated one named
    assert set(BenchmarkSettings.__dataclass_fields__) <= set(d["settings"])
    assert d["settings"]["d"] == 2.553 and "benchmarks/calibrate.py" in d["settings"]["calibrated"]
