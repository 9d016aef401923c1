"""The scalable (reduced-rank) solver against the exact one on plant data, and long records.

Data: the constructed records of ``benchmarks/scaling.py`` (exact input of the paper's plant
without the inter-mass damper for smooth moves of ``y = r = rho``, plus small force noise).
"""
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lpvff import signals
from lpvff.data.io import save_record
from lpvff.gp.estimator import EXACT_MAX_N, HilbertBasis, KernelEstimator
from lpvff.identification.identify import default_kernels, paper_regressors
from lpvff.gp.kernels import SquaredExponential
from lpvff.systems.plant import TwoMassSpringDamper

ROOT = Path(__file__).resolve().parents[1]


def _load_scaling():
    spec = importlib.util.spec_from_file_location("scaling", ROOT / "benchmarks" / "scaling.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


scaling = _load_scaling()
PLANT = TwoMassSpringDamper()


@pytest.fixture(scope="module")
def record3000():
    d = scaling.make_record(3000)
    w = signals.double_integral(d["t"], d["u"])
    return d, paper_regressors(d["t"], d["y"]), w


@pytest.fixture(scope="module")
def tuned(record3000):
    """Hyperparameters tuned once (by the cheap scalable solver) on the N = 3000 record."""
    d, reg, w = record3000
    est = KernelEstimator(default_kernels(d["rho"]), solver="scalable", noise_variance=1e-6).fit(d["rho"], reg, w)
    return est.kernels_, est.noise_variance_


# Basis size for the 0.1 % agreement: the estimator's default (accuracy 1, here M = 8) leaves a
# 1.7 % difference at the tuned length scale; accuracy 2 (M = 18) is four orders of magnitude better.
ACCURACY = 2.0


def _fixed(record, kernels, noise, solver, accuracy=1.0):
    d, reg, w = record
    return KernelEstimator(dict(kernels), noise_variance=noise, solver=solver, optimize=False,
                           accuracy=accuracy).fit(d["rho"], reg, w)


@pytest.fixture(scope="module")
def exact3000(record3000, tuned):
    return _fixed(record3000, *tuned, "exact")


def test_constructed_record_is_an_exact_plant_input():
    """Without noise, iint u equals the model of the c = 0 plant: the data obey the identity the
    estimator assumes (up to the fourth-order double integral and the tiny jerk term)."""
    d = scaling.make_record(20000, noise=0.0)
    t, y = d["t"], d["y"]
    w = signals.double_integral(t, d["u"])
    R = scaling.reference(t)
    th = PLANT.theta_snap(y)
    model = (PLANT.c2 * signals.integral(t, y - y[0]) + (PLANT.m1 + PLANT.m2) * (y - y[0])
             + th * R[2] + PLANT.c2 / PLANT.m2 * th * R[1])
    snap_term = np.max(np.abs(th * R[2]))
    assert np.max(np.abs(w - model)) < 1e-3 * snap_term


def test_solvers_agree_on_plant_data_with_the_same_hyperparameters(record3000, tuned, exact3000):
    d = record3000[0]
    grid = np.linspace(d["rho"].min(), d["rho"].max(), 101)
    sc = _fixed(record3000, *tuned, "scalable", accuracy=ACCURACY)
    th_ex, th_sc = exact3000.predict("snap", grid), sc.predict("snap", grid)
    assert np.max(np.abs(th_sc - th_ex)) < 1e-3 * np.max(np.abs(th_ex))
    # nearly the same evidence.  At the tuned noise variance (its floor, 1e-12 normalised) G has a
    # condition number near 1e12 and the exact LML itself moves by a few nats with the BLAS
    # threading (measured 37555.1 vs 37558.3; the scalable one is stable): a relative bound there,
    # and a tight absolute one once the noise variance is 100 times larger
    lml_ex, lml_sc = exact3000.log_marginal_likelihood_value_, sc.log_marginal_likelihood_value_
    assert abs(lml_sc - lml_ex) < 3e-4 * abs(lml_ex)
    noisier = exact3000._theta()
    noisier[-1] += np.log(100.0)
    assert abs(sc.log_marginal_likelihood(noisier) - exact3000.log_marginal_likelihood(noisier)) < 0.1
    # the constant parameters agree too, and both estimates are close to m1 m2 / k(rho)
    assert abs(sc.predict("acceleration", grid[:1])[0] - exact3000.predict("acceleration", grid[:1])[0]) < 1e-6
    truth = PLANT.theta_snap(grid)
    assert np.max(np.abs(th_ex - truth)) < 0.05 * np.max(truth)


def test_reduced_rank_error_decreases_as_the_basis_grows(record3000, tuned, exact3000):
    """Same hyperparameters, growing ``accuracy``: M grows with it and the reduced-rank
    posterior mean converges to the exact one (fast: the SE spectral density is Gaussian)."""
    d = record3000[0]
    grid = np.linspace(d["rho"].min(), d["rho"].max(), 101)
    exact = exact3000.predict("snap", grid)
    Ms, errs = [], []
    for acc in (1.0, 1.5, 2.0, 3.0):
        est = _fixed(record3000, *tuned, "scalable", accuracy=acc)
        Ms.append(est._block("snap").basis.M)
        errs.append(np.max(np.abs(est.predict("snap", grid) - exact)) / np.max(np.abs(exact)))
    assert Ms == sorted(Ms) and len(set(Ms)) == len(Ms)
    assert all(b < 0.5 * a for a, b in zip(errs, errs[1:])), (Ms, errs)
    assert errs[-1] < 1e-6


@pytest.mark.parametrize("length_scale", [0.03, 0.1, 0.3])
def test_basis_rule_approximates_the_kernel(length_scale):
    """sum_j S(sqrt(lambda_j)) phi_j(x) phi_j(x') converges to the SE kernel on the data range;
    the M chosen from the length scale already gets within a few per cent of its variance."""
    x = np.linspace(0.2, 0.8, 61)
    k = SquaredExponential(1.0, length_scale)
    K = k(x)
    errs = []
    for acc in (0.5, 1.0, 2.0):
        b = HilbertBasis.for_data(x, length_scale, accuracy=acc, min_M=1)
        F = b(x)
        errs.append(np.max(np.abs(F * k.spectral_density(b.frequencies) @ F.T - K)))
    assert errs[0] > errs[1] > errs[2]
    assert errs[1] < 0.05 and errs[2] < 1e-3


def test_scalable_identifies_a_long_record():
    """N = 2e5 (10 kHz for 20 s), every sample: the scalable solver recovers m1 m2 / k(rho)."""
    d = scaling.make_record(200000)
    w = signals.double_integral(d["t"], d["u"])
    est = KernelEstimator(default_kernels(d["rho"]), solver="scalable", noise_variance=1e-6)
    est.fit(d["rho"], paper_regressors(d["t"], d["y"]), w)
    grid = np.linspace(0.2, 0.8, 101)
    truth = PLANT.theta_snap(grid)
    assert np.max(np.abs(est.predict("snap", grid) - truth)) < 0.05 * np.max(truth)
    assert abs(est.predict("acceleration", grid[:1])[0] - (PLANT.m1 + PLANT.m2)) < 1e-4


def test_cli_exact_solver_refuses_a_too_long_record(tmp_path):
    # a 1e6-sample record (50 kHz): far above the limit, also if the command decimates it first
    n = 1_000_000
    data = tmp_path / "long.npz"
    save_record(data, scaling.make_record(n))
    out = tmp_path / "model.json"
    proc = subprocess.run([sys.executable, "-m", "lpvff", "identify", str(data), "--solver", "exact",
                           "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "exact" in lines[0] and str(EXACT_MAX_N) in lines[0] and "scalable" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()
