"""The trig kernel (a finite Fourier basis in rho) and sums of kernels, against independent computations.

Every reference below is written out with numpy from the definitions (the features as products of
1, cos(k rho_j), sin(k rho_j); Bayesian linear regression; the dense Gaussian density), not through
the package's estimator.
"""
import json

import numpy as np
import pytest
from scipy import linalg

from lpvff.gp import functions
from lpvff.identification import identify as idm
from lpvff.gp.basis import TrigBasis
from lpvff.errors import LpvffError
from lpvff.gp.estimator import KernelEstimator
from lpvff.gp.kernels import ConstantKernel, SquaredExponential, SumKernel, TrigKernel
from lpvff.model.spec import FeedforwardModel, ModelSpec, Term


def features(rho, K):
    """The (2K+1)^d products, first dimension slowest, factor order 1, cos x, sin x, cos 2x, ..."""
    rho = np.atleast_2d(np.asarray(rho, float).T).T
    one = [np.column_stack([np.ones(len(x))] + [f(k * x) for k in range(1, K + 1) for f in (np.cos, np.sin)])
           for x in rho.T]
    out = one[0]
    for f in one[1:]:
        out = (out[:, :, None] * f[:, None, :]).reshape(len(rho), -1)
    return out


def product_variances(K, d, sigma2, ratios):
    """sigma^2 prod_j v_{j, k_j} for every feature (k_j the order of its factor in dimension j)."""
    orders = [0] + [k for k in range(1, K + 1) for _ in range(2)]
    s = np.array([1.0])
    for j in range(d):
        f = np.array([1.0 if k == 0 else ratios[j][k - 1] for k in orders])
        s = (s[:, None] * f[None, :]).ravel()
    return sigma2 * s


def data(d=2, N=300, seed=0, noise=0.05):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(-2.5, 2.5, (N, d)) if d > 1 else rng.uniform(-2.5, 2.5, N)
    R = rho.reshape(N, -1)
    phi = rng.normal(size=N) * 3.0
    theta = 2 + np.cos(R[:, 0]) - 0.5 * np.sin(2 * R[:, 0]) + (0.7 * np.sin(R[:, 0] + R[:, 1]) if d > 1 else 0)
    return rho, phi, theta * phi + noise * rng.normal(size=N)


