"""Tests of lpvff.diagnosis: the one search (from the paper's model or a declared spec) finds undeclared
effects in simulated closed-loop data (named, quantified, compensated in closed loop), stays silent on
data without one, finds a force over the position learned inside the integral and a disturbance at a
fixed frequency, and reproduces the published EMPS inverse-model numbers."""

import json

import numpy as np
import pytest

from lpvff.diagnosis import search as D
from lpvff.data.datasets import load_emps
from lpvff.data.io import Record
from lpvff.errors import DataError, LpvffError
from lpvff.gp.functions import Analytic, constant
from lpvff.model.spec import FeedforwardModel, ModelSpec, load_model
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, multi_move

TS = 2e-3
FC, F0, A_COG, P_COG, DELAY, K_POS = 0.3, 0.2, 0.2, 0.05, 4e-3, 1.0


def test_bad_input():
    t = np.arange(100) * 1e-3
    with pytest.raises(DataError):
        D.diagnose(Record(t=t, r=t, rho=t, u=t, y=np.zeros(100)))       # y does not move
    with pytest.raises(LpvffError, match="unknown effect"):
        D.diagnose(Record(t=t, r=t, rho=t, u=t, y=t), effects=("jerk",))


def test_lines_finds_a_period_and_refines_it():
    """_lines: the strongest line of a sampled sinusoid in x refined to 1e-3; a weaker second line is
    found too (its single-line refinement is pulled by the first: measured 1.8 %)."""
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(0.2, 0.8, 4000))
    res = 0.2 * np.sin(2 * np.pi * x / 0.037 + 1) + 0.05 * np.cos(2 * np.pi * x / 0.11) \
        + 0.01 * rng.standard_normal(x.size)
    k = D._lines(x, res, 2 / 0.6, 200.0, count=2)
    assert 1 / k[0] == pytest.approx(0.037, rel=1e-3)
    assert 1 / k[1] == pytest.approx(0.11, rel=3e-2)


# ---------------------------------------------------------------- simulated plant


@pytest.fixture(scope="module")
def trajectory():
    return multi_move([0.2, 0.8, 0.3], Bounds(0.5, 1, 4, 16), Ts=TS, dwell=0.2)


@pytest.fixture(scope="module")
def noise(trajectory):
    n = int(round(trajectory.duration / TS)) + 1
    return 1e-7 * np.random.default_rng(7).standard_normal(n)


CASES = {
    "clean": lambda noise: {},
    "noisy": lambda noise: {"noise": noise},
    "coulomb": lambda noise: {"noise": noise, "disturbance": lambda t, x: -FC * np.tanh(x[2] / 1e-3)},
    # friction with a true sign: the motor mass sticks at rest
    "stick": lambda noise: {"noise": noise, "disturbance": lambda t, x: -FC * np.sign(x[2])},
    "offset": lambda noise: {"noise": noise, "disturbance": lambda t, x: F0 * np.ones(x.shape[1])},
    "cogging": lambda noise: {"noise": noise,
                              "disturbance": lambda t, x: A_COG * np.sin(2 * np.pi * x[0] / P_COG)},
    "delay": lambda noise: {"noise": noise, "input_delay": DELAY},
    # a position-dependent force (a spring to 0.5 m, as from a cable carrier): smooth, not periodic
    "position": lambda noise: {"noise": noise, "disturbance": lambda t, x: -K_POS * (x[0] - 0.5)},
}


@pytest.fixture(scope="module")
def runs(trajectory, noise):
    """Each case simulated once (feedback only), lazily."""
    cache = {}

    def get(name):
        if name not in cache:
            kw = CASES[name](noise)
            data = simulate(trajectory, Ts=TS, substeps=2, **kw)
            cache[name] = (kw, Record(**data.as_columns()))
        return cache[name]
    return get


def closed_loop_ratio(trajectory, kw, result):
    """RMS tracking error with the start model's feedforward over that with the diagnosed one."""
    before, after = result.simulation_feedforwards()
    e_before = simulate(trajectory, before, Ts=TS, substeps=2, **kw).rms_error()
    e_after = simulate(trajectory, after, Ts=TS, substeps=2, **kw).rms_error()
    return e_before / e_after


