"""Tests of lpvff.diagnosis.search: evidence identities, undeclared effects in simulated closed-loop
data (found, named, quantified, compensated), silence on data without an effect, and the
published EMPS inverse-model numbers."""

import dataclasses
import json

import numpy as np
import pytest

from lpvff.data import datasets

from lpvff.diagnosis import search as D
from lpvff.data.io import Record
from lpvff.errors import DataError
from lpvff.systems.simulation import simulate
from lpvff.systems.trajectory import Bounds, multi_move

TS = 2e-3
FC, F0, A_COG, P_COG, DELAY, K_POS = 0.3, 0.2, 0.2, 0.05, 4e-3, 1.0


# ---------------------------------------------------------------- evidence


def dense_log_evidence(X, y, s2, v):
    """log N(y; 0, s2 I + X diag(v) X^T) in physical units: noise variance s2, prior variances v."""
    C = s2 * np.eye(len(y)) + (X * v) @ X.T
    _, logdet = np.linalg.slogdet(C)
    return -0.5 * (logdet + y @ np.linalg.solve(C, y) + len(y) * np.log(2 * np.pi))


def _tuned(est, names):
    hp = est.hyperparameters()
    return hp["noise_variance"], np.array([hp[f"{n}_variance"] for n in names])


def test_evidence_is_the_estimators_and_matches_dense_gaussian_at_a_maximum():
    """diagnose's evidence is KernelEstimator's log marginal likelihood (constant kernel per column,
    physical units): it equals the dense Gaussian formula at the tuned hyperparameters, which are a
    maximum of that formula."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(120, 3)) * [1.0, 30.0, 0.01]
    y = 2 * X[:, 0] - 0.3 * X[:, 1] / 30 + 0.5 * rng.normal(size=120)
    names = ["a", "b", "c"]
    value, est = D.evidence(X, y, names, return_estimator=True)
    s2, v = _tuned(est, names)
    assert value == pytest.approx(dense_log_evidence(X, y, s2, v), abs=1e-8)
    # a stationary point: perturbing any hyperparameter lowers the evidence
    for k in range(4):
        for f in (0.9, 1.1):
            s2p, vp = s2, v.copy()
            if k == 0:
                s2p = s2 * f
            else:
                vp[k - 1] *= f
            assert dense_log_evidence(X, y, s2p, vp) <= value + 1e-6   # L-BFGS-B's tolerance
    # the same from samples: KernelEstimator.fit on the columns (same starting hyperparameters)
    # gives the same evidence as the fit from the weight statistics
    start = D._estimator(names, D._r_of(X, y), 120)
    fitted = start.fit(np.zeros(120), {n: X[:, j] for j, n in enumerate(names)}, y)
    assert fitted.log_marginal_likelihood_physical() == pytest.approx(value, abs=1e-8)


def test_evidence_of_a_subset_from_the_weight_statistics():
    """One QR of all columns and the target gives every subset's evidence: it equals the evidence
    computed from the subset's samples (||w - H_S a||^2 = ||z - R_S a||^2 + r0)."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, 5))
    y = X[:, 1] - 0.5 * X[:, 3] + 0.2 * X[:, 4] + 0.3 * rng.normal(size=400)
    names = [f"x{j}" for j in range(5)]
    stats = D._Statistics(names, X, y)
    for subset in ([1], [1, 3], [0, 2, 4], [1, 3, 4]):
        sub = [names[j] for j in subset]
        assert stats.evidence(sub) == pytest.approx(D.evidence(X[:, subset], y, sub), abs=1e-6)
    # evidences of different columns on the same target are comparable: the true support wins
    assert stats.evidence(["x1", "x3", "x4"]) > stats.evidence(["x1", "x3"]) + D.THRESHOLD
    assert stats.evidence(["x1", "x3", "x4"]) > stats.evidence(["x0", "x2", "x4"]) + D.THRESHOLD


