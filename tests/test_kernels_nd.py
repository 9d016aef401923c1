"""Kernel and reduced-rank basis in several dimensions (ARD squared exponential, tensor Hilbert basis).

Tolerances: derivative kernels vs central differences (h = 1e-5 in rho): rtol 1e-6 relative to the
largest entry; log-hyperparameter gradients vs central differences (e = 1e-6): rtol 1e-6, atol 1e-9;
scikit-learn equality: 1e-12 relative (kernel), 1e-9 (GP posterior mean); 1-D reproduction: bit for
bit; reduced-rank kernel matrix: the largest error falls by more than 100x per doubling of the
accuracy setting, to below 1e-8; reduced-rank GP posterior mean vs exact: 1e-5 / 1e-9 of the
signal's range at accuracy 2 / 3.
"""
import itertools

import numpy as np
import pytest

from lpvff.gp.basis import HilbertBasis, TensorHilbertBasis
from lpvff.gp.kernels import ConstantKernel, SquaredExponential

RNG = np.random.default_rng(3)
X2 = RNG.uniform(-1.0, 1.0, (9, 2)) * [1.0, 2.0]
Y2 = RNG.uniform(-1.0, 1.0, (7, 2)) * [1.0, 2.0]
K2 = SquaredExponential(1.7, [0.4, 0.9])

# every multi-index of total order <= 2 in two dimensions: value, gradient, Hessian
ORDERS = [a for a in itertools.product(range(3), repeat=2) if sum(a) <= 2]


def _shift(P, i, h):
    Q = P.copy()
    Q[:, i] += h
    return Q


@pytest.mark.parametrize("dx,dy", [(a, b) for a in ORDERS for b in ORDERS if sum(a) + sum(b) > 0])
def test_ard_derivative_kernels_match_finite_differences(dx, dy):
    """d^dx_X d^dy_Y k by a central difference of one order lower, in the first dimension that has one."""
    h = 1e-5
    if sum(dx) > 0:
        i = next(j for j in range(2) if dx[j] > 0)
        lo = tuple(a - (j == i) for j, a in enumerate(dx))
        num = (K2(_shift(X2, i, h), Y2, dx=lo, dy=dy) - K2(_shift(X2, i, -h), Y2, dx=lo, dy=dy)) / (2 * h)
    else:
        i = next(j for j in range(2) if dy[j] > 0)
        lo = tuple(a - (j == i) for j, a in enumerate(dy))
        num = (K2(X2, _shift(Y2, i, h), dx=dx, dy=lo) - K2(X2, _shift(Y2, i, -h), dx=dx, dy=lo)) / (2 * h)
    ana = K2(X2, Y2, dx=dx, dy=dy)
    assert np.abs(ana - num).max() <= 1e-6 * np.abs(num).max()


def test_hessian_kernel_is_symmetric_in_the_order_of_differentiation():
    """Mixed partials commute: the (1,1) kernel is the same however it is reached (a check on signs)."""
    K11 = K2(X2, Y2, dx=(1, 1))
    h = 1e-5
    num = (K2(_shift(X2, 1, h), Y2, dx=(1, 0)) - K2(_shift(X2, 1, -h), Y2, dx=(1, 0))) / (2 * h)
    assert np.abs(K11 - num).max() <= 1e-6 * np.abs(num).max()


def test_derivative_kernel_diag_is_the_prior_variance_of_the_derivative():
    for a in ORDERS:
        full = np.diag(K2(X2, X2, dx=a, dy=a))
        assert np.allclose(K2.diag(X2, a), full, rtol=1e-12)
        assert np.all(full > 0)


@pytest.mark.parametrize("dx,dy", [((0, 0), (0, 0)), ((1, 0), (0, 0)), ((0, 1), (1, 0)), ((2, 0), (0, 2)),
                                   ((1, 1), (1, 1))])