@pytest.fixture(scope="module")
def diagnosed(runs):
    """Each case diagnosed once."""
    cache = {}

    def get(name):
        if name not in cache:
            kw, record = runs(name)
            cache[name] = (kw, record, D.diagnose(record))
        return cache[name]
    return get


@pytest.mark.parametrize("name", ["clean", "noisy"])
def test_no_effect_reported_without_one(diagnosed, name):
    _, _, result = diagnosed(name)
    out = result.to_dict()
    assert out["effect"] == "none" and out["effects"] == [] and out["steps"] == []
    # the rigid-body parameters of the plant: m1 + m2 = 1.5 kg
    assert out["baseline_parameters"]["acceleration"] == pytest.approx(1.5, rel=2e-3)
    assert out["rms_after"] == out["rms_before"]


def test_no_effect_means_unchanged_tracking(diagnosed, trajectory):
    """Without a discovery the 'after' feedforward is the start model's: identical closed loop."""
    kw, _, result = diagnosed("noisy")
    assert closed_loop_ratio(trajectory, kw, result) == pytest.approx(1.0, abs=1e-12)


def test_no_false_discovery_at_another_sample_time():
    """Faster sampling of the same noisy clean plant (a single move): still 'none'."""
    Ts = 1e-3
    traj = multi_move([0.2, 0.8], Bounds(0.5, 1, 4, 16), Ts=Ts, dwell=0.2)
    n = int(round(traj.duration / Ts)) + 1
    data = simulate(traj, Ts=Ts, substeps=2, noise=1e-7 * np.random.default_rng(11).standard_normal(n))
    assert D.diagnose(Record(**data.as_columns())).to_dict()["effects"] == []


def test_force_offset(diagnosed, trajectory):
    kw, _, result = diagnosed("offset")
    out = result.to_dict()
    assert out["effect"] == "force_offset"
    # the disturbance pushes with +F0, so the inverse model needs -F0
    assert out["steps"][0]["parameters"]["offset"] == pytest.approx(-F0, rel=0.02)
    assert closed_loop_ratio(trajectory, kw, result) >= 3


def test_delay(diagnosed, trajectory):
    kw, _, result = diagnosed("delay")
    out = result.to_dict()
    assert out["effect"] == "delay"
    assert out["steps"][0]["parameters"]["delay"] == pytest.approx(DELAY, abs=0.1 * TS)
    assert result.spec()["delay"] == pytest.approx(DELAY, abs=0.1 * TS)
    # the feedforward of the diagnosed model is advanced by the delay (a Taylor shift in the simulator)
    assert closed_loop_ratio(trajectory, kw, result) >= 3


@pytest.mark.parametrize("name", ["coulomb", "stick"])
def test_coulomb_friction_found_first_with_its_level_and_compensated(diagnosed, trajectory, name):
    """tanh(v1 / 1e-3) or sign(v1) friction on the motor mass: found first, its level within 3 %."""
    kw, _, result = diagnosed(name)
    out = result.to_dict()
    assert out["effect"] == "coulomb_friction"
    assert out["steps"][0]["parameters"]["coulomb"] == pytest.approx(FC, rel=0.03)
    assert result.parameters()["coulomb"] == pytest.approx(FC, rel=0.03)
    if name == "coulomb":
        assert out["relative_error_after"] < out["relative_error_before"] / 3
    else:
        # with a true sign the motor mass sticks at rest, where the force is the loop's and no model of
        # the motion describes it: the residual is compared while the axis moves (2 % of peak speed)
        r = result.residuals()
        moving = np.abs(r["v"]) > 0.02 * np.max(np.abs(r["v"]))
        assert np.linalg.norm(r["after"][moving]) < np.linalg.norm(r["before"][moving]) / 3
    assert closed_loop_ratio(trajectory, kw, result) >= 3


def test_cogging_found_with_its_period_and_compensated(diagnosed, trajectory):
    kw, record, result = diagnosed("cogging")
    out = result.to_dict()
    assert out["effect"] == "cogging"
    p = out["steps"][0]["parameters"]
    assert p["period"] == pytest.approx(P_COG, rel=2e-3)
    assert p["cogging_amplitude"] == pytest.approx(A_COG, rel=0.05)
    assert closed_loop_ratio(trajectory, kw, result) >= 3
    terms = {t["name"]: t for t in result.spec()["terms"]}
    assert terms["cogging"]["period"] == pytest.approx(P_COG, rel=2e-3)


