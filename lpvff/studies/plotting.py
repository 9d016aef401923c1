"""Plot glue for the book's chapters 3 and 4 (and ``identify --plot``): drawing only.

The chapters compute what they show in their cells; the helpers here take those arrays and do the
matplotlib boilerplate of figures whose drawing is not itself instructive.  They compute nothing
that the figure reports and never write a file:

* :func:`plot_lml_surface` draws a log-marginal-likelihood grid that the cell evaluated, with the
  grid maximum and the optimum marked (chapter 3);
* :func:`plot_udyn_surface` draws the paper's Fig. 6 from two surfaces of eq. (24) that the cell
  evaluated, and their difference (chapter 4);
* :func:`identification_figure` is the ``identify --plot`` figure of the command line.

Figures are drawn at the width at which the book shows them, so that their lettering keeps its
size on the page: :data:`TEXT_WIDTH_IN` is the width of the book's text column in a 1280-pixel
window (676 CSS pixels, at the figures' 100 dpi), :data:`MIN_FONT_PT` the smallest font a figure
uses, and :func:`use_book_style` sets matplotlib's defaults to both.  A figure no wider than the
column is shown at its natural size, so its smallest lettering is ``MIN_FONT_PT * 100 / 96`` CSS
points: above 9 pt.
"""
from __future__ import annotations

import numpy as np

from lpvff.errors import LpvffError
from lpvff.identification.identify import Identification, excitation
from lpvff.gp.kernels import SquaredExponential


TEXT_WIDTH_IN = 6.7
"""Width of the book's text column at 1280 px, in inches at the figures' 100 dpi."""
MIN_FONT_PT = 9.5
"""The smallest font size any figure of the book uses (ticks, legends)."""
BOOK_STYLE = {
    "figure.dpi": 100,
    "savefig.dpi": 100,
    "figure.figsize": (TEXT_WIDTH_IN, 3.6),
    "font.size": 10.5,
    "axes.titlesize": 10.5,
    "axes.labelsize": 10.5,
    "xtick.labelsize": MIN_FONT_PT,
    "ytick.labelsize": MIN_FONT_PT,
    "legend.fontsize": MIN_FONT_PT,
    "figure.titlesize": 11,
}


def use_book_style() -> None:
    """Set matplotlib's defaults to the book's figure width and font sizes (:data:`BOOK_STYLE`)."""
    import matplotlib as mpl
    mpl.rcParams.update(BOOK_STYLE)


def _plt():
    import matplotlib.pyplot as plt
    return plt


def plot_lml_surface(x, y, Z, optimum, xlabel: str, ylabel: str, depth: float = 60.0):
    """Contours of ``Z - max(Z)`` (clipped at ``-depth``) on the grid ``x`` (columns) by ``y`` (rows),
    with the grid maximum (+) and ``optimum`` (a star) marked."""
    plt = _plt()
    Z = np.asarray(Z, dtype=float)
    if Z.shape != (len(y), len(x)):
        raise LpvffError(f"Z must have shape (len(y), len(x)) = ({len(y)}, {len(x)}), got {Z.shape}")
    fig, ax = plt.subplots(figsize=(TEXT_WIDTH_IN, 4.6))
    rel = np.maximum(Z - np.max(Z), -depth)
    cs = ax.contourf(x, y, rel, levels=np.linspace(-depth, 0, 25), cmap="viridis")
    ax.contour(x, y, rel, levels=[-20, -5, -1], colors="w", linewidths=0.8)
    fig.colorbar(cs, ax=ax, label="log marginal likelihood - maximum on grid")
    i, j = np.unravel_index(np.argmax(Z), Z.shape)
    ax.plot(x[j], y[i], marker="+", color="k", ms=12, mew=2, ls="none", label="grid maximum")
    ax.plot(*optimum, marker="*", color="r", ms=14, ls="none", label="optimum")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(loc="lower left")
    return fig


def plot_udyn_surface(rho, drho, Z_true, Z_est):
    """Paper Fig. 6 as contours, one panel above the other: ``Z_true`` and ``Z_est`` (shape
    ``(len(drho), len(rho))``, in N) on one colour scale, and ``Z_est - Z_true`` on its own; the
    colour bars are in mN with a few round ticks."""
    from matplotlib.ticker import MaxNLocator
    plt = _plt()
    Z_true, Z_est = np.asarray(Z_true, dtype=float), np.asarray(Z_est, dtype=float)
    if Z_true.shape != (len(drho), len(rho)) or Z_est.shape != Z_true.shape:
        raise LpvffError(f"the surfaces must have shape (len(drho), len(rho)) = ({len(drho)}, {len(rho)})")
    fig, axes = plt.subplots(3, 1, figsize=(TEXT_WIDTH_IN, 7.2), sharex=True, layout="constrained")
    lim = 1e3 * np.max(np.abs(Z_true)) or 1.0
    levels = np.linspace(-lim, lim, 21)
    for ax, Z, title in ((axes[0], Z_true, "true"), (axes[1], Z_est, "estimated")):
        cs = ax.contourf(rho, drho, 1e3 * Z, levels=levels, cmap="RdBu_r")
        ax.set_title(rf"{title} $u_{{\mathrm{{dyn}}}}$")
        fig.colorbar(cs, ax=ax, label="[mN]", ticks=MaxNLocator(5))
    D = 1e3 * (Z_est - Z_true)
    dl = np.max(np.abs(D)) or 1.0
    cd = axes[2].contourf(rho, drho, D, levels=np.linspace(-dl, dl, 21), cmap="PuOr_r")
    axes[2].set_title("estimated $-$ true (own colour scale)")
    fig.colorbar(cd, ax=axes[2], label="[mN]", ticks=MaxNLocator(5))
    for ax in axes:
        ax.set_ylabel(r"$\dot\rho$ [m/s]")
    axes[-1].set_xlabel(r"$\rho$ [m]")
    return fig


# ---------------------------------------------------------------- identify --plot
def identification_figure(ident: Identification):
    """theta(rho) of every rho-dependent term with its 95 % band, and where the record excites it.

    One scheduling variable: one panel per SE term (mean, band, the excitation density on a
    second axis, the weakly excited range shaded).  Several: the posterior mean as a map with the
    fitted samples drawn on it, and the band's half width as a second map.
    """
    from matplotlib.figure import Figure

    cols = [c for c in ident.spec.columns if isinstance(ident.estimator.kernels_.get(c), SquaredExponential)]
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
