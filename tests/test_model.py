"""The feedforward model as data (lpvff.model.spec, lpvff.gp.functions): u_ff = d^n/dt^n w_ff exactly, its
static and LTI limits, specs and model files (and what a hostile one gets), the drive table."""
import json

import numpy as np
import pytest

from lpvff.studies.benchmark import BenchmarkSettings
from lpvff.errors import LpvffError
from lpvff.model.paper import plant_model, polynomial_model, true_feedforwards
from lpvff.gp.functions import Analytic, BasisExpansion, constant
from lpvff.gp.basis import HilbertBasis
from lpvff.model.spec import FeedforwardModel, ModelSpec, Reference, Term, load_model, regressors
from lpvff.systems.plant import TwoMassSpringDamper

P = TwoMassSpringDamper()
TRAJ = BenchmarkSettings().trajectory()


def test_dynamic_force_is_the_second_derivative_of_w_ff():
    """w_ff = 1.5 r + theta_snap(r) r'' differentiated numerically (fine central differences)."""
    model = polynomial_model([constant(1.5), Analytic(lambda rho, d: P.theta_snap(rho, d))], orders=(0, 2))
    ff = model.for_simulation("dynamic", origin=0.0)
    h = 1e-4
    t = np.linspace(1.0, 2.5, 301)

    def w_ff(tt):
        R = TRAJ(tt, 4)
        return 1.5 * R[0] + P.theta_snap(R[0]) * R[2]

    num = (w_ff(t + h) - 2 * w_ff(t) + w_ff(t - h)) / h**2
    R = TRAJ(t, 4)
    assert np.max(np.abs(ff.force(R, R[:3]) - num)) < 1e-6 * np.max(np.abs(num))


def test_static_and_dynamic_differ_exactly_by_u_dyn_of_eq24():
    """Written out here from the chain rule, not by the code that makes the total."""
    ffs = true_feedforwards(P)
    t, R = TRAJ.sample(2e-3)
    rho, drho, ddrho = R[:3]
    u_dyn = (ddrho * P.theta_snap(rho, 1) * R[2] + drho**2 * P.theta_snap(rho, 2) * R[2]
             + 2 * drho * P.theta_snap(rho, 1) * R[3])
    diff = ffs["dynamic_lpv"].force(R, R[:3]) - ffs["static_lpv"].force(R, R[:3])
    assert np.allclose(diff, u_dyn, atol=1e-15)
    assert np.max(np.abs(u_dyn)) > 1e-5          # 4.9e-5 N on the benchmark move: far above atol


def test_constant_parameters_make_dynamic_equal_static_and_lti_freezes_rho():
    model = polynomial_model([constant(2.0), constant(3e-5)], orders=(0, 2))
    t, R = TRAJ.sample(2e-3)
    a = model.for_simulation("dynamic").force(R, R[:3])
    b = model.for_simulation("static").force(R, R[:3])
    assert np.array_equal(a, b)
    assert np.allclose(a, 2.0 * R[2] + 3e-5 * R[4])
    lti = true_feedforwards(P, rho_bar=0.5)["lti"].force(R, R[:3])
    expect = P.c2 * R[1] + (P.m1 + P.m2) * R[2] + P.theta_snap(np.array([0.5]))[0] * R[4]
    assert np.allclose(lti, expect)


def test_sampled_reference_agrees_with_exact_derivatives():
    """force() on a sampled reference (the command's path) vs the trajectory's exact derivatives."""
    model = plant_model(P)
    t, R = TRAJ.sample(2e-3)
    exact = model.for_simulation("dynamic").force(R, R[:3])
    sampled = model.force(Reference.from_samples(t, R[0]))
    rel = np.linalg.norm(sampled["u_ff"] - exact) / np.linalg.norm(exact)
    assert rel < 1e-3
    # the per-term columns add up to u_ff
    assert np.allclose(sum(sampled[k] for k in ("velocity", "acceleration", "snap")), sampled["u_ff"])


