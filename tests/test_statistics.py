"""Sufficient statistics of a weight-space fit: fitting from them is fitting on the samples."""
import numpy as np
import pytest

from lpvff.gp.basis import HilbertBasis
from lpvff.gp.estimator import KernelEstimator, WeightStatistics
from lpvff.gp.kernels import ConstantKernel, SquaredExponential


def problem(N=3000, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.2, 0.8, N)
    phi_a, phi_s, phi_c = rng.normal(size=N), rng.normal(size=N), 0.3 + rng.normal(size=N)
    w = 2.0 * phi_a + (1 + np.sin(6 * rho)) * phi_s + 0.5 * phi_c + noise * rng.normal(size=N)
    return rho, {"a": phi_a, "s": phi_s, "c": phi_c}, w


def kernels():
    return {"a": ConstantKernel(1.0), "s": SquaredExponential(0.5, 0.2, (1e-6, 1e3), (0.05, 1.0)),
            "c": ConstantKernel(0.1)}


GRID = np.linspace(0.2, 0.8, 41)


def _stats_for(est, rho, reg, w, chunk):
    bases = {b.name: b.basis for b in est.blocks}
    return WeightStatistics.from_samples(rho, reg, w, bases, chunk=chunk)


def test_statistics_are_those_of_the_stacked_least_squares_problem():
    """||w - H a||^2 = ||z - R a||^2 + r0 for any a, and the reduction does not depend on the blocks."""
    rng = np.random.default_rng(1)
    H, w = rng.normal(size=(1000, 7)), rng.normal(size=1000)
    one = WeightStatistics(7).update(H, w)
    many = WeightStatistics(7)
    for i in range(0, 1000, 97):
        many.update(H[i:i + 97], w[i:i + 97])
    halves = WeightStatistics(7).update(H[:400], w[:400]).merge(WeightStatistics(7).update(H[400:], w[400:]))
    for a in rng.normal(size=(5, 7)):
        direct = np.sum((w - H @ a) ** 2)
        for st in (one, many, halves):
            assert np.sum((st.z - st.R @ a) ** 2) + st.r0 == pytest.approx(direct, rel=1e-12)
    assert many.n == halves.n == 1000
    # R is determined up to the signs of its rows: R^T R = H^T H
    np.testing.assert_allclose(many.R.T @ many.R, H.T @ H, rtol=1e-12, atol=1e-10)
    # the residual of least squares on all columns is r0
    resid = w - H @ np.linalg.lstsq(H, w, rcond=None)[0]
    assert many.r0 == pytest.approx(resid @ resid, rel=1e-10)


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_reduction_on_threads_is_bit_identical_to_adding_the_blocks_one_by_one(threads):
    """from_samples computes the blocks' QR factors on threads and combines them in block order:
    the statistics equal, bit for bit, those of [H | w] built here and added block by block."""
    rho, reg, w = problem(N=10_000)
    basis = HilbertBasis(0.5, 0.45, 40)
    H = np.column_stack([reg["a"], basis(rho) * reg["s"][:, None], reg["c"]])
    by_hand = WeightStatistics(H.shape[1])
    for i in range(0, w.size, 512):
        by_hand.update(H[i:i + 512], w[i:i + 512])
    st = WeightStatistics.from_samples(rho, reg, w, {"a": None, "s": basis, "c": None}, chunk=512,
                                       threads=threads)
    assert np.array_equal(st._Ra, by_hand._Ra)
    assert st.n == w.size
    assert st.sum_squares["w"] == pytest.approx(w @ w, rel=1e-13)
    assert st.rho_range == (rho.min(), rho.max())