def test_useless_columns_never_pass_the_threshold():
    """Evidence gain of regressors unrelated to y: about >= 0 (nested models) and far below 10 nats."""
    rng = np.random.default_rng(1)
    gains = []
    for _ in range(40):
        X = rng.normal(size=(300, 2))
        y = X[:, 0] + rng.normal(size=300)
        extra = rng.normal(size=(300, 2))
        gains.append(D.evidence(np.hstack([X, extra]), y) - D.evidence(X, y))
    gains = np.array(gains)
    # nested models: the larger one's evidence is at least the smaller one's, up to the optimiser's
    # stopping tolerance in the flat direction of a useless column's variance (200x below the threshold)
    assert gains.min() > -0.05
    assert gains.max() < D.THRESHOLD / 2


def test_taylor_shift_of_the_reference_is_exact_for_a_quartic():
    """force_from_derivatives with a delay equals the model evaluated at r(t + tau)."""
    t = np.linspace(0, 1, 11)
    c = np.array([0.3, -0.2, 0.5, 1.0, -0.7])          # r = sum c_k t^k
    p = np.polynomial.Polynomial(c)
    R = np.array([p.deriv(k)(t) for k in range(5)])
    tau = 0.013
    Rs = np.array([p.deriv(k)(t + tau) for k in range(5)])
    model = D.Model(effects=("jerk", "snap", "delay"), delay=tau,
                    names=["velocity", "acceleration", "jerk", "snap", "snap_p", "snap_p2"],
                    theta=np.array([0.1, 1.5, 0.01, 1e-3, 2e-4, 3e-4]), basis=(0.5, 0.3))
    direct = D.Model(effects=("jerk", "snap"), names=model.names, theta=model.theta, basis=model.basis)
    np.testing.assert_allclose(model.force_from_derivatives(R), direct.evaluate(*Rs), rtol=1e-12, atol=1e-12)


def test_bad_input():
    t = np.arange(100) * 1e-3
    with pytest.raises(DataError):
        D.diagnose(Record(t=t, r=t, rho=t, u=t, y=t))           # too short
    ref = Record(t=np.arange(1000) * 1e-3, r=np.zeros(1000), rho=np.zeros(1000))
    with pytest.raises(DataError):
        D.diagnose(ref)                                          # no u, y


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
    """RMS tracking error with the baseline feedforward over that with the diagnosed one."""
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
    # the rigid-body parameters of the plant: m1 + m2 = 1.5 kg, c = 1e-4 (negligible)
    assert out["baseline_parameters"]["acceleration"] == pytest.approx(1.5, rel=2e-3)
    assert out["rms_after"] == out["rms_before"]


def test_no_effect_means_unchanged_tracking(diagnosed, trajectory):
    """Without a discovery the 'after' feedforward is the baseline one: identical closed loop."""
    kw, _, result = diagnosed("noisy")
    assert closed_loop_ratio(trajectory, kw, result) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("Ts", [1e-3, 5e-4])
def test_no_false_discovery_at_other_sample_times(Ts):
    """Faster sampling of the same noisy clean plant (a single move): still 'none'."""
    traj = multi_move([0.2, 0.8], Bounds(0.5, 1, 4, 16), Ts=Ts, dwell=0.2)
    n = int(round(traj.duration / Ts)) + 1
    data = simulate(traj, Ts=Ts, substeps=2, noise=1e-7 * np.random.default_rng(11).standard_normal(n))
    assert D.diagnose(Record(**data.as_columns())).to_dict()["effects"] == []


def test_force_offset(diagnosed, trajectory):
    kw, _, result = diagnosed("offset")
    out = result.to_dict()
    assert out["effect"] == "force_offset"
    assert set(out["effects"]) <= {"force_offset", "snap"}
    # the disturbance pushes with +F0, so the inverse model needs -F0
    assert out["steps"][0]["parameters"]["offset"] == pytest.approx(-F0, rel=0.02)
    assert closed_loop_ratio(trajectory, kw, result) >= 3


