"""Figures of chapters 3 and 4, built from real (simulated and identified) data.

Each test checks the figure's structure (axes, lines) and that what is drawn obeys the
identity it illustrates: u_dyn is the difference of the dynamic and static snap
feedforwards, the Fig. 6 surface is eq. (24), eq. (16) evaluated literally equals the
estimator's posterior mean, the constant kernel returns a constant.
"""
import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import lpvff.benchmark as bm
from lpvff import plotting as lp
from lpvff.estimator import KernelEstimator
from lpvff.functions import Analytic


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    # small dense problems: BLAS threads only oversubscribe a shared machine
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def res():
    return bm.run(bm.BenchmarkSettings(solver="scalable"), with_true=False)


def _lines(ax):
    return len(ax.get_lines())


def test_error_figure(res):
    fig = lp.plot_errors(res)
    (ax,) = fig.axes
    assert _lines(ax) == 3
    for line, name in zip(ax.get_lines(), ("lti", "static_lpv", "dynamic_lpv")):
        np.testing.assert_allclose(line.get_ydata(), np.abs(res.runs[name].e) + 1e-16)
    # the ordering of the paper's Fig. 3
    r = res.rms()
    assert r["lti"] > r["static_lpv"] > 10 * r["dynamic_lpv"]


def test_udyn_figure_is_total_minus_static(res):
    fig = lp.plot_udyn(res)
    assert len(fig.axes) == 2 and [_lines(a) for a in fig.axes] == [1, 1]
    run = res.runs["dynamic_lpv"]
    u_dyn = fig.axes[0].get_lines()[0].get_ydata()
    total = fig.axes[1].get_lines()[0].get_ydata()
    # the simulator records u_ff from the same trajectory; samples on a snap jump may take the
    # other one-sided limit, so compare away from them
    close = np.abs(total - run.u_ff) <= 1e-9 * np.max(np.abs(run.u_ff))
    assert np.mean(close) > 0.99
    static = res.feedforwards["static_lpv"].force(run.R, run.R[:3])
    np.testing.assert_allclose(total - static, u_dyn, atol=1e-12 * np.max(np.abs(run.u_ff)))


def test_snap_contributions(res):
    t, static, dynamic = lp.snap_contributions(res)
    run = res.runs["dynamic_lpv"]
    theta3 = res.model.snap_function()
    np.testing.assert_allclose(static, theta3(run.rho) * run.R[4], rtol=1e-12)
    # only the snap parameter depends on rho, so the difference is all of u_dyn
    u_dyn = lp.udyn(res.feedforwards["dynamic_lpv"], run)
    np.testing.assert_allclose(dynamic - static, u_dyn, atol=1e-15)
    fig = lp.plot_snap_contributions(res)
    assert len(fig.axes) == 1 and _lines(fig.axes[0]) == 2


def test_udyn_surface_is_eq24(res):
    rho, drho = np.linspace(0.2, 0.8, 7), np.linspace(-0.5, 0.5, 5)
    plant = res.plant
    true = Analytic(lambda r, d: plant.theta_snap(r, d))
    Z = lp.udyn_surface(true, rho, drho, r2=1.0, r3=20.0)
    R, D = np.meshgrid(rho, drho)
    d1, d2 = plant.theta_snap(R, 1), plant.theta_snap(R, 2)
    eq24 = 1.0 * d1 * 1.0 + D**2 * d2 * 1.0 + 2 * D * d1 * 20.0
    np.testing.assert_allclose(Z, eq24, rtol=1e-12, atol=1e-18)
    Z_est = lp.udyn_surface(res.model.snap_function(), rho, drho)
    assert np.max(np.abs(Z_est - Z)) < 0.2 * np.max(np.abs(Z))
    fig = lp.plot_udyn_surface(rho, drho, Z, Z_est)
    assert len(fig.axes) == 5          # three panels and two colour bars


def test_lml_surface_peaks_at_the_optimum(res):
    est = res.model.estimator
    th = est._theta()
    x = th[3] + np.linspace(-1, 1, 5)
    y = th[2] + np.linspace(-2, 2, 5)
    Z = lp.lml_surface(est, 3, 2, x, y, th)
    assert Z.shape == (5, 5)
    assert np.unravel_index(np.argmax(Z), Z.shape) == (2, 2)
    fig = lp.plot_lml_surface(x, y, Z, (th[3], th[2]), "x", "y")
    assert len(fig.axes) == 2 and _lines(fig.axes[0]) == 2       # grid maximum and optimum
    np.testing.assert_allclose(fig.axes[0].get_lines()[1].get_xydata()[0], (th[3], th[2]))


def test_snap_posterior_figure(res):
    rho = res.model.grid(41)
    mean, std = res.model.theta("snap", rho, return_std=True)
    true = res.plant.theta_snap(rho)
    assert np.max(np.abs(mean / true - 1)) < 0.02 and np.all(std > 0)
    fig = lp.plot_snap_posterior(rho, mean, std, true)
    assert len(fig.axes) == 2 and [_lines(a) for a in fig.axes] == [2, 1]


def test_eq16_literal_equals_estimator(res):
    """Eq. (16) with an explicit kernel matrix = the estimator's (exact) posterior mean."""
    model = res.model
    idx = np.arange(0, model.w.size, 10)
    rho = model.estimator.rho_[idx]
    reg = {n: np.asarray(v)[idx] for n, v in model.regressors.items()}
    w = np.asarray(model.w)[idx]
    k = model.estimator.kernels
    gamma = 1e-6
    est = KernelEstimator(dict(k), noise_variance=gamma, solver="exact", optimize=False).fit(rho, reg, w)
    ones = np.ones((rho.size, rho.size))
    lit = lp.eq16_fit(rho, reg, w, {"velocity": k["velocity"].variance * ones,
                                    "acceleration": k["acceleration"].variance * ones,
                                    "snap": k["snap"](rho)}, gamma)
    for name in ("velocity", "acceleration", "snap"):
        ref = est.predict(name, rho)
        np.testing.assert_allclose(lit["theta"][name], ref, rtol=1e-6, atol=1e-9 * np.max(np.abs(ref)))
    np.testing.assert_allclose(lit["lml"], est.log_marginal_likelihood(), rtol=1e-8)


def test_kernel_choice_demo(res):
    demo = lp.kernel_choice_demo(res.model, step=10)
    m = res.plant.m1 + res.plant.m2
    const = demo["constant"]["theta"]["acceleration"]
    ident = demo["identity"]["theta"]["acceleration"]
    np.testing.assert_allclose(const, m, rtol=1e-5)            # one constant, the true value
    zero = demo["regressors"]["acceleration"] == 0
    assert zero.any() and np.all(ident[zero] == 0)             # prior mean where not excited
    assert np.ptp(ident) > 0.5 * m                              # not a constant
    assert demo["constant"]["lml"] > demo["identity"]["lml"]
    t = np.arange(ident.size)
    fig = lp.plot_kernel_choice(t, demo, m)
    assert len(fig.axes) == 1 and _lines(fig.axes[0]) == 3


def test_rms_table():
    table = lp.rms_table_markdown({"lti": 4e-7, "static_lpv": 2e-7, "dynamic_lpv": 4e-9},
                                  bm.PAPER_RMS, {"lti": 4e-7, "static_lpv": 2e-7, "dynamic_lpv": 8e-10})
    rows = table.splitlines()
    assert len(rows) == 5 and rows[2].startswith("| LTI | 4e-07 | 9.9e-08 | 4 |")
