"""One term with an all-ones regressor is plain GP regression: compare with scikit-learn.

With ``Phi = I`` eq. (16) is ``K (K + sigma_n^2 I)^-1 w``, the GP posterior mean, so
:class:`~lpvff.gp.estimator.KernelEstimator` must reproduce scikit-learn's
``GaussianProcessRegressor`` (kernel ``ConstantKernel * RBF + WhiteKernel``, no optimiser)
in the predictive mean, the latent standard deviation and the log marginal likelihood.
The estimator scales the data to unit RMS internally and its hyperparameters are in
those units, so scikit-learn is given the scaled data.
"""
import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process import kernels as sk
from threadpoolctl import threadpool_limits

from lpvff.gp.estimator import KernelEstimator
from lpvff.gp.kernels import SquaredExponential

VAR, ELL, NOISE = 0.8, 0.15, 4e-3


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    # small dense problems: extra BLAS threads only oversubscribe a shared machine
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(3)
    rho = np.sort(rng.uniform(0.2, 0.8, 220))
    y = 2.0 * np.cos(7 * rho) + 0.3 * rho + 0.05 * rng.standard_normal(rho.size)
    rho_star = np.linspace(0.15, 0.85, 71)
    scale = np.sqrt(np.mean(y**2))
    kern = sk.ConstantKernel(VAR, "fixed") * sk.RBF(ELL, "fixed") + sk.WhiteKernel(NOISE, "fixed")
    gpr = GaussianProcessRegressor(kern, alpha=0.0, optimizer=None).fit(rho[:, None], y / scale)
    mean, std = gpr.predict(rho_star[:, None], return_std=True)
    latent_std = np.sqrt(std**2 - NOISE)          # sklearn's std includes the white noise
    return dict(rho=rho, y=y, rho_star=rho_star, scale=scale, gpr=gpr,
                mean=mean * scale, std=latent_std * scale, lml=gpr.log_marginal_likelihood_value_)


def fit(data, solver, accuracy=1.0):
    est = KernelEstimator({"f": SquaredExponential(VAR, ELL)}, noise_variance=NOISE, solver=solver,
                          optimize=False, accuracy=accuracy)
    return est.fit(data["rho"], {"f": np.ones_like(data["rho"])}, data["y"])


@pytest.mark.parametrize("solver,accuracy,rtol", [("exact", 1.0, 1e-8), ("scalable", 4.0, 1e-3)])
def test_matches_sklearn(data, solver, accuracy, rtol):
    est = fit(data, solver, accuracy)
    mean, std = est.predict("f", data["rho_star"], return_std=True)
    assert np.max(np.abs(mean - data["mean"])) <= rtol * np.max(np.abs(data["mean"]))
    np.testing.assert_allclose(std, data["std"], rtol=rtol)
    np.testing.assert_allclose(est.log_marginal_likelihood(), data["lml"], rtol=rtol)
    np.testing.assert_allclose(est.log_marginal_likelihood_value_, data["lml"], rtol=rtol)


def test_lml_matches_sklearn_away_from_the_fitted_point(data):
    """The likelihood as a function of the hyperparameters, not only at the fitted ones."""
    est = fit(data, "exact")
    for dv, dl, dn in [(0.5, 1.3, 2.0), (2.0, 0.7, 0.5)]:
        v, ell, noise = VAR * dv, ELL * dl, NOISE * dn
        kern = sk.ConstantKernel(v, "fixed") * sk.RBF(ell, "fixed") + sk.WhiteKernel(noise, "fixed")
        gpr = GaussianProcessRegressor(kern, alpha=0.0, optimizer=None).fit(
            data["rho"][:, None], data["y"] / data["scale"])
        theta = np.log([v, ell, noise])
        np.testing.assert_allclose(est.log_marginal_likelihood(theta), gpr.log_marginal_likelihood_value_,
                                   rtol=1e-8)


def test_reduced_rank_needs_enough_basis_functions(data):
    """A coarse basis is a visible approximation; refining it converges to the exact GP."""
    errs = []
    for acc in (0.5, 1.0, 4.0):
        mean = fit(data, "scalable", acc).predict("f", data["rho_star"])
        errs.append(np.max(np.abs(mean - data["mean"])) / np.max(np.abs(data["mean"])))
    assert errs[2] < 1e-6 < errs[0]
    assert errs[2] <= errs[1] <= errs[0]


def test_derivative_is_derivative_of_the_sklearn_mean(data):
    """theta' from the derivative kernel equals the slope of scikit-learn's posterior mean."""
    est = fit(data, "exact")
    x, h = data["rho_star"][5:-5], 1e-5
    d1 = est.predict("f", x, derivative=1)
    sk_mean = lambda z: data["gpr"].predict(z[:, None]) * data["scale"]
    fd = (sk_mean(x + h) - sk_mean(x - h)) / (2 * h)
    assert np.max(np.abs(d1 - fd)) <= 1e-5 * np.max(np.abs(d1))