def test_delay(diagnosed, trajectory):
    kw, _, result = diagnosed("delay")
    out = result.to_dict()
    assert out["effect"] == "delay"
    assert set(out["effects"]) <= {"delay", "snap"}
    assert out["steps"][0]["parameters"]["delay"] == pytest.approx(DELAY, abs=0.1 * TS)
    # the feedforward from the diagnosed model is advanced by the delay (Taylor shift)
    assert closed_loop_ratio(trajectory, kw, result) >= 3


def test_coulomb_friction_found_first_and_compensated(diagnosed, trajectory):
    """The plant's friction acts on the motor velocity and creeps at rest; the model's acts on
    the measured velocity. The mismatch must not be reported as further effects (jerk, delay)."""
    kw, _, result = diagnosed("coulomb")
    out = result.to_dict()
    assert out["effect"] == "coulomb_friction"
    assert set(out["effects"]) <= {"coulomb_friction", "snap"}
    assert out["steps"][0]["parameters"]["coulomb"] == pytest.approx(FC, rel=0.03)
    assert out["relative_error_after"] < out["relative_error_before"] / 3
    assert closed_loop_ratio(trajectory, kw, result) >= 3


def test_sticking_friction_found_with_its_level(diagnosed, trajectory):
    """sign(v1) friction: the force at rest is set by the stick, not by the velocity; with the rest
    samples excluded once friction is in the model, the level is still found (fit on moving samples)."""
    kw, _, result = diagnosed("stick")
    out = result.to_dict()
    assert out["effect"] == "coulomb_friction"
    assert set(out["effects"]) <= {"coulomb_friction", "snap"}
    assert out["steps"][0]["parameters"]["coulomb"] == pytest.approx(FC, rel=0.03)
    assert closed_loop_ratio(trajectory, kw, result) >= 3


def test_cogging_found_with_its_period_and_compensated(diagnosed, trajectory):
    kw, record, result = diagnosed("cogging")
    out = result.to_dict()
    assert out["effect"] == "cogging"
    assert set(out["effects"]) <= {"cogging", "snap"}
    p = out["steps"][0]["parameters"]
    assert p["period"] == pytest.approx(P_COG, rel=2e-3)
    assert p["cogging_amplitude"] == pytest.approx(A_COG, rel=0.05)
    assert closed_loop_ratio(trajectory, kw, result) >= 3
    # the feedforward for a sampled reference (differentiated numerically) agrees with the
    # one evaluated on the exact reference derivatives
    t, u_before, u_after = result.feedforward(record.reference())
    R = trajectory(t, 4)
    exact = result.final.force_from_derivatives(R)
    inner = slice(50, -50)
    assert np.max(np.abs(u_after - exact)[inner]) < 0.02 * np.max(np.abs(exact))


def _force_from_spec(spec, params, R):
    """The force of a model spec (integrations 2) with constant parameters, from the motion
    derivatives R = (y, dy, d2y, d3y, d4y) (no delay): each term's w-domain regressor
    differentiated twice."""
    y, v, a, j, s = R
    u = np.zeros_like(y)
    for term in spec["terms"]:
        th = params[term["name"]]
        reg = term["regressor"]
        if reg == "integral":
            u += th * v
        elif reg == "position":
            u += th * a
        elif reg == "velocity":
            u += th * j
        elif reg == "acceleration" and term["kernel"] == "polynomial":
            # d2/dt2 (theta(p) y'') with theta(p) = sum_k th_k p^k, p = (y - center) / scale
            P = np.polynomial.Polynomial(th)
            p, dp, ddp = (y - term["center"]) / term["scale"], v / term["scale"], a / term["scale"]
            t0, t1, t2 = P(p), P.deriv(1)(p), P.deriv(2)(p)
            u += t0 * s + 2 * t1 * dp * j + (t2 * dp**2 + t1 * ddp) * a
        elif reg == "coulomb":
            u += th * np.sign(v) if term["smoothing"] == 0 else th * np.tanh(v / term["smoothing"])
        elif reg == "offset":
            u += th
        elif reg == "cogging":
            ph = 2 * np.pi * y / term["period"]
            u += th[0] * np.sin(ph) + th[1] * np.cos(ph)
        else:
            raise AssertionError(f"regressor {reg} not expected here")
    return u


