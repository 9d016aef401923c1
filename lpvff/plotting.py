"""Figures and small computations behind the book's chapters 3 (estimator) and 4 (benchmark).

Every ``plot_*`` function returns a :class:`matplotlib.figure.Figure` built from
data passed in (nothing is simulated here); the helpers without ``plot_`` compute
what the figures show:

* :func:`eq16_fit` evaluates the paper's eq. (16) literally, with an explicit
  ``3N x 3N`` block-diagonal kernel matrix, for the demonstration of the
  "identity kernel" versus the constant (all-ones) kernel;
* :func:`lml_surface` evaluates the log marginal likelihood on a grid of two
  hyperparameters, the others fixed;
* :func:`gp_crosscheck` fits one term with an all-ones regressor (plain GP
  regression) with :class:`~lpvff.estimator.KernelEstimator` and with
  scikit-learn's ``GaussianProcessRegressor``;
* :func:`udyn_surface`, :func:`snap_contributions` and :func:`rms_table_markdown`
  for the Section 5 figures and table.
"""
from __future__ import annotations

import numpy as np
from scipy import linalg, optimize

from .errors import LpvffError
from .estimator import KernelEstimator
from .functions import ParameterFunction
from .identification import Identification, excitation
from .kernels import SquaredExponential
from .model import FeedforwardModel, ModelSpec, SampledFeedforward, Term

LABELS = {"lti": "LTI", "static_lpv": "static LPV", "dynamic_lpv": "dynamic LPV (developed)"}
STYLES = {"lti": dict(ls="--", color="C0"), "static_lpv": dict(ls=":", color="C1"),
          "dynamic_lpv": dict(ls="-", color="C2")}


def _plt():
    import matplotlib.pyplot as plt
    return plt


# ----------------------------------------------------------------- chapter 3: eq. (16)
def _normalised(regressors: dict, w):
    w = np.asarray(w, dtype=float)
    ws = float(np.sqrt(np.mean(w**2)))
    phis, scales = {}, {}
    for name, phi in regressors.items():
        phi = np.asarray(phi, dtype=float)
        scales[name] = float(np.sqrt(np.mean(phi**2)))
        phis[name] = phi / scales[name]
    return w / ws, ws, phis, scales


def eq16_fit(rho, regressors: dict, w, kernel_matrices: dict, gamma: float) -> dict:
    """Paper eq. (16) with an explicit kernel matrix, in normalised units.

    ``kernel_matrices[name]`` is the ``N x N`` block ``K_ii`` for that term (normalised
    units: the prior of ``theta_i rms(phi_i) / rms(w)``); the kernel is block diagonal.
    Returns the per-sample estimates ``theta[name]`` (physical units), the fitted ``w``,
    the residual RMS relative to ``rms(w)`` and the log marginal likelihood of the
    normalised data, ``log N(w; 0, Phi K Phi^T + gamma I)``.
    """
    wn, ws, phis, scales = _normalised(regressors, w)
    N = wn.size
    if set(kernel_matrices) != set(phis):
        raise LpvffError("kernel_matrices and regressors must name the same terms")
    G = gamma * np.eye(N)
    for name, K in kernel_matrices.items():
        D = phis[name]
        G += D[:, None] * K * D[None, :]
    L = linalg.cholesky(G, lower=True)
    alpha = linalg.cho_solve((L, True), wn)
    # Theta = K Phi^T alpha, block by block
    theta = {name: (K @ (phis[name] * alpha)) * ws / scales[name] for name, K in kernel_matrices.items()}
    fit = sum(phis[n] * (kernel_matrices[n] @ (phis[n] * alpha)) for n in phis)
    lml = -0.5 * wn @ alpha - np.sum(np.log(np.diag(L))) - 0.5 * N * np.log(2 * np.pi)
    return {"theta": theta, "w_fit": fit * ws, "residual_rms": float(np.sqrt(np.mean((wn - fit) ** 2))),
            "lml": float(lml)}


