"""The kernel estimator: marginal likelihood gradients, solver agreement, noise-free data."""
import numpy as np
import pytest

from lpvff.errors import SolverError
from lpvff.gp.estimator import EXACT_MAX_N, HilbertBasis, KernelEstimator
from lpvff.gp.kernels import ConstantKernel, SquaredExponential


def problem(N=250, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    rho = np.sort(rng.uniform(0.2, 0.8, N))
    phi_a, phi_s = rng.normal(size=N), rng.normal(size=N)
    f = 1 + np.sin(6 * rho)
    w = 2.0 * phi_a + f * phi_s + noise * rng.normal(size=N)
    return rho, {"a": phi_a, "s": phi_s}, w, f


def kernels():
    return {"a": ConstantKernel(1.0), "s": SquaredExponential(0.5, 0.2)}


@pytest.mark.parametrize("solver", ["exact", "scalable"])
def test_lml_gradient_matches_finite_differences(solver):
    rho, reg, w, _ = problem()
    est = KernelEstimator(kernels(), noise_variance=1e-2, solver=solver, optimize=False).fit(rho, reg, w)
    th = est._theta()
    _, g = est.log_marginal_likelihood(th, eval_gradient=True)
    for j in range(th.size):
        e = np.zeros_like(th)
        e[j] = 1e-5
        num = (est.log_marginal_likelihood(th + e) - est.log_marginal_likelihood(th - e)) / 2e-5
        assert abs(g[j] - num) < 1e-5 * max(1, abs(num))


def test_solvers_agree_with_the_same_hyperparameters():
    rho, reg, w, _ = problem()
    grid = np.linspace(0.2, 0.8, 41)
    out = {}
    for solver in ("exact", "scalable"):
        est = KernelEstimator(kernels(), noise_variance=1e-2, solver=solver, optimize=False,
                              accuracy=3.0).fit(rho, reg, w)
        out[solver] = (est.predict("s", grid), est.log_marginal_likelihood_value_, est.predict("a", grid[:1]))
    ex, sc = out["exact"], out["scalable"]
    assert np.max(np.abs(ex[0] - sc[0])) < 1e-3 * np.max(np.abs(ex[0]))
    assert abs(ex[1] - sc[1]) < 1e-2 * abs(ex[1])
    assert abs(ex[2][0] - sc[2][0]) < 1e-4


def test_scalable_error_shrinks_with_more_basis_functions():
    rho, reg, w, _ = problem()
    grid = np.linspace(0.2, 0.8, 41)
    exact = KernelEstimator(kernels(), noise_variance=1e-2, optimize=False).fit(rho, reg, w).predict("s", grid)
    errs = []
    for acc in (0.5, 1.0, 2.0, 4.0):
        est = KernelEstimator(kernels(), noise_variance=1e-2, solver="scalable", optimize=False,
                              accuracy=acc).fit(rho, reg, w)
        errs.append(np.max(np.abs(est.predict("s", grid) - exact)))
    assert errs[-1] < errs[0]
    assert errs[-1] < 1e-3 * np.max(np.abs(exact))


def test_optimised_estimate_recovers_the_function_with_honest_band():
    rho, reg, w, f = problem(N=400)
    est = KernelEstimator(kernels(), noise_variance=1e-2, solver="scalable").fit(rho, reg, w)
    grid = np.linspace(0.25, 0.75, 21)
    m, sd = est.predict("s", grid, return_std=True)
    truth = 1 + np.sin(6 * grid)
    assert np.max(np.abs(m - truth)) < 0.1
    assert np.mean(np.abs(m - truth) < 2.5 * sd) > 0.8
    assert abs(est.predict("a", [0.5])[0] - 2.0) < 0.02


@pytest.mark.parametrize("solver", ["exact", "scalable"])
def test_noise_free_data_are_stable_and_exact(solver):
    """No noise at all: the Gram matrix is singular up to the noise floor; no crash, no loss."""
    rng = np.random.default_rng(1)
    N = 300
    rho = np.sort(rng.uniform(0.2, 0.8, N))
    phi_a, phi_s = rng.normal(size=N), rng.normal(size=N)
    theta_s = 1e-3 * rho * (1 - rho)          # a quadratic, tiny against the constant term
    w = 1.5 * phi_a + theta_s * phi_s
    est = KernelEstimator({"a": ConstantKernel(1.0), "s": SquaredExponential(1e-6, 0.3, (1e-16, 1e4), (0.01, 20))},
                          noise_variance=1e-6, solver=solver).fit(rho, {"a": phi_a, "s": phi_s}, w)
    grid = np.linspace(0.2, 0.8, 31)
    truth = 1e-3 * grid * (1 - grid)
    assert abs(est.predict("a", [0.5])[0] - 1.5) < 1e-7
    assert np.max(np.abs(est.predict("s", grid) - truth)) < 1e-2 * truth.max()


def test_hilbert_basis_is_orthonormal_with_laplacian_eigenvalues():
    b = HilbertBasis(center=0.5, half_width=0.6, M=12)
    x = np.linspace(-0.1, 1.1, 20001)
    F = b(x)
    G = (F.T @ F) * (x[1] - x[0])
    assert np.allclose(G, np.eye(12), atol=1e-3)
    assert np.allclose(b(x[1000:1010], 2), -(b.frequencies**2) * b(x[1000:1010]))


def test_exact_solver_refuses_huge_records():
    N = EXACT_MAX_N + 1
    rho = np.linspace(0, 1, N)
    with pytest.raises(SolverError, match="scalable"):
        KernelEstimator({"s": SquaredExponential()}, solver="exact").fit(rho, {"s": np.ones(N)}, np.ones(N))


def test_unexcited_regressor_is_a_clear_error():
    rho, reg, w, _ = problem()
    reg["s"] = np.zeros_like(w)
    with pytest.raises(ValueError, match="identically zero"):
        KernelEstimator(kernels()).fit(rho, reg, w)


@pytest.mark.parametrize("solver", ["exact", "scalable"])
def test_fit_leaves_its_arguments_alone_and_stores_what_it_learned(solver):
    """scikit-learn's convention: fit never rewrites kernels or noise_variance; the tuned ones are
    kernels_ and noise_variance_; a second fit starts from the constructor again (same optimum),
    with warm_start from the last fit's."""
    rho, reg, w, _ = problem()
    ks = kernels()
    est = KernelEstimator(ks, noise_variance=1e-2, solver=solver, n_restarts=0)
    est.fit(rho, reg, w)
    assert est.kernels is ks and est.noise_variance == 1e-2
    assert np.array_equal(est.kernels["s"].theta, SquaredExponential(0.5, 0.2).theta)
    tuned = np.concatenate([k.theta for k in est.kernels_.values()])
    assert not np.allclose(tuned, np.concatenate([k.theta for k in ks.values()]))
    assert est.noise_variance_ != 1e-2
    # the tuned hyperparameters are what the posterior and hyperparameters() use
    assert est.log_marginal_likelihood_value_ == pytest.approx(est.log_marginal_likelihood(est._theta()))
    first = est.log_marginal_likelihood_value_
    est.fit(rho, reg, w)
    assert est.log_marginal_likelihood_value_ == pytest.approx(first, abs=1e-8)
    # warm start: the search starts at the last optimum, so it cannot end lower than it
    warm = KernelEstimator(kernels(), noise_variance=1e-2, solver=solver, n_restarts=0,
                           warm_start=True).fit(rho, reg, w)
    before = warm.kernels_
    warm.fit(rho, reg, w)
    assert warm.log_marginal_likelihood_value_ >= first - 1e-6
    assert warm.kernels_ is not before


@pytest.mark.parametrize("noise", [0.05, 0.0])
def test_held_out_residual_equals_the_ridge_solution_of_the_other_blocks(noise):
    """held_out_sse reduces each block once by QR and solves the other blocks' regularised least
    squares from the stacked reductions: the same as the normal equations of the explicit training
    rows (computed here, well conditioned with noise) or lstsq on them (noise-free, where the
    noise variance sits at its bound)."""
    rho, reg, w, _ = problem(N=400, noise=noise)
    est = KernelEstimator(kernels(), noise_variance=1e-2, solver="scalable").fit(rho, reg, w)
    H, wn = est._features(), est.w_
    kernels_, sn2 = est._unpack(est._theta())
    s, _ = est._prior_weights(kernels_, False)
    edges = np.linspace(0, wn.size, 6).astype(int)
    sse = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        tr = np.r_[0:a, b:wn.size]
        if noise:
            coef = np.linalg.solve(H[tr].T @ H[tr] + np.diag(sn2 / s), H[tr].T @ wn[tr])
        else:
            A = np.vstack([H[tr], np.diag(np.sqrt(sn2 / s))])
            coef = np.linalg.lstsq(A, np.r_[wn[tr], np.zeros(s.size)], rcond=None)[0]
        sse += np.sum((wn[a:b] - H[a:b] @ coef) ** 2)
    assert est.held_out_sse(5) == pytest.approx(sse * est.w_scale_**2, rel=1e-8)


def test_a_basis_that_cannot_be_improved_is_not_tuned_again(monkeypatch):
    """When the tuned length scale asks for a basis the rebuild cannot give (at its cap: the rebuilt
    basis is the one in use), fit stops after one optimisation and says so in basis_note_; the
    estimate is the one of that optimisation (the same as when the basis is judged adequate)."""
    from lpvff.gp import estimator as E

    rho, reg, w, _ = problem()
    # the length scale held: a rebuilt basis is the one in use, as at the cap
    ks = lambda: {"a": ConstantKernel(1.0), "s": SquaredExponential(0.5, 0.2, (1e-3, 1e3), (0.2, 0.2))}
    ref = KernelEstimator(ks(), noise_variance=1e-2, solver="scalable", n_restarts=0).fit(rho, reg, w)
    monkeypatch.setattr(E, "_basis_suits", lambda *a: False)       # never adequate
    calls = []
    real = KernelEstimator._optimize
    monkeypatch.setattr(KernelEstimator, "_optimize", lambda self, *a, **kw: calls.append(1) or real(self, *a, **kw))
    est = KernelEstimator(ks(), noise_variance=1e-2, solver="scalable", n_restarts=0).fit(rho, reg, w)
    assert len(calls) == 1 and "cap" in est.basis_note_
    grid = np.linspace(0.25, 0.75, 11)
    np.testing.assert_allclose(est.predict("s", grid), ref.predict("s", grid), rtol=1e-12)


def test_same_basis_compares_arrays_and_parts():
    from lpvff.gp.basis import SumBasis, TensorHilbertBasis
    from lpvff.gp.estimator import _same_basis

    a = HilbertBasis(0.5, 0.45, 20)
    assert _same_basis(a, HilbertBasis(0.5, 0.45, 20)) and not _same_basis(a, HilbertBasis(0.5, 0.45, 21))
    t = TensorHilbertBasis((0.0, 0.0), (1.0, 1.0), np.array([[1, 1], [1, 2]]))
    t2 = TensorHilbertBasis((0.0, 0.0), (1.0, 1.0), np.array([[1, 1], [2, 1]]))
    assert _same_basis(SumBasis((t,)), SumBasis((t,))) and not _same_basis(SumBasis((t,)), SumBasis((t2,)))


def test_linear_smoother_gives_the_posterior_mean():
    """a = A H^T w (normalised) is the weight posterior's mean (computed by the estimator from the QR
    statistics, not from H); a function-space fit has no such smoother."""
    rho, reg, w, _ = problem()
    est = KernelEstimator(kernels(), noise_variance=1e-2, solver="scalable", optimize=False,
                          accuracy=3.0).fit(rho, reg, w)
    H, A = est.linear_smoother()
    a = A @ H.T @ (w / est.w_scale_)
    np.testing.assert_allclose(a, est.weight_mean_, rtol=1e-8, atol=1e-10 * np.abs(est.weight_mean_).max())
    exact = KernelEstimator(kernels(), noise_variance=1e-2, solver="exact", optimize=False).fit(rho, reg, w)
    with pytest.raises(ValueError, match="weight space"):
        exact.linear_smoother()