def test_position_dependent_force_found_and_compensated(diagnosed, trajectory):
    """A spring force -K (x - 0.5): found as a pose force (SE kernel over y inside the integral); the
    fitted force has slope +K over the travel (the inverse model supplies it)."""
    kw, record, result = diagnosed("position")
    out = result.to_dict()
    assert out["effect"] == "pose_force"
    model = result.model()
    x = np.linspace(0.3, 0.7, 41)
    f = model.theta("pose_force", x)
    assert np.polyfit(x, f, 1)[0] == pytest.approx(K_POS, rel=0.02)
    assert closed_loop_ratio(trajectory, kw, result) >= 3


@pytest.mark.parametrize("name", ["coulomb", "cogging", "position"])
def test_diagnose_json_is_a_model_file(diagnosed, tmp_path, name):
    """diagnose's JSON is a model file: lpvff.load_model rebuilds the found model, force for force."""
    _, record, result = diagnosed(name)
    path = tmp_path / "diag.json"
    path.write_text(json.dumps(result.to_dict()))
    model = load_model(path)
    t, _, after = result.feedforward(record.reference())
    from lpvff.model.spec import Reference
    ref = Reference.from_samples(record.t, record.r, record.rho)
    np.testing.assert_allclose(model.force(ref)["u_ff"], after, rtol=1e-12, atol=1e-12 * np.max(np.abs(after)))


def test_plot_shows_the_residual_against_time_position_velocity_and_rho(diagnosed):
    _, _, result = diagnosed("cogging")
    fig = result.plot()
    labels = [a.get_xlabel() for a in fig.axes]
    assert labels == ["time [s]", "position y", "velocity dy/dt", "rho"]
    r = result.residuals()
    assert np.sqrt(np.mean(r["after"] ** 2)) < np.sqrt(np.mean(r["before"] ** 2)) / 3


# ------------------------------------------- a force over the position, a disturbance in time
def _pose_force(x):
    """Not a sine: a long-period spring plus a Gaussian bump [N] on the motor mass."""
    return 0.15 * (x - 0.5) / 0.3 + 0.1 * np.exp(-0.5 * ((x - 0.42) / 0.05) ** 2)


def _axis_record(disturbance, seed=0):
    from lpvff.studies.benchmark import BenchmarkSettings

    s = BenchmarkSettings()
    traj = multi_move([0.2, 0.8, 0.3, 0.7, 0.2], Bounds(0.5, 1.0, 4.0, 16.0), Ts=s.Ts, dwell=0.2)
    n = int(round(traj.duration / s.Ts)) + 1
    d = simulate(traj, None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, disturbance=disturbance,
                 noise=1e-8 * np.random.default_rng(seed).standard_normal(n))
    return Record(**d.as_columns())


def _true_model(record, pose=None):
    """The plant's own feedforward (paper eq. 23a with the plant's parameters), plus minus the pose force."""
    P = TwoMassSpringDamper()
    terms = [{"name": "velocity", "regressor": "integral"}, {"name": "acceleration", "regressor": "position"},
             {"name": "snap", "regressor": "acceleration", "kernel": "se"}]
    params = {"velocity": constant(P.c2), "acceleration": constant(P.m1 + P.m2),
              "snap": Analytic(lambda rho, d: P.theta_snap(rho, d))}
    if pose is not None:
        terms.append({"name": "pose", "regressor": "offset", "where": "force", "over": "y", "kernel": "se"})
        params["pose"] = Analytic(lambda x, d: -pose(x) if d == 0 else np.zeros_like(x))
    return FeedforwardModel(ModelSpec.from_dict({"terms": terms}), params, (0.0, 1.0), position_range=(0.0, 1.0))


def test_a_pose_force_is_found_from_the_papers_model_within_3x_of_the_true_parameter_floor():
    record = _axis_record(lambda t, x: _pose_force(x[0]))
    result = D.diagnose(record)
    out = result.to_dict()
    assert out["effects"][0] == "pose_force"
    floor = D.model_error(_true_model(record, _pose_force), record)["relative_error"]
    assert out["relative_error_after"] < 3 * floor
    assert out["relative_error_before"] > 100 * floor