def kernel_choice_demo(model, step: int = 5) -> dict:
    """Identity versus constant (all-ones) kernels for theta_velocity and theta_acceleration.

    ``model`` is an :class:`~lpvff.identification.IdentifiedFeedforward`; its record is
    subsampled by ``step`` (eq. 16 is evaluated with dense N x N blocks).  The snap
    kernel is the fitted squared exponential in both cases.  The constant case uses the
    fitted variances and noise; the identity case has its two variances and the noise
    re-tuned by maximising its own marginal likelihood, so it gets its best chance.
    """
    est = model.estimator
    idx = np.arange(0, est.N_, step)
    rho = est.rho_[idx]
    reg = {n: np.asarray(model.regressors[n])[idx] for n in ("velocity", "acceleration", "snap")}
    w = np.asarray(model.w)[idx]
    k = est.kernels
    Ksnap = k["snap"](rho)
    ones = np.ones((rho.size, rho.size))
    eye = np.eye(rho.size)
    gamma = est.noise_variance
    const = eq16_fit(rho, reg, w, {"velocity": k["velocity"].variance * ones,
                                   "acceleration": k["acceleration"].variance * ones, "snap": Ksnap}, gamma)

    def ident(p):
        s1, s2, g = np.exp(p)
        return eq16_fit(rho, reg, w, {"velocity": s1 * eye, "acceleration": s2 * eye, "snap": Ksnap}, g)

    def neg(p):
        try:
            return -ident(p)["lml"]
        except linalg.LinAlgError:
            return 1e25

    p0 = np.log([k["velocity"].variance, k["acceleration"].variance, max(gamma, 1e-8)])
    bounds = [(np.log(1e-14), np.log(1e6))] * 2 + [(np.log(1e-12), np.log(10.0))]
    best = optimize.minimize(neg, p0, method="L-BFGS-B", bounds=bounds)
    identity = ident(best.x)
    identity["variances"] = tuple(float(v) for v in np.exp(best.x))
    return {"t_index": idx, "rho": rho, "regressors": reg, "w": w, "constant": const, "identity": identity}


def plot_kernel_choice(t, demo: dict, true_value: float, name: str = "acceleration"):
    """theta_name at every sample of the record for the identity and the constant kernel."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    ax.plot(t, demo["identity"]["theta"][name], ".", ms=3, color="C3", label=r"identity kernel $\sigma^2 I$")
    ax.plot(t, demo["constant"]["theta"][name], "-", color="C0", lw=2,
            label=r"constant kernel $\sigma^2 \mathbf{1}\mathbf{1}^\top$")
    ax.axhline(true_value, color="k", ls="--", lw=1, label=f"true value {true_value:g}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(rf"estimate of $\theta_{{\mathrm{{{name}}}}}$ at each sample")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return fig


# ------------------------------------------------------- chapter 3: marginal likelihood
def lml_surface(estimator: KernelEstimator, index_x: int, index_y: int, x, y, theta0=None) -> np.ndarray:
    """``estimator.log_marginal_likelihood`` with entries ``index_x``/``index_y`` of the
    log hyperparameter vector set to every pair of ``x`` and ``y`` (others at ``theta0``).
    Returns an array of shape ``(len(y), len(x))``."""
    theta0 = estimator._theta() if theta0 is None else np.asarray(theta0, dtype=float)
    Z = np.empty((len(y), len(x)))
    for i, yv in enumerate(y):
        for j, xv in enumerate(x):
            th = theta0.copy()
            th[index_x], th[index_y] = xv, yv
            Z[i, j] = estimator.log_marginal_likelihood(th)
    return Z


def plot_lml_surface(x, y, Z, optimum, xlabel: str, ylabel: str, depth: float = 60.0):
    """Contours of ``Z - max(Z)`` (clipped at ``-depth``) with the grid maximum and the optimum marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.2, 4.4))
    rel = np.maximum(Z - np.max(Z), -depth)
    cs = ax.contourf(x, y, rel, levels=np.linspace(-depth, 0, 25), cmap="viridis")
    ax.contour(x, y, rel, levels=[-20, -5, -1], colors="w", linewidths=0.8)
    fig.colorbar(cs, ax=ax, label="log marginal likelihood - maximum on grid")
    i, j = np.unravel_index(np.argmax(Z), np.shape(Z))
    ax.plot(x[j], y[i], marker="+", color="k", ms=12, mew=2, ls="none", label="grid maximum")
    ax.plot(*optimum, marker="*", color="r", ms=14, ls="none", label="optimum (identify)")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(loc="lower left", fontsize=8)
    return fig