def test_forcing_terms_integrate_n_times_in_w_and_give_the_force_back():
    spec = ModelSpec((Term("f", "coulomb"), Term("o", "offset"), Term("c", "cogging", period=0.1)))
    t = np.linspace(0, 2, 2001)
    x = 0.3 * np.sin(np.pi * t) ** 2
    reg = regressors(spec, t, x)
    # offset: w = t^2 / 2 (exactly, the integrator is exact for polynomials up to cubic)
    assert np.allclose(reg["o"], t**2 / 2, atol=1e-12)
    # cogging: second difference of its w-regressor is sin(2 pi x / P)
    d2 = np.diff(reg["c_sin"], 2) / (t[1] - t[0]) ** 2
    assert np.max(np.abs(d2 - np.sin(2 * np.pi * x / 0.1)[1:-1])) < 2e-3


def test_one_integration_model():
    """integrations 1: w = int u, u_ff = d/dt w_ff (a cyclic robot joint)."""
    spec = ModelSpec((Term("inertia", "velocity", "se"),), integrations=1)
    J = Analytic(lambda rho, d: [2 + np.cos(rho), -np.sin(rho), -np.cos(rho)][d])
    model = FeedforwardModel(spec, {"inertia": J}, (0.0, 1.0))
    t = np.linspace(0.5, 2.0, 151)
    R = TRAJ(t, 4)
    h = 1e-5
    w = lambda tt: (2 + np.cos(TRAJ(tt, 1)[0])) * TRAJ(tt, 1)[1]
    num = (w(t + h) - w(t - h)) / (2 * h)
    assert np.max(np.abs(model.for_simulation("dynamic").force(R, R[:3]) - num)) < 1e-6 * np.max(np.abs(num))


def test_spec_errors_are_one_line():
    for bad, text in (({"terms": [{"name": "a", "regressor": "jerkk"}]}, "unknown regressor"),
                      ({"terms": [{"name": "a", "regressor": "position", "kernel": "rbf"}]}, "unknown kernel"),
                      ({"terms": [{"name": "c", "regressor": "cogging"}]}, "period"),
                      ({"terms": []}, "non-empty"),
                      ({"terms": [{"name": "a", "regressor": "position"}], "integrations": 3}, "integrations"),
                      ({"terms": [{"name": "a", "regressor": "position"}, {"name": "a", "regressor": "integral"}]},
                       "unique")):
        with pytest.raises(LpvffError, match=text) as info:
            ModelSpec.from_dict(bad)
        assert "\n" not in str(info.value)


def _model_file(tmp_path, model, **extra):
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"model": model.to_dict(), **extra}))
    return path


def test_model_file_round_trip_is_exact(tmp_path):
    basis = HilbertBasis(0.5, 0.6, 12)
    w = np.random.default_rng(0).normal(size=12)
    model = FeedforwardModel(ModelSpec.paper(), {"velocity": constant(0.1), "acceleration": constant(1.5),
                                                 "snap": BasisExpansion(basis, w)}, (0.2, 0.8))
    back = load_model(_model_file(tmp_path, model))
    rho = np.linspace(0.2, 0.8, 33)
    for d in (0, 1, 2):
        assert np.array_equal(back.theta("snap", rho, d), model.theta("snap", rho, d))


@pytest.mark.parametrize("edit, text", [
    (lambda d: d["model"].pop("parameters"), "parameters"),
    (lambda d: d["model"]["parameters"]["snap"].update(weights=[1.0, 2.0]), "weights"),
    (lambda d: d["model"]["parameters"]["snap"].update(kind="pickle"), "unknown parameter kind"),
    (lambda d: d["model"]["spec"]["terms"].append({"name": "x", "regressor": "magic"}), "unknown regressor"),
    (lambda d: d["model"]["parameters"].update(extra={"kind": "constant", "value": 1.0}), "belong to no term"),
    (lambda d: d["model"]["parameters"]["velocity"].update(value="1.0"), "number"),
    (lambda d: d["model"]["parameters"]["snap"].update(weights=[0.0] * 3_000_000), "more than a model file"),
    (lambda d: d["model"].update(version=99), "version"),
    (lambda d: d["model"]["parameters"]["snap"]["basis"].update(M=10**9), "more than a model file"),
])
def test_edited_or_hostile_model_files_get_one_line(tmp_path, edit, text):
    model = FeedforwardModel(ModelSpec.paper(), {"velocity": constant(0.1), "acceleration": constant(1.5),
                                                 "snap": BasisExpansion(HilbertBasis(0.5, 0.6, 12), np.ones(12))},
                             (0.2, 0.8))
    d = {"model": model.to_dict()}
    edit(d)
    path = tmp_path / "m.json"
    path.write_text(json.dumps(d))
    with pytest.raises(LpvffError, match=text) as info:
        load_model(path)
    assert "\n" not in str(info.value)