def test_a_disturbance_at_a_fixed_frequency_is_named_with_its_frequency_and_kept_out():
    """0.05 N at 0.3 Hz: diagnose names `disturbance` at 0.3 Hz, fits it as a nuisance term, and the
    snap parameter of the found model is within 5 % of the plant's."""
    record = _axis_record(lambda t, x: 0.05 * np.sin(2 * np.pi * 0.3 * t + 0.4) * np.ones(x.shape[1]))
    result = D.diagnose(record)
    out = result.to_dict()
    assert out["effects"][0] == "disturbance"
    assert out["steps"][0]["parameters"]["frequency"] == pytest.approx(0.3, rel=0.01)
    assert out["steps"][0]["parameters"]["disturbance_amplitude"] == pytest.approx(0.05, rel=0.05)
    g = np.linspace(0.25, 0.75, 11)
    snap = result.final.theta("snap", g)
    assert np.max(np.abs(snap / TwoMassSpringDamper().theta_snap(g) - 1)) < 0.05
    nuisance = [t for t in result.final.spec.terms if t.role == "nuisance"]
    assert [t.regressor for t in nuisance] == ["sinusoid"]


def test_diagnose_on_a_declared_model_finds_friction_and_cogging():
    """From a declared spec: Coulomb friction and cogging at the residual's line, each by the
    estimator's evidence; the refitted parameters are the plant's; the force error on the record falls."""
    record = _axis_record(lambda t, x: -0.3 * np.tanh(x[2] / 1e-3) + 0.2 * np.sin(2 * np.pi * x[0] / 0.05))
    spec = ModelSpec.from_dict({"terms": [{"name": "velocity", "regressor": "integral"},
                                          {"name": "acceleration", "regressor": "position"}]})
    out = D.diagnose(record, spec).to_dict()
    assert set(out["effects"][:2]) == {"coulomb_friction", "cogging"}
    steps = {s["effect"]: s for s in out["steps"]}
    assert steps["coulomb_friction"]["parameters"]["coulomb"] == pytest.approx(0.3, rel=0.01)
    assert steps["cogging"]["parameters"]["period"] == pytest.approx(0.05, rel=0.01)
    assert all(s["evidence"] - s["search_penalty"] > D.THRESHOLD for s in out["steps"])
    assert out["relative_error_after"] < 0.5 * out["relative_error_before"]


# ---------------------------------------------------------------- EMPS (measured data)


@pytest.fixture(scope="module")
def emps():
    try:
        return load_emps("estimation"), load_emps("validation")
    except DataError as exc:
        pytest.skip(f"EMPS data not available: {exc}")


def test_emps_published_inverse_model(emps):
    """The published symmetric structure (M qdd + Fv qd + Fc sign(qd) + offset) identified in w and
    scored in the published band gives the published errors (4.08 % / 5.98 %) and parameters."""
    from lpvff.identification.identify import identify

    est, val = emps
    spec = ModelSpec.from_dict({"terms": [
        {"name": "velocity", "regressor": "integral"}, {"name": "acceleration", "regressor": "position"},
        {"name": "coulomb", "regressor": "coulomb"}, {"name": "offset", "regressor": "offset"}]})
    ident = identify(est.t, est.u, est.y, est.rho, spec=spec)
    m = ident.model
    pub = D.PUBLISHED_EMPS["symmetric"]
    p = {c: float(m.theta(c, est.rho[:1])[0]) for c in spec.columns}
    assert D.model_error(m, est)["relative_error"] == pytest.approx(pub["relative_error_estimation"], abs=2e-3)
    assert D.model_error(m, val)["relative_error"] == pytest.approx(pub["relative_error_validation"], abs=2e-3)
    assert p["acceleration"] == pytest.approx(pub["M"], rel=2e-3)
    assert p["velocity"] == pytest.approx(pub["Fv"], rel=5e-3)
    assert p["coulomb"] == pytest.approx(pub["Fc"], rel=5e-3)
    assert p["offset"] == pytest.approx(pub["offset"], rel=2e-2)


