"""Kernels: derivative kernels, log-hyperparameter gradients, spectral density."""
import numpy as np
import pytest
from scipy import integrate

from lpvff.gp.kernels import ConstantKernel, SquaredExponential

X = np.linspace(0.0, 1.0, 7)
Y = np.linspace(0.05, 0.95, 5)


@pytest.mark.parametrize("dx,dy", [(1, 0), (0, 1), (1, 1), (2, 0), (2, 1), (2, 2)])
def test_se_derivative_kernels_match_finite_differences(dx, dy):
    k = SquaredExponential(1.7, 0.23)
    h = 1e-5
    if dx > 0:
        num = (k(X + h, Y, dx=dx - 1, dy=dy) - k(X - h, Y, dx=dx - 1, dy=dy)) / (2 * h)
    else:
        num = (k(X, Y + h, dx=dx, dy=dy - 1) - k(X, Y - h, dx=dx, dy=dy - 1)) / (2 * h)
    assert np.allclose(k(X, Y, dx=dx, dy=dy), num, rtol=1e-6, atol=1e-6 * np.abs(num).max())


@pytest.mark.parametrize("dx,dy", [(0, 0), (1, 0), (2, 2)])
def test_se_gradient_in_log_hyperparameters(dx, dy):
    k = SquaredExponential(0.8, 0.31)
    _, grad = k(X, Y, eval_gradient=True, dx=dx, dy=dy)
    e = 1e-6
    for j in range(2):
        up, dn = k.theta.copy(), k.theta.copy()
        up[j] += e
        dn[j] -= e
        num = (k.clone_with_theta(up)(X, Y, dx=dx, dy=dy) - k.clone_with_theta(dn)(X, Y, dx=dx, dy=dy)) / (2 * e)
        assert np.allclose(grad[..., j], num, rtol=1e-6, atol=1e-8)


def test_kernel_matrices_are_positive_semidefinite():
    x = np.random.default_rng(0).uniform(0, 1, 40)
    for k in (SquaredExponential(1.0, 0.1), ConstantKernel(2.0)):
        assert np.linalg.eigvalsh(k(x)).min() > -1e-10


def test_constant_kernel_is_all_ones_not_identity():
    K = ConstantKernel(3.0)(X)
    assert np.all(K == 3.0)
    assert np.all(ConstantKernel(3.0)(X, dx=1) == 0.0)


def test_spectral_density_integrates_to_the_variance():
    k = SquaredExponential(2.5, 0.4)
    total, _ = integrate.quad(lambda w: k.spectral_density(w), -np.inf, np.inf)
    assert abs(total / (2 * np.pi) - 2.5) < 1e-8


def test_bounds_are_checked():
    with pytest.raises(ValueError, match="outside its bounds"):
        SquaredExponential(1.0, 5.0, length_scale_bounds=(0.1, 1.0))