@pytest.mark.parametrize("optimize", [False, True])
def test_fit_from_statistics_equals_fit_on_samples(optimize):
    rho, reg, w = problem()
    on_samples = KernelEstimator(kernels(), noise_variance=1e-2, solver="scalable", optimize=optimize,
                                 n_restarts=0).fit(rho, reg, w)
    # the statistics of the raw features, in blocks of another size than the estimator's
    st = _stats_for(on_samples, rho, reg, w, chunk=777)
    start = kernels() if optimize else dict(on_samples.kernels_)
    from_stats = KernelEstimator(start, noise_variance=1e-2 if optimize else on_samples.noise_variance_,
                                 solver="scalable", optimize=optimize, n_restarts=0).fit_statistics(st)
    # the same likelihood surface and gradient everywhere (not only at the optimum) ...
    rng = np.random.default_rng(2)
    bounds = on_samples._bounds()
    for th in rng.uniform(bounds[:, 0], bounds[:, 1], size=(5, bounds.shape[0])):
        l1, g1 = on_samples.log_marginal_likelihood(th, eval_gradient=True)
        l2, g2 = from_stats.log_marginal_likelihood(th, eval_gradient=True)
        assert l2 == pytest.approx(l1, rel=1e-10, abs=1e-8)
        np.testing.assert_allclose(g2, g1, rtol=1e-7, atol=1e-7 * np.max(np.abs(g1)))
    # ... hence the same posterior; tuned, the two L-BFGS runs stop within its tolerance of each
    # other (the samples' fit may also have refitted its basis on the way)
    tol = 1e-9 if not optimize else 2e-3
    assert from_stats.log_marginal_likelihood_value_ == pytest.approx(on_samples.log_marginal_likelihood_value_,
                                                                       rel=1e-12 if not optimize else 1e-6)
    for name in ("a", "s", "c"):
        m1, s1 = on_samples.predict(name, GRID, return_std=True)
        m2, s2 = from_stats.predict(name, GRID, return_std=True)
        np.testing.assert_allclose(m2, m1, rtol=tol, atol=tol * np.max(np.abs(m1)))
        np.testing.assert_allclose(s2, s1, rtol=tol * 10, atol=tol * 10 * np.max(s1))
    np.testing.assert_allclose(from_stats.predict("s", GRID, derivative=1), on_samples.predict("s", GRID, derivative=1),
                               rtol=tol, atol=tol * 10)
    h1, h2 = on_samples.hyperparameters(), from_stats.hyperparameters()
    for k in h1:
        assert h2[k] == pytest.approx(h1[k], rel=1e-9 if not optimize else 5e-2), k
    # and the fit actually explains the data: theta_a is close to its true value 2
    assert abs(from_stats.predict("a", GRID[:1])[0] - 2.0) < 0.01
    with pytest.raises(ValueError, match="holds no samples"):
        from_stats.predict_data()


def test_statistics_of_a_column_subset_equal_a_direct_fit_of_that_subset():
    """Drop the constant term c: QR of [R[:, S] | z] plus r0 is the reduction of the smaller model."""
    rho, reg, w = problem()
    ks = kernels()
    full = KernelEstimator(ks, noise_variance=1e-2, solver="scalable", optimize=False).fit(rho, reg, w)
    st = _stats_for(full, rho, reg, w, chunk=1000)
    keep = [(n, b, sl) for n, b, sl in st.layout if n != "c"]
    cols = np.concatenate([np.arange(st.P)[sl] for _, _, sl in keep])
    layout, P = [], 0
    for n, b, sl in keep:
        m = sl.stop - sl.start
        layout.append((n, b, slice(P, P + m)))
        P += m
    sub = st.subset(cols, layout)
    ks2 = {k: v for k, v in ks.items() if k != "c"}
    reg2 = {k: v for k, v in reg.items() if k != "c"}
    direct = KernelEstimator(ks2, noise_variance=1e-2, solver="scalable", optimize=False).fit(rho, reg2, w)
    assert direct._block("s").basis == full._block("s").basis      # same basis, so the same model
    via = KernelEstimator(ks2, noise_variance=1e-2, solver="scalable", optimize=False).fit_statistics(sub)
    assert via.log_marginal_likelihood_value_ == pytest.approx(direct.log_marginal_likelihood_value_, rel=1e-12)
    np.testing.assert_allclose(via.predict("s", GRID), direct.predict("s", GRID), rtol=1e-9, atol=1e-12)
    # the smaller model fits worse: its r0 is larger by the part of w only c explains
    assert sub.r0 > st.r0
    # the tuned fits agree as well
    d2 = KernelEstimator(ks2, noise_variance=1e-2, solver="scalable", n_restarts=0).fit(rho, reg2, w)
    if d2._block("s").basis == direct._block("s").basis:
        v2 = KernelEstimator(ks2, noise_variance=1e-2, solver="scalable", n_restarts=0).fit_statistics(sub)
        assert v2.log_marginal_likelihood_value_ == pytest.approx(d2.log_marginal_likelihood_value_, rel=1e-9)


