"""The plot glue of chapters 3 and 4 (lpvff.plotting): it draws the arrays it is given, nothing else.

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

from lpvff import plotting as lp
from lpvff.errors import LpvffError
from lpvff.plant import TwoMassSpringDamper


def test_module_is_plot_glue_only():
    public = {n for n, f in inspect.getmembers(lp, inspect.isfunction) if f.__module__ == lp.__name__
              and not n.startswith("_")}
    assert public == {"plot_lml_surface", "plot_udyn_surface", "identification_figure"}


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
    assert len(fig.axes) == 5                                  # three panels and two colour bars
    sets = [a.collections[0] for a in fig.axes[:3]]
    # the two surfaces share one symmetric scale set by the true surface; the difference has its own
    np.testing.assert_allclose([sets[0].levels.max(), sets[1].levels.max()], np.abs(Z_true).max())
    np.testing.assert_allclose(sets[0].levels.min(), -np.abs(Z_true).max())
    np.testing.assert_allclose(sets[2].levels.max(), np.abs(Z_est - Z_true).max())
    assert sets[2].levels.max() < 0.02 * np.abs(Z_true).max()
    with pytest.raises(LpvffError, match="shape"):
        lp.plot_udyn_surface(rho, drho, Z_true.T, Z_est.T)