@pytest.mark.parametrize("ell", [[0.4, 0.9], 0.6], ids=["ard", "isotropic"])
def test_gradient_in_log_hyperparameters(dx, dy, ell):
    k = SquaredExponential(0.8, ell)
    _, grad = k(X2, Y2, eval_gradient=True, dx=dx, dy=dy)
    assert grad.shape[-1] == k.theta.size == (3 if np.ndim(ell) else 2)
    e = 1e-6
    for j in range(k.theta.size):
        up, dn = k.theta.copy(), k.theta.copy()
        up[j] += e
        dn[j] -= e
        num = (k.clone_with_theta(up)(X2, Y2, dx=dx, dy=dy) - k.clone_with_theta(dn)(X2, Y2, dx=dx, dy=dy)) / (2 * e)
        assert np.allclose(grad[..., j], num, rtol=1e-6, atol=1e-9)


def test_spectral_density_gradient_and_normalisation():
    k = SquaredExponential(2.5, [0.4, 1.3])
    om = RNG.normal(size=(20, 2)) * 3
    S, dS = k.spectral_density(om, eval_gradient=True)
    e = 1e-6
    for j in range(3):
        up, dn = k.theta.copy(), k.theta.copy()
        up[j] += e
        dn[j] -= e
        num = (k.clone_with_theta(up).spectral_density(om) - k.clone_with_theta(dn).spectral_density(om)) / (2 * e)
        assert np.allclose(dS[:, j], num, rtol=1e-6, atol=1e-12)
    # int S d^2 omega / (2 pi)^2 = k(0) = variance (Bochner), by a Riemann sum on a fine grid
    g = np.linspace(-30, 30, 601)
    W = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    total = k.spectral_density(W).sum() * (g[1] - g[0]) ** 2 / (2 * np.pi) ** 2
    assert abs(total - 2.5) < 1e-6
    # the separable ARD density is the product of the 1-D ones
    S1 = SquaredExponential(1.0, 0.4).spectral_density(om[:, 0]) * SquaredExponential(2.5, 1.3).spectral_density(om[:, 1])
    assert np.allclose(S, S1, rtol=1e-12)


def test_ard_kernel_equals_scikit_learn_rbf_times_constant():
    sk = pytest.importorskip("sklearn.gaussian_process.kernels")
    ours = SquaredExponential(1.7, [0.4, 0.9])
    theirs = sk.ConstantKernel(1.7) * sk.RBF(length_scale=[0.4, 0.9])
    assert np.allclose(ours(X2, Y2), theirs(X2, Y2), rtol=1e-12, atol=0)
    # same log-hyperparameters in the same order (variance, length scales), same gradient
    assert np.allclose(ours.theta, theirs.theta, rtol=1e-12)
    _, g_ours = ours(X2, eval_gradient=True)
    _, g_theirs = theirs(X2, eval_gradient=True)
    assert np.allclose(g_ours, g_theirs, rtol=1e-10, atol=1e-14)


def test_one_dimension_is_reproduced_bit_for_bit():
    x = np.linspace(-1.0, 1.0, 13)
    y = np.linspace(-0.9, 0.7, 5)
    k = SquaredExponential(1.3, 0.37)
    ard = SquaredExponential(1.3, [0.37])
    for a in range(3):
        for b in range(3):
            K, G = k(x, y, eval_gradient=True, dx=a, dy=b)
            for other in (k(x[:, None], y[:, None], eval_gradient=True, dx=(a,), dy=(b,)),
                          ard(x[:, None], y[:, None], eval_gradient=True, dx=a, dy=b)):
                assert np.array_equal(K, other[0]) and np.array_equal(G, other[1])
            # against the paper's formula written out (sigma^2 (-1)^a l^-(a+b) He_{a+b}(z) g)
            z = (x[:, None] - y[None, :]) / 0.37
            He = [np.ones_like(z), z, z**2 - 1, z**3 - 3 * z, z**4 - 6 * z**2 + 3][a + b]
            assert np.allclose(K, 1.3 * (-1) ** a * 0.37 ** (-(a + b)) * He * np.exp(-z**2 / 2), rtol=1e-12)
    om = np.linspace(0, 30, 40)
    assert np.array_equal(k.spectral_density(om), k.spectral_density(om[:, None]))
    assert np.array_equal(k.spectral_density(om, True)[1], ard.spectral_density(om, True)[1])
    rho = np.random.default_rng(1).uniform(-0.3, 1.1, 200)
    one = HilbertBasis.for_data(rho, 0.21, accuracy=2.0)
    ten = TensorHilbertBasis.for_data(rho[:, None], [0.21], accuracy=2.0)
    assert ten.M == one.M and ten.centers == (one.center,) and ten.half_widths == (one.half_width,)
    assert np.array_equal(ten.spectral_points[:, 0], one.spectral_points)
    for dd in range(3):
        assert np.array_equal(ten(rho[:, None], (dd,)), one(rho, dd))
    assert np.array_equal(k.spectral_density(ten.spectral_points), k.spectral_density(one.spectral_points))