def test_nan_truncated_and_non_json_files_refused(tmp_path):
    model = FeedforwardModel(ModelSpec.paper(), {"velocity": constant(0.1), "acceleration": constant(1.5),
                                                 "snap": constant(1e-5)}, (0.2, 0.8))
    text = json.dumps({"model": model.to_dict()})
    for name, body, msg in (("nan.json", text.replace("1.5", "NaN"), "not a number"),
                            ("cut.json", text[: len(text) // 2], "not valid JSON"),
                            ("bin.json", "\x00\x01", "not valid JSON")):
        p = tmp_path / name
        p.write_text(body)
        with pytest.raises(LpvffError, match=msg):
            load_model(p)


def test_export_interpolation_error_falls_with_the_square_of_the_spacing():
    model = plant_model(P)
    _, _, e201 = model.export_table(201)
    cols, rows, e1001 = model.export_table(1001)
    assert cols[:4] == ["rho", "velocity", "velocity_d1", "velocity_d2"]
    assert rows.shape == (1001, 10)
    # linear interpolation of a smooth function: error ~ h^2 / 8 max|theta''| / max|theta|
    assert 20 < e201 / e1001 < 30
    snap = P.theta_snap(np.linspace(0.2, 0.8, 1001))
    assert e1001 == pytest.approx((0.6 / 1000) ** 2 / 8 * abs(P.theta_snap(np.array([0.5]), 2)[0]) / snap.max(),
                                  rel=0.05)


def test_representer_jet_in_one_pass_equals_the_derivative_kernels():
    """The fast path (one exp for theta, theta', theta'') against the kernel's own derivative kernels."""
    from lpvff.gp.functions import ParameterFunction, Representer
    from lpvff.gp.kernels import SquaredExponential

    rng = np.random.default_rng(0)
    r = Representer(SquaredExponential(2.0, 0.3), rng.uniform(0, 1, 50), rng.normal(size=50))
    x = np.linspace(-0.2, 1.2, 5000)
    for fast, generic in zip(r.jet(x), ParameterFunction.jet(r, x)):
        np.testing.assert_allclose(fast, generic, rtol=1e-12, atol=1e-12 * np.max(np.abs(generic)))


# ------------------------------------------------- forces inside the integral ("where": "force")
def _pose_force(x):
    """A force over the position of no parametric family the model knows: a spring plus a bump [N]."""
    return 0.15 * (x - 0.5) / 0.3 + 0.1 * np.exp(-0.5 * ((x - 0.42) / 0.05) ** 2)


def test_rho_dependent_kernel_on_a_force_in_w_is_refused_naming_the_fix():
    for reg in ("offset", "coulomb"):
        with pytest.raises(LpvffError, match='"where": "force"') as info:
            Term.from_dict({"name": "g", "regressor": reg, "kernel": "se"})
        assert "\n" not in str(info.value)
    with pytest.raises(LpvffError, match="where"):
        Term.from_dict({"name": "g", "regressor": "acceleration", "where": "force"})
    with pytest.raises(LpvffError, match="nuisance"):
        Term.from_dict({"name": "d", "regressor": "sinusoid", "frequency": 0.3})
    with pytest.raises(LpvffError, match="frequency"):
        Term.from_dict({"name": "d", "regressor": "sinusoid", "role": "nuisance"})


def _force_model():
    """Paper terms with an SE-like snap, plus a force-placed term over y, built by hand."""
    basis = HilbertBasis(0.5, 0.6, 24)
    rng = np.random.default_rng(1)
    a = rng.normal(size=24) / (1 + np.arange(24)) ** 2
    spec = ModelSpec.from_dict({"terms": [
        {"name": "velocity", "regressor": "integral"}, {"name": "acceleration", "regressor": "position"},
        {"name": "snap", "regressor": "acceleration", "kernel": "se"},
        {"name": "pose", "regressor": "offset", "where": "force", "over": "y", "kernel": "se"},
        {"name": "fric", "regressor": "coulomb", "where": "force", "kernel": "se"},
        {"name": "dist", "regressor": "sinusoid", "frequency": 0.3, "role": "nuisance"}]})
    params = {"velocity": constant(0.01), "acceleration": constant(1.5),
              "snap": BasisExpansion(basis, 1e-5 * a), "pose": BasisExpansion(basis, 0.1 * a),
              "fric": BasisExpansion(basis, 0.05 * a[::-1]), "dist_sin": constant(0.05), "dist_cos": constant(0.0)}
    return FeedforwardModel(spec, params, (0.0, 1.0), position_range=(0.0, 1.0))


def test_force_placed_terms_feedforward_is_theta_times_g_and_the_total_stays_exact(tmp_path):
    """u_ff of a model with w-domain and force-placed terms equals the second derivative, by fine
    central differences, of w_ff = 0.01 int r + 1.5 r + snap(r) r'' computed here, plus the force-placed
    terms evaluated directly (their w column is I^2 of the force, so d2/dt2 gives the force back);
    the nuisance sinusoid is not in the feedforward; the model file round-trips."""
    model = _force_model()
    t = np.linspace(1.0, 2.5, 301)
    R = TRAJ(t, 4)
    ref = Reference(t, R, R[:3].copy())
    out = model.force(ref)
    assert "dist" not in out
    pf = model.parameters
    assert np.allclose(out["pose"], pf["pose"](R[0]) * 1.0)
    assert np.allclose(out["fric"], pf["fric"](R[0]) * np.sign(R[1]))
    h = 1e-4

    def w_ff(tt):
        Rt = TRAJ(tt, 4)
        return 1.5 * Rt[0] + pf["snap"](Rt[0]) * Rt[2]

    num = (w_ff(t + h) - 2 * w_ff(t) + w_ff(t - h)) / h**2 + 0.01 * R[1]
    direct = num + pf["pose"](R[0]) + pf["fric"](R[0]) * np.sign(R[1])
    assert np.max(np.abs(out["u_ff"] - direct)) < 1e-6 * np.max(np.abs(direct))
    # the simulator's pointwise feedforward agrees (no integral of the reference needed)
    sampled = model.for_simulation("dynamic", origin=float(R[0][0])).force(R, R[:3])
    assert np.allclose(sampled, out["u_ff"], rtol=0, atol=1e-9 * np.max(np.abs(direct)))
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"model": model.to_dict()}))
    back = load_model(path)
    assert back.spec == model.spec and back.position_range == (0.0, 1.0)
    assert np.array_equal(back.force(ref)["u_ff"], out["u_ff"])
    cols, rows, _ = back.export_table(11)
    assert "y" in cols and "pose_d1" in cols
    assert np.allclose(rows[:, cols.index("pose")], pf["pose"](rows[:, cols.index("y")]))


