"""The feedforwards of Section 5.2 -- LTI (21), static LPV (22), dynamic LPV (23)-(24) -- from a model.

Every feedforward here is a :class:`lpvff.model.spec.FeedforwardModel` applied three ways
(:meth:`~lpvff.model.spec.FeedforwardModel.for_simulation`): ``dynamic`` applies eq. (8b) exactly,
``u_ff = d^n/dt^n w_ff`` with theta', theta'' in rho (the dynamic LPV feedforward, eqs. 23-24);
``static`` keeps only ``theta_i(rho) psi_i^(n) r`` (eq. 22); ``lti`` also freezes rho at ``rho_bar``
(eq. 21).  :func:`plant_model` is the paper's model with a plant's true parameters.
"""
from __future__ import annotations

from lpvff.gp.functions import Analytic, ParameterFunction, constant
from lpvff.model.spec import FeedforwardModel, ModelSpec, Term

ORDER_NAMES = {-1: "velocity", 0: "acceleration", 1: "jerk", 2: "snap"}
"""Name of each w-domain term by the force-domain derivative it produces (order + 2)."""
ORDER_REGRESSORS = {-1: "integral", 0: "position", 1: "velocity", 2: "acceleration"}

NAMES = {"lti": "LTI", "static_lpv": "static LPV", "dynamic_lpv": "dynamic LPV"}


def section52(model: FeedforwardModel, rho_bar=0.5) -> dict:
    """``{"lti", "static_lpv", "dynamic_lpv"}`` -> objects with ``force(R, P)`` for the simulator."""
    return {"lti": model.for_simulation("lti", rho_bar, NAMES["lti"]),
            "static_lpv": model.for_simulation("static", name=NAMES["static_lpv"]),
            "dynamic_lpv": model.for_simulation("dynamic", name=NAMES["dynamic_lpv"])}


def plant_model(plant, rho_range=(0.2, 0.8)) -> FeedforwardModel:
    """The paper's spec (eq. 23a) with the true parameters of ``plant`` (a TwoMassSpringDamper)."""
    return FeedforwardModel(ModelSpec.paper(), {
        "velocity": constant(plant.c2),
        "acceleration": constant(plant.m1 + plant.m2),
        "snap": Analytic(lambda rho, d: plant.theta_snap(rho, d), "m1 m2 / k(rho)"),
    }, tuple(rho_range))


def true_feedforwards(plant, rho_bar=0.5) -> dict:
    """The three feedforwards with the plant's true parameters."""
    return section52(plant_model(plant), rho_bar)


def polynomial_model(parameters, orders=(-1, 0, 1, 2), rho_range=(0.2, 0.8)) -> FeedforwardModel:
    """``w_ff = sum_i theta_i(rho) d^{n_i} r / dt^{n_i}`` (paper eq. 8a) from parameter functions and orders
    (-1 is the integral of r), named after the force-domain derivative each term produces."""
    terms, params = [], {}
    for pf, n in zip(parameters, orders):
        if not isinstance(pf, ParameterFunction):
            pf = constant(float(pf))
        name = ORDER_NAMES[n]
        terms.append(Term(name, ORDER_REGRESSORS[n], "constant" if pf.is_constant else "se"))
        params[name] = pf
    return FeedforwardModel(ModelSpec(tuple(terms)), params, tuple(rho_range))