def test_multi_index_errors_are_one_line():
    with pytest.raises(ValueError, match="multi-index of 2 orders"):
        K2(X2, Y2, dx=1)
    with pytest.raises(ValueError, match="2 non-negative ints"):
        K2(X2, Y2, dx=(1, 0, 0))
    with pytest.raises(ValueError, match="the kernel has 2"):
        K2(X2[:, :1], Y2[:, :1])
    with pytest.raises(ValueError, match="outside its bounds"):
        SquaredExponential(1.0, [0.5, 5.0], length_scale_bounds=[(0.1, 1.0), (0.1, 1.0)])


def test_constant_kernel_in_several_dimensions():
    k = ConstantKernel(2.0)
    assert k(X2, Y2).shape == (9, 7) and np.all(k(X2, Y2) == 2.0)
    assert np.all(k(X2, Y2, dx=(1, 0)) == 0.0)


def _box_data():
    return np.random.default_rng(5).uniform(-1.0, 1.0, (150, 2)) * [1.0, 2.0] + [0.5, -1.0]


def test_tensor_basis_reproduces_the_kernel_matrix_with_falling_error():
    rho = _box_data()
    k = SquaredExponential(1.0, [0.5, 0.8])
    K = k(rho)
    errors, sizes = [], []
    for acc in (1.0, 2.0, 4.0):
        b = TensorHilbertBasis.for_data(rho, k.length_scale, accuracy=acc)
        P = b(rho)
        A = (P * k.spectral_density(b.spectral_points)) @ P.T
        errors.append(np.abs(A - K).max())
        sizes.append(b.M)
    assert sizes[0] < sizes[1] < sizes[2]
    assert errors[1] < errors[0] / 100 and errors[2] < errors[1] / 100 and errors[2] < 1e-8


def test_tensor_basis_derivatives_approximate_the_derivative_kernels():
    rho = _box_data()
    k = SquaredExponential(1.0, [0.5, 0.8])
    b = TensorHilbertBasis.for_data(rho, k.length_scale, accuracy=4.0)
    S = k.spectral_density(b.spectral_points)
    for a, c in [((1, 0), (0, 0)), ((0, 1), (0, 1)), ((1, 1), (0, 0)), ((2, 0), (0, 2))]:
        A = (b(rho, a) * S) @ b(rho, c).T
        K = k(rho, dx=a, dy=c)
        assert np.abs(A - K).max() < 1e-6 * np.abs(K).max()


