"""The plot glue of chapters 3 and 4 (lpvff.studies.plotting): it draws the arrays it is given, nothing else.

The chapters compute their results in their cells (eq. 16, the marginal likelihood, eq. 24) and
pass arrays to these helpers.  The tests check that what is drawn is those arrays: the grid maximum
and the optimum sit where they are, the colour scales are set by the surfaces passed in, the third
panel of Fig. 6 is the difference of the first two; and that the module holds drawing helpers only.
"""
import inspect

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from lpvff.studies import plotting as lp
from lpvff.errors import LpvffError
from lpvff.systems.plant import TwoMassSpringDamper


def test_module_is_plot_glue_only():
    public = {n for n, f in inspect.getmembers(lp, inspect.isfunction) if f.__module__ == lp.__name__
              and not n.startswith("_")}
    assert public == {"plot_lml_surface", "plot_udyn_surface", "identification_figure",
                      "use_book_style"}


def test_lml_surface_marks_the_grid_maximum_and_the_optimum():
    x, y = np.linspace(-1, 1, 21), np.linspace(-2, 2, 17)
    X, Y = np.meshgrid(x, y)
    Z = -((X - 0.3) ** 2) * 50 - (Y + 0.5) ** 2 * 10          # a concave bowl, maximum at (0.3, -0.5)
    fig = lp.plot_lml_surface(x, y, Z, (0.31, -0.52), "x", "y", depth=60.0)
    ax = fig.axes[0]
    grid_max, optimum = ax.get_lines()
    np.testing.assert_allclose(grid_max.get_xydata()[0], (x[np.argmin(abs(x - 0.3))], y[np.argmin(abs(y + 0.5))]))
    np.testing.assert_allclose(optimum.get_xydata()[0], (0.31, -0.52))
    # the colour scale is Z - max(Z), clipped at -depth
    filled = ax.collections[0]
    assert filled.levels.max() == 0.0 and filled.levels.min() == -60.0
    with pytest.raises(LpvffError, match="shape"):
        lp.plot_lml_surface(x, y, Z.T, (0, 0), "x", "y")


def _eq24(plant, RHO, DRHO, r2=1.0, r3=20.0):
    d1, d2 = plant.theta_snap(RHO, 1), plant.theta_snap(RHO, 2)
    return r2 * d1 * r2 + DRHO**2 * d2 * r2 + 2 * DRHO * d1 * r3


def test_udyn_surface_draws_the_two_surfaces_and_their_difference():
    plant = TwoMassSpringDamper()
    rho, drho = np.linspace(0.2, 0.8, 13), np.linspace(-0.5, 0.5, 9)
    RHO, DRHO = np.meshgrid(rho, drho)
    Z_true = _eq24(plant, RHO, DRHO)
    Z_est = Z_true * (1 + 0.01 * np.sin(7 * RHO))             # a 1 % error, as an identified theta gives
    fig = lp.plot_udyn_surface(rho, drho, Z_true, Z_est)
    assert len(fig.axes) == 6                                  # three panels, three colour bars
    panels = [a for a in fig.axes if a.get_xlabel() or a.get_title()]
    sets = [a.collections[0] for a in panels]
    assert len(sets) == 3
    # the two surfaces share one symmetric scale set by the true surface (drawn in mN); the
    # difference has its own
    mN = 1e3
    np.testing.assert_allclose([sets[0].levels.max(), sets[1].levels.max()], mN * np.abs(Z_true).max())
    np.testing.assert_allclose(sets[0].levels.min(), -mN * np.abs(Z_true).max())
    np.testing.assert_allclose(sets[2].levels.max(), mN * np.abs(Z_est - Z_true).max())
    assert sets[2].levels.max() < 0.02 * mN * np.abs(Z_true).max()
    # drawn at the width of the book's text column, so that it is shown at its natural size
    assert fig.get_size_inches()[0] <= lp.TEXT_WIDTH_IN + 1e-9
    with pytest.raises(LpvffError, match="shape"):
        lp.plot_udyn_surface(rho, drho, Z_true.T, Z_est.T)


def test_book_style_letters_are_at_least_9_pt_on_the_page():
    """At the figures' 100 dpi a figure no wider than the column is shown at its natural size, and a
    font of s pt then measures s * 100 / 96 CSS points (1 pt = 1/72 in, 96 CSS px per inch)."""
    import matplotlib as mpl
    with mpl.rc_context():
        lp.use_book_style()
        rc = mpl.rcParams
        assert rc["figure.dpi"] == 100 and rc["figure.figsize"][0] <= lp.TEXT_WIDTH_IN
        sizes = [rc[k] for k in ("font.size", "axes.labelsize", "axes.titlesize", "xtick.labelsize",
                                 "ytick.labelsize", "legend.fontsize")]
        assert all(isinstance(s, (int, float)) for s in sizes)    # no relative names ("small")
        assert min(sizes) >= lp.MIN_FONT_PT
        assert lp.MIN_FONT_PT * rc["figure.dpi"] / 96 >= 9.0
    # 676 CSS px is the text column of the built book at 1280 px (tests/test_book_html.py checks
    # the shown/natural ratio of every figure there)
    assert lp.TEXT_WIDTH_IN * 100 <= 676