def test_statistics_from_memory_mapped_columns(tmp_path):
    rho, reg, w = problem(N=5000)
    for name, x in {"rho": rho, "w": w, **reg}.items():
        np.save(tmp_path / f"{name}.npy", x)
    mm = {name: np.load(tmp_path / f"{name}.npy", mmap_mode="r") for name in ["rho", "w", *reg]}
    basis = HilbertBasis.for_data(rho, 0.2, accuracy=2.0)
    bases = {"a": None, "s": basis, "c": None}
    st_mm = WeightStatistics.from_samples(mm["rho"], {k: mm[k] for k in reg}, mm["w"], bases, chunk=512)
    st = WeightStatistics.from_samples(rho, reg, w, bases)
    # R is unique up to the signs of its rows: compare R^T R = H^T H and R^T z = H^T w
    np.testing.assert_allclose(st_mm.R.T @ st_mm.R, st.R.T @ st.R, rtol=1e-10, atol=1e-10 * np.abs(st.R).max() ** 2)
    np.testing.assert_allclose(st_mm.R.T @ st_mm.z, st.R.T @ st.z, rtol=1e-10, atol=1e-10 * np.abs(st.R.T @ st.z).max())
    assert st_mm.r0 == pytest.approx(st.r0, rel=1e-9) and st_mm.n == 5000
    assert st_mm.rho_range == (rho.min(), rho.max())


def test_fit_statistics_refuses_a_mismatched_layout():
    rho, reg, w = problem(N=500)
    st = WeightStatistics.from_samples(rho, reg, w, {"a": None, "s": None, "c": None})
    with pytest.raises(ValueError, match="constant kernel"):
        KernelEstimator(kernels(), solver="scalable").fit_statistics(st)
    with pytest.raises(ValueError, match="do not match"):
        KernelEstimator({"a": ConstantKernel()}, solver="scalable").fit_statistics(st)


def test_length_scale_groups_serve_every_grid_point_at_least_as_well_as_its_own_basis():
    """Each grid point's share of a basis: a domain at least as wide as its own rule's and a frequency
    cut-off at least as high, so the reduced-rank error is no larger than with its own basis."""
    from lpvff.gp.estimator import GRID_MAX_BASIS, _length_scale_groups

    rr = (0.2, 0.8)
    ells = np.exp(np.linspace(np.log(0.012), np.log(12.0), 13))
    groups, capped = _length_scale_groups(rr, ells, accuracy=2.0)
    assert not capped
    assert sorted(k for idx, _, _ in groups for k in idx) == list(range(13))
    assert len(groups) < 13 / 2                      # far fewer passes over the data than grid points
    for idx, basis, Ms in groups:
        assert basis.M <= GRID_MAX_BASIS and max(Ms) == basis.M
        for k, M in zip(idx, Ms):
            own = HilbertBasis.for_data(np.array(rr), ells[k], accuracy=2.0)
            assert basis.half_width >= own.half_width * (1 - 1e-12)
            assert np.pi * M / (2 * basis.half_width) >= own.frequencies[-1] * (1 - 1e-12)
    # where the rule's domain does not depend on l (short length scales) the share is the rule's basis
    idx, basis, Ms = groups[0]
    own0 = HilbertBasis.for_data(np.array(rr), ells[0], accuracy=2.0)
    assert basis.half_width == own0.half_width and Ms[0] == own0.M
    # a length scale far below the data's detail needs more than the cap: said so
    _, capped = _length_scale_groups(rr, np.array([1e-4, 1e-3]), accuracy=2.0)
    assert capped


def test_one_pass_mixture_equals_the_per_grid_point_refit():
    from lpvff.gp.estimator import integrate_length_scale

    rho, reg, w = problem(N=2000, noise=0.2)
    est = KernelEstimator(kernels(), noise_variance=1e-2, solver="scalable", n_restarts=0).fit(rho, reg, w)
    old = integrate_length_scale(est, rho, reg, w, "s", n_grid=9, one_pass=False)
    new = integrate_length_scale(est, rho, reg, w, "s", n_grid=9)
    assert len(new.bases) < 9
    # the same evidence at every grid point (the bases differ only where the shared one is richer)
    np.testing.assert_allclose(new.log_marginal_likelihoods, old.log_marginal_likelihoods, rtol=0, atol=0.05)
    np.testing.assert_allclose(new.weights, old.weights, atol=0.01)
    m_old, s_old = old.predict("s", GRID, return_std=True)
    m_new, s_new = new.predict("s", GRID, return_std=True)
    np.testing.assert_allclose(m_new, m_old, atol=1e-3 * np.max(np.abs(m_old)))
    np.testing.assert_allclose(s_new, s_old, rtol=1e-2)
    # the components hold their samples: the smoother applied to the data is the posterior mean
    np.testing.assert_allclose(new.predict_for(w, "s", GRID), m_new, rtol=1e-6, atol=1e-9)