def test_ellipse_keeps_the_heavy_products_and_grows_slower_than_the_grid():
    rho = _box_data()
    k = SquaredExponential(1.0, [0.5, 0.8])
    grid = TensorHilbertBasis.for_data(rho, k.length_scale, accuracy=2.0, selection="grid")
    ell = TensorHilbertBasis.for_data(rho, k.length_scale, accuracy=2.0)
    assert ell.M < 0.85 * grid.M
    # the products dropped carry (almost) no prior variance: same kernel matrix to 1e-4 of the variance
    Pg, Pe = grid(rho), ell(rho)
    Ag = (Pg * k.spectral_density(grid.spectral_points)) @ Pg.T
    Ae = (Pe * k.spectral_density(ell.spectral_points)) @ Pe.T
    assert np.abs(Ag - Ae).max() < 1e-4
    # ordered by decreasing spectral weight, so truncation by max_M keeps the heaviest
    w = k.spectral_density(ell.spectral_points)
    assert np.all(np.diff(w) <= 1e-15)
    short = TensorHilbertBasis.for_data(rho, k.length_scale, accuracy=2.0, max_M=20)
    assert short.M == 20 and np.array_equal(short.indices, ell.indices[:20])


def test_tensor_basis_functions_are_orthonormal_on_the_box():
    b = TensorHilbertBasis((0.2, -1.0), (1.0, 2.0), np.array([[1, 1], [2, 1], [1, 3], [2, 2]]))
    n = 400
    g1 = 0.2 + np.linspace(-1, 1, n + 1)[:-1] + 1.0 / n        # midpoints
    g2 = -1.0 + np.linspace(-2, 2, n + 1)[:-1] + 2.0 / n
    G = np.stack(np.meshgrid(g1, g2, indexing="ij"), axis=-1).reshape(-1, 2)
    P = b(G)
    gram = P.T @ P * (2.0 / n) * (4.0 / n)
    assert np.allclose(gram, np.eye(4), atol=1e-9)
    assert np.allclose(b.eigenvalues, np.sum(b.spectral_points**2, axis=1))


def test_reduced_rank_posterior_matches_the_exact_gp_and_scikit_learn():
    """GP regression in two dimensions: exact posterior mean (our ARD kernel) = scikit-learn's
    GaussianProcessRegressor with an anisotropic RBF (to 1e-9 relative), and the tensor-basis
    (weight-space) posterior mean = the exact one."""
    gpr_mod = pytest.importorskip("sklearn.gaussian_process")
    skk = pytest.importorskip("sklearn.gaussian_process.kernels")
    rng = np.random.default_rng(11)
    X = rng.uniform(-1, 1, (120, 2)) * [1.0, 0.6]
    f = np.sin(2.0 * X[:, 0]) * np.cos(3.0 * X[:, 1])
    y = f + 0.01 * rng.normal(size=f.size)
    var, ell, noise = 0.8, [0.6, 0.4], 1e-4
    Xs = rng.uniform(-0.9, 0.9, (40, 2)) * [1.0, 0.6]
    k = SquaredExponential(var, ell)
    K = k(X) + noise * np.eye(len(X))
    exact = k(Xs, X) @ np.linalg.solve(K, y)
    gpr = gpr_mod.GaussianProcessRegressor(skk.ConstantKernel(var, "fixed") * skk.RBF(ell, "fixed"),
                                           alpha=noise, optimizer=None, normalize_y=False).fit(X, y)
    assert np.allclose(exact, gpr.predict(Xs), rtol=1e-9, atol=1e-9 * np.ptp(f))
    # derivative of the posterior mean: our derivative kernel against a central difference of sklearn's mean
    h = 1e-5
    d_exact = k(Xs, X, dx=(1, 0)) @ np.linalg.solve(K, y)
    d_num = (gpr.predict(Xs + [h, 0]) - gpr.predict(Xs - [h, 0])) / (2 * h)
    assert np.allclose(d_exact, d_num, rtol=1e-5, atol=1e-5 * np.abs(d_num).max())
    for accuracy, tol in ((2.0, 1e-5), (3.0, 1e-9)):      # measured: 5e-7 (M = 234) and 2e-13 (M = 770)
        basis = TensorHilbertBasis.for_data(X, ell, accuracy=accuracy)
        Phi, s = basis(X), k.spectral_density(basis.spectral_points)
        a = np.linalg.solve(Phi.T @ Phi + noise * np.diag(1 / s), Phi.T @ y)
        assert np.abs(basis(Xs) @ a - exact).max() < tol * np.ptp(f)