def plot_snap_posterior(rho, mean, std, true):
    """Posterior mean +- 2 std of theta_snap(rho) against the truth, and the relative error."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.2), sharex=True, gridspec_kw=dict(height_ratios=[2, 1]))
    a1.fill_between(rho, mean - 2 * std, mean + 2 * std, color="C0", alpha=0.3, label=r"mean $\pm 2$ std")
    a1.plot(rho, mean, color="C0", label="posterior mean")
    a1.plot(rho, true, "k--", lw=1, label=r"true $m_1 m_2 / k(\rho)$")
    a1.set_ylabel(r"$\theta_{\mathrm{snap}}(\rho)$ [kg s$^2$]")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(rho, 100 * (mean - true) / true, color="C3", label="estimate - truth")
    a2.fill_between(rho, -200 * std / np.abs(true), 200 * std / np.abs(true), color="C0", alpha=0.3,
                    label=r"$\pm 2$ std")
    a2.set_ylabel("relative [%]")
    a2.set_xlabel(r"$\rho$ [m]")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    return fig


# ------------------------------------------------------ chapter 3: GP cross-check
def gp_crosscheck(rho, y, rho_star, variance: float, length_scale: float, noise: float,
                  solver: str = "exact", accuracy: float = 1.0) -> dict:
    """One term with an all-ones regressor: KernelEstimator versus scikit-learn's GP.

    Hyperparameters are in the estimator's normalised units (``y`` scaled to unit RMS);
    scikit-learn gets the same normalised data and ``ConstantKernel * RBF + WhiteKernel``
    with ``optimizer=None``.  scikit-learn's predictive std includes the white noise,
    so its latent std is ``sqrt(std^2 - noise)``.  Returns both sets of numbers in
    physical units (``lml`` of the normalised data) and the largest relative differences.
    """
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process import kernels as sk

    rho = np.asarray(rho, dtype=float)
    y = np.asarray(y, dtype=float)
    kern = SquaredExponential(variance, length_scale, (1e-12, 1e12), (1e-4, 1e4))
    est = KernelEstimator({"f": kern}, noise_variance=noise, solver=solver, optimize=False, accuracy=accuracy)
    est.fit(rho, {"f": np.ones_like(rho)}, y)
    m, s = est.predict("f", rho_star, return_std=True)
    scale = float(np.sqrt(np.mean(y**2)))
    skk = (sk.ConstantKernel(variance, "fixed") * sk.RBF(length_scale, "fixed")
           + sk.WhiteKernel(noise, "fixed"))
    gpr = GaussianProcessRegressor(skk, alpha=0.0, optimizer=None, normalize_y=False).fit(rho[:, None], y / scale)
    ms, ss = gpr.predict(np.asarray(rho_star, dtype=float)[:, None], return_std=True)
    ss = np.sqrt(np.maximum(ss**2 - noise, 0.0))
    lml_sk = float(gpr.log_marginal_likelihood_value_)
    lml = float(est.log_marginal_likelihood())
    return {
        "mean": m, "std": s, "lml": lml,
        "sk_mean": ms * scale, "sk_std": ss * scale, "sk_lml": lml_sk,
        "mean_rel": float(np.max(np.abs(m - ms * scale)) / np.max(np.abs(ms * scale))),
        "std_rel": float(np.max(np.abs(s - ss * scale) / (ss * scale))),
        "lml_rel": abs(lml - lml_sk) / abs(lml_sk),
    }


# ------------------------------------------------------------- chapter 4: Section 5
def _rp(run):
    """Reference derivatives (5, N) and scheduling derivatives (3, N) of a run (rho = r)."""
    R = np.asarray(run.R)
    return R, R[:3]


def plot_errors(res):
    """Paper Fig. 3: |e| = |r - y| of the three feedforwards, log axis."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    for name in ("lti", "static_lpv", "dynamic_lpv"):
        run = res.runs[name]
        ax.semilogy(run.t, np.abs(run.e) + 1e-16, label=f"{LABELS[name]} (RMS {run.rms_error():.2g} m)",
                    **STYLES[name], lw=1.5 if name == "static_lpv" else 1)
    ax.set_ylim(1e-13, None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$|e| = |r - y|$ [m]")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3, which="both")
    return fig


def _snap_only(theta_snap: ParameterFunction) -> FeedforwardModel:
    return FeedforwardModel(ModelSpec((Term("snap", "acceleration", "se"),)), {"snap": theta_snap}, (0.0, 1.0))


def udyn(ff: SampledFeedforward, run) -> np.ndarray:
    """u_dyn (eq. 24) of a feedforward along the reference of ``run``: dynamic minus static force."""
    R, P = _rp(run)
    return ff.model.for_simulation("dynamic").force(R, P) - ff.model.for_simulation("static").force(R, P)


def plot_udyn(res):
    """Paper Fig. 4: u_dyn (left axis) and the total dynamic-LPV feedforward (right axis)."""
    plt = _plt()
    run = res.runs["dynamic_lpv"]
    ff = res.feedforwards["dynamic_lpv"]
    R, P = _rp(run)
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    ax.plot(run.t, udyn(ff, run), color="C2", label=r"$u_{\mathrm{dyn}}$ (left)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$u_{\mathrm{dyn}}$ [N]", color="C2")
    ax2 = ax.twinx()
    ax2.plot(run.t, ff.force(R, P), "--", color="C7", label=r"total $u_{\mathrm{ff}}$ (right)")
    ax2.set_ylabel(r"total feedforward $u_{\mathrm{ff}}$ [N]", color="C7")
    lines = ax.get_lines() + ax2.get_lines()
    ax.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    return fig


def snap_contributions(res):
    """``theta3(rho) r''''`` (static LPV) and ``d2/dt2 (theta3(rho) r'')`` (developed), identified theta3."""
    run = res.runs["dynamic_lpv"]
    R, P = _rp(run)
    snap = _snap_only(res.model.snap_function())
    return run.t, snap.for_simulation("static").force(R, P), snap.for_simulation("dynamic").force(R, P)


def plot_snap_contributions(res):
    """Paper Fig. 5."""
    plt = _plt()
    t, static, dynamic = snap_contributions(res)
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    ax.plot(t, static, "--", color="C1", label=r"static LPV: $\theta_3(\rho)\,r^{(4)}$")
    ax.plot(t, dynamic, "-", color="C2", label=r"developed: $\frac{d^2}{dt^2}(\theta_3(\rho)\,\ddot r)$")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("snap feedforward [N]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def udyn_surface(theta_snap, rho, drho, r2: float = 1.0, r3: float = 20.0, ddrho: float | None = None):
    """u_dyn (eq. 24) on a (drho, rho) grid for fixed r'' and r''' (paper Fig. 6).

    With ``rho = r`` the scheduling acceleration equals r''; ``ddrho`` defaults to ``r2``.
    Returns an array of shape ``(len(drho), len(rho))``.
    """
    RHO, DRHO = np.meshgrid(np.asarray(rho, float), np.asarray(drho, float))
    ddrho = r2 if ddrho is None else ddrho
    n = RHO.size
    R = np.zeros((5, n))
    R[0], R[1], R[2], R[3] = RHO.ravel(), DRHO.ravel(), r2, r3
    P = np.vstack([RHO.ravel(), DRHO.ravel(), np.full(n, ddrho)])
    snap = _snap_only(theta_snap)
    u = snap.for_simulation("dynamic").force(R, P) - snap.for_simulation("static").force(R, P)
    return u.reshape(RHO.shape)


def plot_udyn_surface(rho, drho, Z_true, Z_est):
    """Paper Fig. 6 as contours: true, estimated and their difference."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    lim = np.max(np.abs(Z_true))
    levels = np.linspace(-lim, lim, 21)
    for ax, Z, title in ((axes[0], Z_true, "true"), (axes[1], Z_est, "estimated")):
        cs = ax.contourf(rho, drho, Z, levels=levels, cmap="RdBu_r")
        ax.set_title(rf"{title} $u_{{\mathrm{{dyn}}}}$ [N]")
    fig.colorbar(cs, ax=axes[:2].tolist(), shrink=0.9)
    D = Z_est - Z_true
    dl = np.max(np.abs(D)) or 1.0
    cd = axes[2].contourf(rho, drho, D, levels=np.linspace(-dl, dl, 21), cmap="PuOr_r")
    axes[2].set_title("estimated - true [N]")
    fig.colorbar(cd, ax=axes[2], shrink=0.9, format="%.1e")
    for ax in axes:
        ax.set_xlabel(r"$\rho$ [m]")
    axes[0].set_ylabel(r"$\dot\rho$ [m/s]")
    return fig


def rms_table_markdown(rms: dict, paper: dict, floor: dict) -> str:
    """Markdown table: ours, the paper's, their ratio and the true-parameter floor (2 significant digits)."""
    lines = ["| feedforward | RMS error, ours [m] | paper [m] | ours / paper | true parameters [m] |",
             "|---|---|---|---|---|"]
    for name in ("lti", "static_lpv", "dynamic_lpv"):
        lines.append(f"| {LABELS[name]} | {rms[name]:.2g} | {paper[name]:.2g} | {rms[name] / paper[name]:.2g} "
                     f"| {floor[name]:.2g} |")
    return "\n".join(lines)


# ---------------------------------------------------------------- identify --plot
def identification_figure(ident: Identification):
    """theta(rho) of every rho-dependent term with its 95 % band, and where the record excites it.

    One scheduling variable: one panel per SE term (mean, band, the excitation density on a
    second axis, the weakly excited range shaded).  Several: the posterior mean as a map with the
    fitted samples drawn on it, and the band's half width as a second map.
    """
    from matplotlib.figure import Figure

    cols = [c for c in ident.spec.columns if isinstance(ident.estimator.kernels.get(c), SquaredExponential)]
    cols = cols or list(ident.spec.columns)
    if np.ndim(ident.rho) == 1:
        fig = Figure(figsize=(7, 2.8 * len(cols)))
        axes = np.atleast_1d(fig.subplots(len(cols), 1, squeeze=False)[:, 0])
        grid = ident.grid(201)
        for ax, c in zip(axes, cols):
            m, sd = ident.theta(c, grid, return_std=True)
            ax.plot(grid, m, color="C0", label=rf"$\theta_{{{c}}}(\rho)$")
            ax.fill_between(grid, m - 1.96 * sd, m + 1.96 * sd, color="C0", alpha=0.25, label="95 % band")
            ax.set_ylabel(rf"$\theta_{{{c}}}$")
            ax2 = ax.twinx()
            ax2.plot(grid, excitation(ident, c, grid), color="C1", lw=0.8, label="excitation (right)")
            ax2.set_ylim(0, 1.05)
            ax2.set_ylabel("excitation", color="C1")
            ax.legend(fontsize=8, loc="best")
        axes[-1].set_xlabel(r"$\rho$")
        fig.tight_layout()
        return fig
    d = ident.rho.shape[1]
    if d != 2:
        raise LpvffError(f"--plot draws maps for two scheduling variables, this model has {d}")
    fig = Figure(figsize=(10, 3.8 * len(cols)))
    axes = fig.subplots(len(cols), 2, squeeze=False)
    (lo1, hi1), (lo2, hi2) = ident.rho_range
    g1, g2 = np.linspace(lo1, hi1, 61), np.linspace(lo2, hi2, 61)
    G = np.stack(np.meshgrid(g1, g2, indexing="xy"), axis=-1).reshape(-1, 2)
    for row, c in zip(axes, cols):
        m, sd = ident.theta(c, G, return_std=True)
        for ax, Z, title in ((row[0], m, f"theta_{c}"), (row[1], 1.96 * sd, f"95 % half width of theta_{c}")):
            cs = ax.contourf(g1, g2, Z.reshape(61, 61), levels=20)
            fig.colorbar(cs, ax=ax)
            ax.plot(ident.rho[:, 0], ident.rho[:, 1], ",", color="k", alpha=0.4)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel(r"$\rho_1$")
            ax.set_ylabel(r"$\rho_2$")
    fig.tight_layout()
    return fig