def _axis(disturbance, targets=(0.2, 0.8, 0.3, 0.7, 0.2), seed=0):
    """The benchmark's two-mass axis under its controller, feedback only, 1e-8 m position noise."""
    from lpvff.data.io import Record
    from lpvff.systems.simulation import simulate
    from lpvff.systems.trajectory import Bounds, multi_move

    s = BenchmarkSettings()
    traj = multi_move(list(targets), Bounds(0.5, 1.0, 4.0, 16.0), Ts=s.Ts, dwell=0.2)
    n = int(round(traj.duration / s.Ts)) + 1
    d = simulate(traj, None, controller=s.controller, Ts=s.Ts, substeps=s.substeps, disturbance=disturbance,
                 noise=1e-8 * np.random.default_rng(seed).standard_normal(n))
    return Record(**d.as_columns()), s


def _paper_terms():
    return [{"name": "velocity", "regressor": "integral"}, {"name": "acceleration", "regressor": "position"},
            {"name": "snap", "regressor": "acceleration", "kernel": "se"}]


def test_a_force_over_the_position_is_learned_inside_the_integral_and_compensated():
    """A spring plus a Gaussian bump on the motor mass: identify with a force-placed SE term over y
    recovers it over the travel (measured: 0.06 % of its peak), and on a reference the fit never saw
    the closed-loop tracking error falls >= 100x against the paper's model (measured: ~4e4x)."""
    from lpvff.identification.identify import identify
    from lpvff.systems.simulation import simulate
    from lpvff.systems.trajectory import Bounds, multi_move

    dist = lambda t, x: _pose_force(x[0])
    record, s = _axis(dist)
    spec = ModelSpec.from_dict({"terms": _paper_terms() + [
        {"name": "pose", "regressor": "offset", "where": "force", "over": "y", "kernel": "se"}]})
    ident = identify(record.t, record.u, record.y, record.rho, spec=spec)
    x = np.linspace(0.2, 0.8, 121)
    err = ident.model.theta("pose", x) + _pose_force(x)        # the loop must supply minus the force
    assert np.max(np.abs(err)) < 0.03 * np.max(np.abs(_pose_force(x)))
    base = identify(record.t, record.u, record.y, record.rho)
    new = multi_move([0.25, 0.75, 0.35, 0.65], Bounds(0.4, 0.9, 4.0, 16.0), Ts=s.Ts, dwell=0.3)
    e = [simulate(new, m.for_simulation("dynamic"), controller=s.controller, Ts=s.Ts, substeps=s.substeps,
                  disturbance=dist).rms_error() for m in (base.model, ident.model)]
    assert e[0] > 100 * e[1]