def test_result_is_a_model_spec(diagnosed, trajectory):
    """The final model as a feedforward model spec: the contract's terms, integrations 2, and the
    fitted constant parameters by term name give the same force as the diagnosed model."""
    _, _, result = diagnosed("cogging")
    spec, par = result.spec(), result.parameters()
    assert spec["integrations"] == 2 and "delay" not in spec
    terms = {t["name"]: t for t in spec["terms"]}
    assert terms["velocity"] == {"name": "velocity", "regressor": "integral", "kernel": "constant"}
    assert terms["acceleration"] == {"name": "acceleration", "regressor": "position", "kernel": "constant"}
    assert terms["cogging"]["regressor"] == "cogging"
    assert terms["cogging"]["period"] == pytest.approx(P_COG, rel=2e-3)
    assert np.hypot(*par["cogging"]) == pytest.approx(A_COG, rel=0.05)
    assert par["acceleration"] == pytest.approx(1.5, rel=2e-3)           # m1 + m2 of the plant
    R = trajectory(np.linspace(0, trajectory.duration, 500), 4)
    np.testing.assert_allclose(_force_from_spec(spec, par, R), result.final.evaluate(*R), rtol=1e-12, atol=1e-12)
    out = json.loads(json.dumps(result.to_dict()))
    assert out["model"]["spec"] == spec and out["model_parameters"]["cogging"] == pytest.approx(par["cogging"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.step_models = ()                                        # nothing is attached afterwards


def test_delay_and_friction_as_spec_terms(diagnosed):
    """The delay is the spec's top-level "delay"; Coulomb friction a "coulomb" term with its smoothing."""
    _, _, delayed = diagnosed("delay")
    assert delayed.spec()["delay"] == pytest.approx(DELAY, abs=0.1 * TS)
    _, _, friction = diagnosed("coulomb")
    term = next(t for t in friction.spec()["terms"] if t["regressor"] == "coulomb")
    assert term["kernel"] == "constant" and term["smoothing"] >= 0
    assert friction.parameters()[term["name"]] == pytest.approx(FC, rel=0.03)


def test_position_dependent_force_found_and_compensated(diagnosed, trajectory):
    """A spring force -K (x - 0.5): found as a position-dependent force (Legendre expansion in
    the measured position); the fitted function has slope +K (the inverse model supplies it)."""
    kw, record, result = diagnosed("position")
    out = result.to_dict()
    assert out["effect"] == "position_dependent_force"
    assert set(out["effects"]) <= {"position_dependent_force", "force_offset", "snap"}
    p = result.final.parameters()
    # d/dy of sum_k c_k P_k((y - c) / s) at the centre: P_1' = 1, P_3'(0) = -3/2 (P_2', P_4' vanish)
    slope = (p["position_p1"] - 1.5 * p["position_p3"]) / p["position_scale"]
    assert slope == pytest.approx(K_POS, rel=0.02)
    assert closed_loop_ratio(trajectory, kw, result) >= 3


# ---------------------------------------------------------------- EMPS (measured data)


@pytest.fixture(scope="module")
def emps():
    try:
        return datasets.load_emps("estimation"), datasets.load_emps("validation")
    except DataError as exc:
        pytest.skip(f"EMPS data not available: {exc}")


def test_emps_published_inverse_model(emps):
    """The published recipe reproduces 4.08 % / 5.98 % (M qdd + Fv qd + Fc sign(qd) + offset)
    and the asymmetric model's 3.11 %, and the parameters agree with the published ones."""
    est, val = emps
    model, m = D.refit(est, ["coulomb_friction", "force_offset"])
    p = model.parameters()
    pub = D.PUBLISHED_EMPS["symmetric"]
    assert m["relative_error"] == pytest.approx(pub["relative_error_estimation"], abs=1e-3)
    assert D.evaluate(val, model)["relative_error"] == pytest.approx(pub["relative_error_validation"], abs=1e-3)
    assert p["acceleration"] == pytest.approx(pub["M"], rel=2e-3)
    assert p["velocity"] == pytest.approx(pub["Fv"], rel=5e-3)
    assert p["coulomb"] == pytest.approx(pub["Fc"], rel=5e-3)
    assert p["offset"] == pytest.approx(pub["offset"], rel=2e-2)
    _, ma = D.refit(est, ["coulomb_friction", "force_offset", "asymmetric_friction"])
    assert ma["relative_error"] == pytest.approx(D.PUBLISHED_EMPS["asymmetric"]["relative_error_estimation"],
                                                 abs=1e-3)


@pytest.mark.parametrize("name", ["coulomb", "cogging", "position"])
def test_diagnose_model_file_gives_the_diagnosed_force(diagnosed, trajectory, tmp_path, name):
    """diagnose's JSON is a model file: lpvff.load_model rebuilds it, and the model layer's force (the
    chain rule of u_ff = d2/dt2 w_ff on the spec's w-domain terms) equals the diagnosis's own
    force-domain evaluation of the same model, two independent implementations."""
    from lpvff.model.spec import load_model

    _, _, result = diagnosed(name)
    path = tmp_path / "diag.json"
    path.write_text(json.dumps(result.to_dict()))
    model = load_model(path)
    R = trajectory(np.linspace(0, trajectory.duration, 700), 4)
    np.testing.assert_allclose(model.for_simulation("dynamic").force(R, R[:3]), result.final.evaluate(*R),
                               rtol=1e-10, atol=1e-10 * np.max(np.abs(result.final.evaluate(*R))))


# ------------------------------------------------------ diagnose --model SPEC (a declared model)
def _axis_record(disturbance, seed=0):
    from lpvff.studies.benchmark import BenchmarkSettings

    s = BenchmarkSettings()
    traj = multi_move([0.2, 0.8, 0.3, 0.7, 0.2], Bounds(0.5, 1.0, 4.0, 16.0), Ts=s.Ts, dwell=0.2)
    n = int(round(traj.duration / s.Ts)) + 1
    d = simulate(traj, None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, disturbance=disturbance,
                 noise=1e-8 * np.random.default_rng(seed).standard_normal(n))
    return Record(**d.as_columns())


def _declared_paper(noise="increments"):
    from lpvff.model.spec import ModelSpec

    return ModelSpec.from_dict({"terms": [{"name": "velocity", "regressor": "integral"},
                                          {"name": "acceleration", "regressor": "position"},
                                          {"name": "snap", "regressor": "acceleration", "kernel": "se"}],
                                "noise": noise})


def test_diagnose_on_a_declared_model_finds_friction_and_cogging():
    """From a declared spec: Coulomb friction, then cogging at the residual's line, each by the estimator's
    evidence; the refitted parameters are the plant's (measured: Fc 0.30001 N, period 50.14 mm, +2121 and
    +4458 nats); the force error on the record falls."""
    record = _axis_record(lambda t, x: -0.3 * np.tanh(x[2] / 1e-3) + 0.2 * np.sin(2 * np.pi * x[0] / 0.05))
    result = D.diagnose_spec(record, _declared_paper())
    out = result.to_dict()
    assert out["effects"] == ["coulomb_friction", "cogging"]
    steps = {s["effect"]: s for s in out["steps"]}
    assert steps["coulomb_friction"]["parameters"]["coulomb"] == pytest.approx(0.3, rel=0.01)
    assert steps["cogging"]["parameters"]["period"] == pytest.approx(0.05, rel=0.01)
    assert all(s["evidence"] > D.THRESHOLD for s in out["steps"])
    assert out["relative_error_after"] < 0.5 * out["relative_error_before"]
    assert out["model"]["spec"]["noise"] == "increments"


def test_diagnose_on_a_declared_model_adds_nothing_to_a_clean_record():
    record = _axis_record(None, seed=3)
    out = D.diagnose_spec(record, _declared_paper()).to_dict()
    assert out["effect"] == "none" and out["effects"] == []
    assert out["relative_error_after"] == out["relative_error_before"]
