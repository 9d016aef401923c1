"""The Section 5 benchmark end to end (issue 2's acceptance figures). Takes about a minute."""
import numpy as np
import pytest

from lpvff.benchmark import PAPER_RMS, BenchmarkSettings, run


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