def test_a_disturbance_at_a_fixed_frequency_is_a_nuisance_term():
    """0.05 N at 0.3 Hz, not a function of the motion: without a term for it theta_snap is far off
    (measured: 100 %); fitted as a nuisance sinusoid it is within 5 % (measured 0.02 %), the nuisance
    amplitude and phase are the disturbance's, and the feedforward leaves it out."""
    from lpvff.identification.identify import identify
    from lpvff.systems.plant import TwoMassSpringDamper

    record, _ = _axis(lambda t, x: 0.05 * np.sin(2 * np.pi * 0.3 * t + 0.4) * np.ones(x.shape[1]))
    g = np.linspace(0.25, 0.75, 11)
    true = TwoMassSpringDamper().theta_snap(g)
    off = identify(record.t, record.u, record.y, record.rho).theta("snap", g)
    assert np.max(np.abs(off / true - 1)) > 0.5
    spec = ModelSpec.from_dict({"terms": _paper_terms() + [
        {"name": "dist", "regressor": "sinusoid", "frequency": 0.3, "role": "nuisance"}]})
    ident = identify(record.t, record.u, record.y, record.rho, spec=spec)
    assert np.max(np.abs(ident.theta("snap", g) / true - 1)) < 0.05
    # u = ... - d: sin(a + 0.4) = sin a cos 0.4 + cos a sin 0.4
    assert ident.theta("dist_sin", g[:1])[0] == pytest.approx(-0.05 * np.cos(0.4), rel=0.01)
    assert ident.theta("dist_cos", g[:1])[0] == pytest.approx(-0.05 * np.sin(0.4), rel=0.01)
    ref = Reference(record.t, np.array([record.r, *np.zeros((4, record.n))]), np.array([record.rho] * 3))
    assert "dist" not in ident.model.force(ref)


def test_the_two_delays_each_exact_where_they_are_used():
    """A model's delay is applied two ways (lpvff.signals.advance says why): a sampled reference is
    shifted by the cubic spline through its samples, the simulator's exact derivatives by their
    Taylor series. Against the trajectory itself at t + d: the Taylor shift is exact (to rounding)
    wherever no snap switch lies between t and t + d, and only there (across a switch it is off by
    1 % in the jerk); the spline is accurate on r everywhere (1e-11 of its range) but not exact on the
    derivative rows, which a sampled reference takes from differences anyway."""
    from lpvff.model.spec import _taylor_shift
    from lpvff.systems.trajectory import Bounds, point_to_point

    Ts, d = 1e-3, 2.5e-3
    traj = point_to_point(0.3, Bounds(0.5, 1, 4, 16), Ts=Ts, start=0.2)
    t = np.arange(int(round(traj.duration / Ts)) + 1) * Ts
    R, exact = traj(t, 4), traj(np.minimum(t + d, t[-1]), 4)
    b = np.asarray(traj.breaks)
    clear = ~np.any((b[None, :] > t[:, None]) & (b[None, :] <= t[:, None] + d), axis=1)
    scale = np.max(np.abs(R), axis=1)[:, None]
    taylor = np.abs(_taylor_shift(R, d) - exact) / scale
    assert np.max(taylor[:, clear]) < 1e-14
    assert np.max(taylor[3, ~clear]) > 1e-3
    spline = np.abs(Reference(t, R, R[:3]).shifted(d).R - exact) / scale
    assert np.max(spline[0]) < 1e-11 and np.max(spline[2]) < 1e-5
    assert np.max(spline[2, clear]) > 1e3 * np.max(taylor[2, clear])