# ------------------------------------------------------------------------------- kernel and basis
@pytest.mark.parametrize("d,K", [(1, 3), (2, 2)])
def test_trig_kernel_is_the_closed_form_and_the_features(d, K):
    rng = np.random.default_rng(1)
    X, Y = rng.uniform(-3, 3, (7, d)), rng.uniform(-3, 3, (5, d))
    ratios = rng.uniform(0.1, 2, (d, K))
    k = TrigKernel(K, d, 0.7, ratios)
    closed = 0.7 * np.prod([1 + sum(ratios[j, q - 1] * np.cos(q * (X[:, j, None] - Y[None, :, j]))
                                    for q in range(1, K + 1)) for j in range(d)], axis=0)
    np.testing.assert_allclose(k(X, Y), closed, rtol=1e-12, atol=1e-12)
    s = product_variances(K, d, 0.7, ratios)
    np.testing.assert_allclose(k.feature_variances(TrigBasis(K, d)), s, rtol=1e-13)
    np.testing.assert_allclose(TrigBasis(K, d)(X if d > 1 else X[:, 0]), features(X, K), atol=1e-13)
    np.testing.assert_allclose((features(X, K) * s) @ features(Y, K).T, closed, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("prior", TrigKernel.PRIORS)
def test_trig_derivatives_against_finite_differences(prior):
    rng = np.random.default_rng(2)
    k = TrigKernel(2, 2, 0.8 if prior == "product" else rng.uniform(0.2, 2, 9 if prior == "orders" else 25),
                   rng.uniform(0.2, 2, (2, 2)) if prior == "product" else None, prior=prior)
    X, Y = rng.uniform(-3, 3, (4, 2)), rng.uniform(-3, 3, (3, 2))
    h = 1e-5
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        a = tuple(int(j == i) for j in range(2))
        fd_x = (k(X + e, Y) - k(X - e, Y)) / (2 * h)
        np.testing.assert_allclose(k(X, Y, dx=a), fd_x, rtol=1e-7, atol=1e-7)
        fd_y = (k(X, Y + e, dx=a) - k(X, Y - e, dx=a)) / (2 * h)
        np.testing.assert_allclose(k(X, Y, dx=a, dy=a), fd_y, rtol=1e-6, atol=1e-6)
        B = TrigBasis(2, 2)
        np.testing.assert_allclose(B(X, (2 * a[0], 2 * a[1])), (B(X + e, a) - B(X - e, a)) / (2 * h),
                                   rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(k.diag(X, (1, 0)), np.diag(k(X, X, dx=(1, 0), dy=(1, 0))), rtol=1e-12)
    # gradient in the log hyperparameters
    _, G = k(X, Y, eval_gradient=True)
    for i in range(len(k.theta)):
        t = k.theta.copy()
        t[i] += 1e-6
        t2 = k.theta.copy()
        t2[i] -= 1e-6
        fd = (k.clone_with_theta(t)(X, Y) - k.clone_with_theta(t2)(X, Y)) / 2e-6
        np.testing.assert_allclose(G[:, :, i], fd, rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------------- posterior = Bayesian linear regression
@pytest.mark.parametrize("solver", ["scalable", "exact"])
def test_trig_posterior_is_bayesian_linear_regression(solver):
    rho, phi, w = data(d=2)
    K, ratios, sigma2, sn2 = 2, np.array([[0.5, 0.2], [0.8, 0.1]]), 0.3, 1e-3
    est = KernelEstimator({"a": TrigKernel(K, 2, sigma2, ratios), "c": ConstantKernel(0.5)},
                          noise_variance=sn2, solver=solver, optimize=False)
    est.fit(rho, {"a": phi, "c": np.ones_like(phi)}, w)
    # the estimator's prior is in normalised units: phi / rms(phi), w / rms(w) (its documented convention)
    ws, ps = np.sqrt(np.mean(w**2)), np.sqrt(np.mean(phi**2))
    S = np.concatenate([product_variances(K, 2, sigma2, ratios) * (ws / ps) ** 2, [0.5 * ws**2]])
    H = np.column_stack([phi[:, None] * features(rho, K), np.ones_like(phi)])
    noise = sn2 * ws**2
    # BLR: posterior covariance (S^-1 + H^T H / noise)^-1, mean cov H^T w / noise
    A = np.diag(1 / S) + H.T @ H / noise
    cov = np.linalg.inv(A)
    mean = cov @ H.T @ w / noise
    Xs = np.random.default_rng(5).uniform(-3, 3, (20, 2))
    Fs = features(Xs, K)
    m, sd = est.predict("a", Xs, return_std=True)
    M = len(S) - 1
    np.testing.assert_allclose(m, Fs @ mean[:M], rtol=1e-10, atol=1e-10 * np.abs(Fs @ mean[:M]).max())
    np.testing.assert_allclose(sd, np.sqrt(np.einsum("ij,jk,ik->i", Fs, cov[:M, :M], Fs)), rtol=1e-8)
    np.testing.assert_allclose(est.predict("c", Xs[:1])[0], mean[M], rtol=1e-10)
    # the evidence: log N(w; 0, H S H^T + noise I)
    C = (H * S) @ H.T + noise * np.eye(len(w))
    L = np.linalg.cholesky(C)
    ref = -0.5 * w @ linalg.cho_solve((L, True), w) - np.sum(np.log(np.diag(L))) - 0.5 * len(w) * np.log(2 * np.pi)
    np.testing.assert_allclose(est.log_marginal_likelihood_physical(), ref, rtol=1e-10)
    # derivatives of the fitted function (model files carry it) against finite differences
    f = est.parameter_function("a")
    v, g, Hs = f.jet(Xs)
    h = 1e-5
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        np.testing.assert_allclose(g[:, i], (f(Xs + e, (0, 0)) - f(Xs - e, (0, 0))) / (2 * h), rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(Hs[:, i], (f.jet(Xs + e)[1] - f.jet(Xs - e)[1]) / (2 * h), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(g[:, 0], est.predict("a", Xs, (1, 0)), rtol=1e-12, atol=1e-12)


def test_trig_evidence_gradient_and_tuning():
    rho, phi, w = data(d=2, N=200)
    for prior in TrigKernel.PRIORS:
        k = TrigKernel(2, 2, 0.1, 0.3 if prior == "product" else None, prior=prior)
        est = KernelEstimator({"a": k}, solver="scalable", optimize=False).fit(rho, {"a": phi}, w)
        th = est._theta()
        _, g = est.log_marginal_likelihood(th, eval_gradient=True)
        for i in range(th.size):
            e = np.zeros_like(th)
            e[i] = 1e-5
            fd = (est.log_marginal_likelihood(th + e) - est.log_marginal_likelihood(th - e)) / 2e-5
            assert abs(g[i] - fd) <= 1e-5 * max(1.0, abs(fd)), (prior, i, g[i], fd)
    # tuned: the evidence rises from the start, and the truth (orders 0..2 in rho_1, (1, 1)) is recovered
    est = KernelEstimator({"a": TrigKernel(2, 2, 0.1, 0.3)}, solver="scalable").fit(rho, {"a": phi}, w)
    start = KernelEstimator({"a": TrigKernel(2, 2, 0.1, 0.3)}, solver="scalable", optimize=False).fit(
        rho, {"a": phi}, w)
    assert est.log_marginal_likelihood_value_ > start.log_marginal_likelihood_value_
    Xs = np.random.default_rng(3).uniform(-2.5, 2.5, (50, 2))
    truth = 2 + np.cos(Xs[:, 0]) - 0.5 * np.sin(2 * Xs[:, 0]) + 0.7 * np.sin(Xs[:, 0] + Xs[:, 1])
    assert np.max(np.abs(est.predict("a", Xs) - truth)) < 0.02


# ------------------------------------------------------------------------------------- sums
def se_matrix(X, Y, var, ells):
    d2 = sum(((X[:, j, None] - Y[None, :, j]) / ells[j]) ** 2 for j in range(X.shape[1]))
    return var * np.exp(-0.5 * d2)


def dense_lml(w, C):
    L = np.linalg.cholesky(C)
    return -0.5 * w @ linalg.cho_solve((L, True), w) - np.sum(np.log(np.diag(L))) - 0.5 * len(w) * np.log(2 * np.pi)


def test_sum_kernel_evidence_is_the_dense_gaussian():
    rho, phi, w = data(d=2, N=250, seed=4)
    ws, ps = np.sqrt(np.mean(w**2)), np.sqrt(np.mean(phi**2))
    ratios, sn2 = np.array([[0.4, 0.1], [0.6, 0.05]]), 2e-3
    for parts, solver in (((TrigKernel(2, 2, 0.3, ratios), SquaredExponential(0.05, [0.7, 1.1])), "exact"),
                          ((ConstantKernel(0.8), TrigKernel(2, 2, 0.3, ratios)), "scalable")):
        est = KernelEstimator({"a": SumKernel(parts)}, noise_variance=sn2, solver=solver, optimize=False)
        est.fit(rho, {"a": phi}, w)
        Ks = []
        for p in parts:
            if isinstance(p, TrigKernel):
                F = features(rho, 2)
                Ks.append((F * product_variances(2, 2, 0.3, ratios)) @ F.T)
            elif isinstance(p, SquaredExponential):
                Ks.append(se_matrix(rho, rho, 0.05, [0.7, 1.1]))
            else:
                Ks.append(np.full((len(w), len(w)), 0.8))
        D = phi[:, None] * phi[None, :] * (ws / ps) ** 2
        C = D * sum(Ks) + sn2 * ws**2 * np.eye(len(w))
        np.testing.assert_allclose(est.log_marginal_likelihood_physical(), dense_lml(w, C), rtol=1e-9)
        # the parts' posterior means: K_p(*, X) D_phi C^-1 w; they add up to the whole
        Xs = np.random.default_rng(6).uniform(-2, 2, (10, 2))
        alpha = np.linalg.solve(C, w)
        total = 0
        for i, p in enumerate(parts):
            if isinstance(p, TrigKernel):
                Kp = (features(Xs, 2) * product_variances(2, 2, 0.3, ratios)) @ features(rho, 2).T
            elif isinstance(p, SquaredExponential):
                Kp = se_matrix(Xs, rho, 0.05, [0.7, 1.1])
            else:
                Kp = np.full((len(Xs), len(w)), 0.8)
            ref = (Kp * (ws / ps) ** 2) @ (phi * alpha)
            got = est.predict("a", Xs, part=i)
            np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-7 * np.abs(ref).max())
            total = total + got
        np.testing.assert_allclose(total, est.predict("a", Xs), rtol=1e-10, atol=1e-10)


def test_sum_kernel_gradient_and_theta_sum_parts():
    rho, phi, w = data(d=2, N=300, seed=7)
    spec = ModelSpec((Term("a", "position", ("trig", "se")),))
    ks = idm.default_kernels(rho, spec)
    assert isinstance(ks["a"], SumKernel) and [type(p) for p in ks["a"].parts] == [TrigKernel, SquaredExponential]
    ks = {"a": SumKernel([ks["a"].parts[0], SquaredExponential(1e-3, [1.0, 1.0], (1e-8, 1e2), (0.7, 10.0))])}
    start = KernelEstimator(ks, solver="scalable", optimize=False, accuracy=1.0).fit(rho, {"a": phi}, w)
    th = start._theta()
    _, g = start.log_marginal_likelihood(th, eval_gradient=True)
    for i in range(th.size):
        e = np.zeros_like(th)
        e[i] = 1e-5
        fd = (start.log_marginal_likelihood(th + e) - start.log_marginal_likelihood(th - e)) / 2e-5
        assert abs(g[i] - fd) <= 1e-5 * max(1.0, abs(fd)), (i, g[i], fd)
    est = KernelEstimator(ks, solver="scalable", n_restarts=0, accuracy=1.0).fit(rho, {"a": phi}, w)
    assert est.log_marginal_likelihood_value_ > start.log_marginal_likelihood_value_
    ident = idm.Identification(spec, est, None, None, None, rho, w, {"a": phi})
    Xs = np.random.default_rng(8).uniform(-2, 2, (12, 2))
    m_t, s_t = ident.theta_sum([("a", "trig")], Xs, return_std=True)
    np.testing.assert_allclose((m_t, s_t), est.predict("a", Xs, return_std=True, part="trig"), rtol=1e-12)
    m_s = ident.theta_sum([("a", "se")], Xs)
    np.testing.assert_allclose(m_t + m_s, ident.theta_sum(["a"], Xs), rtol=1e-12, atol=1e-12)
    with pytest.raises(LpvffError, match="no part 'poly'"):
        ident.theta_sum([("a", "poly")], Xs)


# ------------------------------------------------------------------------ specs, model files, errors
def test_model_file_round_trip_of_trig_and_sum(tmp_path):
    rho, phi, w = data(d=1, N=200, seed=9)
    for kernel in ("trig", ["constant", "trig"], ["trig", "se"]):
        spec = ModelSpec.from_dict({"terms": [{"name": "a", "regressor": "position", "kernel": kernel,
                                               **({"order": 3} if "trig" in kernel else {})}]})
        est = KernelEstimator(idm.default_kernels(rho, spec), solver="scalable").fit(rho, {"a": phi}, w)
        fm = FeedforwardModel(spec, {"a": est.parameter_function("a")}, (float(rho.min()), float(rho.max())))
        path = tmp_path / "m.json"
        path.write_text(json.dumps(fm.to_dict()))
        back = FeedforwardModel.from_dict(json.loads(path.read_text()))
        assert back.spec.term("a").kernel == spec.term("a").kernel and back.spec.term("a").trig_order == 3
        x = np.linspace(-4, 4, 33)          # also outside the data: the trig part is periodic, not windowed
        for dd in range(3):
            np.testing.assert_array_equal(back.theta("a", x, dd), fm.theta("a", x, dd))
            np.testing.assert_allclose(back.theta("a", x, dd), est.predict("a", x, dd), rtol=1e-12, atol=1e-12)
    # the exact solver's representer with a sum kernel (trig + se) writes and reads its kernel
    est = KernelEstimator({"a": SumKernel([TrigKernel(2, 1, 0.2, 0.5), SquaredExponential(0.01, 1.0)])},
                          solver="exact", optimize=False).fit(rho, {"a": phi}, w)
    f = est.parameter_function("a")
    g = functions.from_dict(json.loads(json.dumps(f.to_dict())))
    np.testing.assert_allclose(g(np.linspace(-3, 3, 9), 2), f(np.linspace(-3, 3, 9), 2), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("term, message", [
    ({"kernel": ["trig", "matern"]}, "unknown kernel 'matern' in the sum"),
    ({"kernel": []}, "an empty kernel list"),
    ({"kernel": "trigo"}, "unknown kernel 'trigo'"),
    ({"kernel": ["trig", 3]}, "a list of kernel names"),
    ({"kernel": "trig", "order": 0}, "order must be an integer from 1 to 12"),
    ({"kernel": "trig", "order": 2.5}, "order must be an integer from 1 to 12"),
    ({"kernel": "trig", "order": "2"}, "order: expected an integer"),
    ({"kernel": "se", "order": 2}, "'order' belongs to the trig kernel"),
    ({"kernel": ["trig", "polynomial"]}, "unknown kernel 'polynomial' in the sum"),
    ({"kernel": "trig", "trig_prior": "ard"}, "trig_prior must be one of product, orders, features"),
])
def test_spec_errors_are_one_line(term, message):
    with pytest.raises(LpvffError, match=message) as exc:
        ModelSpec.from_dict({"terms": [{"name": "a", "regressor": "position", **term}]})
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("basis, message", [
    ({"type": "trig", "order": 40, "dim": 2}, "larger than a model file may hold"),
    ({"type": "trig", "order": 2}, "missing key 'dim'"),
    ({"type": "sum", "parts": []}, "expected a list of 1 to 8 parts"),
    ({"type": "sum", "parts": [{"type": "trig", "order": 1, "dim": 1}, {"type": "constant", "dim": 2}]},
     "different numbers of scheduling variables"),
])
def test_model_file_errors_are_one_line(basis, message):
    with pytest.raises(LpvffError, match=message):
        functions.from_dict({"kind": "basis", "basis": basis, "weights": [0.0]})


def test_trig_sizes_are_refused_with_one_line():
    with pytest.raises(ValueError, match="more than 4096"):
        TrigKernel(5, 4)
    with pytest.raises(ValueError, match="order must be an integer"):
        TrigKernel(0, 1)