RIGID = {"terms": [{"name": "velocity", "regressor": "integral"}, {"name": "acceleration", "regressor": "position"}]}


def test_emps_diagnosis_at_or_below_the_published_errors(emps):
    """From the rigid-body spec (the EMPS is one mass on a screw: M, Fv), the search finds Coulomb and
    asymmetric friction and lands at or below the published errors on both records."""
    est, val = emps
    out = D.diagnose(est, ModelSpec.from_dict(RIGID), validation=val).to_dict()
    assert out["effects"][0] == "coulomb_friction"
    assert out["relative_error_after"] <= D.PUBLISHED_EMPS["asymmetric"]["relative_error_estimation"]
    assert out["validation"]["relative_error_after"] <= D.PUBLISHED_EMPS["symmetric"]["relative_error_validation"]


def test_summary_renders_the_steps_the_errors_and_the_rejections(diagnosed):
    """summary() is the result printing itself: the effect, its parameters and the errors it reports
    are those of to_dict (read back from the text), and a rejected candidate carries its reason."""
    _, _, result = diagnosed("cogging")
    out, text = result.to_dict(), result.summary()
    assert "added: cogging" in text
    row = next(line for line in text.splitlines() if line.strip().startswith("cogging"))
    assert f"period={out['steps'][0]['parameters']['period']:.4g}" in row
    rec = next(line for line in text.splitlines() if line.strip().startswith("record")).split()
    assert float(rec[1]) == pytest.approx(out["relative_error_before"], rel=1e-3)
    assert float(rec[2]) == pytest.approx(out["relative_error_after"], rel=1e-3)
    rejected = [c for c in out["candidates"] if "rejected" in c and "gain" in c]
    if rejected:
        best = max(rejected, key=lambda c: c["gain"])
        assert best["rejected"] in text


def test_progress_is_called_once_per_fit(runs):
    """The command line's progress line moves with the search: one call per fit of the search (the
    start and, with one candidate effect, that candidate; the found model's refit is identify's)."""
    _, record = runs("offset")
    calls = []
    out = D.diagnose(record, effects=("force_offset",), progress=lambda: calls.append(1)).to_dict()
    assert out["effects"] == ["force_offset"]
    assert len(calls) == 2


def test_line_scan_equals_a_least_squares_fit_per_wavenumber(monkeypatch):
    """_sin_cos_sse solves every wavenumber's sin/cos fit at once by its 2 x 2 normal equations, in
    chunks; here each is fitted on its own by lstsq. The scan's minimum is the planted line."""
    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(0.0, 0.2, 5000))
    res = 0.3 * np.sin(2 * np.pi * x / 0.013 + 0.4) + rng.standard_normal(x.size)
    k = np.linspace(70.0, 85.0, 41)
    ref = []
    for kk in k:
        A = np.column_stack([np.sin(2 * np.pi * kk * x), np.cos(2 * np.pi * kk * x)])
        ref.append(np.sum((res - A @ np.linalg.lstsq(A, res, rcond=None)[0]) ** 2))
    monkeypatch.setattr(D, "SIN_COS_CHUNK", 3 * x.size)          # 3 wavenumbers per chunk
    out = D._sin_cos_sse(x, res, k)
    np.testing.assert_allclose(out, ref, rtol=1e-10)
    assert abs(1 / k[np.argmin(out)] - 0.013) < 0.5 * (1 / 76.5 - 1 / 77.0) + 1e-4


def test_delays_stop_only_past_the_peak_and_well_below_it():
    """The delay grid is fitted in increasing order until the evidence has fallen DELAY_FALLS
    times in a row and lies 2 x threshold below the best: a rising run (a delay to be found) is
    never cut, nor a shallow fall."""
    th = D.THRESHOLD
    assert not D._delays_done([1.0, 5.0, 9.0, 14.0], th)                       # still rising
    assert not D._delays_done([50.0, 40.0, 35.0, 32.0], th)                    # falling, < 20 below
    assert D._delays_done([50.0, 40.0, 30.0, 25.0], th)                        # 25 below the best
    assert not D._delays_done([50.0, 40.0, 20.0, 25.0], th)                    # not falling in a row
    assert not D._delays_done([-1.0, -5.0, -30.0], th)                         # too few fitted
