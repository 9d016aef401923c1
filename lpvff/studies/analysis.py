"""Reference computations for the book's first two chapters (the chapters check against them).

The chapters compute their central results in their own cells and then assert that the
functions here agree; ``tests/test_analysis.py`` pins the physics of each one.

Chapter 1 (the problem):

* :func:`frozen_response` - the plant ``u -> y`` at frozen rho (python-control), its
  resonance and the peak of ``w^2 |G|``;
* :func:`margins_table` - a text table of :func:`lpvff.systems.controller.loop_margins` rows;
* :func:`frozen_inverse_series`, :func:`jerk_coefficients` - the frozen inverse expanded
  in ``s`` (which coefficients survive once the zero ``c s + k`` is accounted for);
* :func:`snap_force_comparison` - the snap feedforward ``theta(rho) r''''`` against the
  true ``d2/dt2 (theta(rho) r'')``, with an independent finite-difference check;
* :func:`draw_plant_schematic` - drawing only: the sketch of the paper's Fig. 2 into
  given axes.

Chapter 2 (the change of variables ``w = iint u``):

* :func:`symbolic_force` - eq. (8b) applied to eq. (9) by sympy's chain and product
  rules, for general ``theta_i(rho(t))``; :func:`symbolic_force_numeric` evaluates it,
  :func:`example6_parameters` gives eq. (9)'s true parameters;
* :func:`w_domain_check` - the w-domain relation on a simulated record (the
  paper's three-term model and the exact plant relation);
* :func:`initial_condition_mismatch`, :func:`force_offset_drift` - what the double
  integral does with a start away from zero and with a force offset.

Everything here is plain numpy / python-control / sympy.  Nothing here writes a file:
the chapters draw their figures in their own cells.
"""
from __future__ import annotations

import numpy as np

from lpvff import signals
from lpvff.errors import LpvffError
from lpvff.model.paper import plant_model, true_feedforwards
from lpvff.gp.functions import Analytic, constant
from lpvff.systems.plant import TwoMassSpringDamper
from lpvff.systems.simulation import simulate

HZ = 2 * np.pi


# ---------------------------------------------------------------------- helpers
def _rhos(rhos) -> np.ndarray:
    rhos = np.atleast_1d(np.asarray(rhos, dtype=float))
    if rhos.ndim != 1 or rhos.size == 0 or not np.all(np.isfinite(rhos)):
        raise LpvffError("rhos must be a non-empty 1-D list of finite scheduling values")
    return rhos


def _freqs(freqs_hz) -> np.ndarray:
    f = np.logspace(0, np.log10(300), 2000) if freqs_hz is None else np.asarray(freqs_hz, dtype=float)
    if f.ndim != 1 or f.size < 2 or np.any(f <= 0):
        raise LpvffError("freqs_hz must be a 1-D array of at least two positive frequencies [Hz]")
    return f


# --------------------------------------------------------- frozen-rho plant (ch. 1)
def frozen_response(plant: TwoMassSpringDamper, rhos, freqs_hz=None) -> dict:
    """Frequency response of the frozen-rho plants ``u -> y`` (python-control).

    Returns ``freqs_hz`` (F,), ``magnitude`` (n_rho, F) in m/N, ``phase_deg`` (n_rho, F)
    unwrapped, and per rho the frequency of the magnitude peak ``peak_hz`` (refined
    on a fine grid around the coarse maximum) and the undamped resonance
    ``resonance_hz = sqrt(k (m1 + m2) / (m1 m2)) / 2 pi``.
    """
    import control as ct

    rhos, f = _rhos(rhos), _freqs(freqs_hz)
    mag = np.empty((rhos.size, f.size))
    phase = np.empty_like(mag)
    peak = np.empty(rhos.size)
    for i, rho in enumerate(rhos):
        G = plant.frozen(float(rho))
        resp = ct.frequency_response(G, HZ * f)
        mag[i] = np.abs(resp.complex).ravel()
        phase[i] = np.degrees(np.unwrap(np.angle(resp.complex).ravel()))
        # the rigid-body part falls as 1/w^2: the resonance is the peak of w^2 |G|
        j = int(np.argmax(mag[i] * f**2))
        fine = np.linspace(f[max(j - 1, 0)], f[min(j + 1, f.size - 1)], 2001)
        fm = np.abs(ct.frequency_response(G, HZ * fine).complex).ravel() * fine**2
        peak[i] = fine[int(np.argmax(fm))]
    return {"rhos": rhos, "freqs_hz": f, "magnitude": mag, "phase_deg": phase,
            "peak_hz": peak, "resonance_hz": plant.resonance(rhos) / HZ}


# ------------------------------------------------------------------ loop (ch. 1)
def margins_table(rows) -> str:
    """Fixed-width text table of :func:`lpvff.systems.controller.loop_margins` rows (3 digits)."""
    head = f"{'rho [m]':>8} {'GM [dB]':>8} {'PM [deg]':>9} {'f_c [Hz]':>9} {'mod. margin':>12} {'stable':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['rho']:>8.2f} {r['gain_margin_db']:>8.3g} {r['phase_margin_deg']:>9.3g} "
                     f"{r['crossover_hz']:>9.3g} {r['modulus_margin']:>12.3g} {str(r['stable']):>7}")
    return "\n".join(lines)


# --------------------------------------------------- the frozen inverse (ch. 1)
def frozen_inverse_series(order: int = 4) -> dict:
    """Force-domain coefficients of the frozen-rho inverse of eq. (3), expanded in ``s``.

    With ``u = s^2 w`` eq. (3) gives ``u = s^2 A(s) / (c s + k) y`` where
    ``A(s) = m1 m2 s^2 + (c (m1+m2) + c2 m1) s + k (m1+m2) + c c2 + k c2 / s``.
    Returns ``{n: sympy coefficient of s^n}`` for ``n = 1 .. order`` (velocity,
    acceleration, jerk, snap, ...) together with ``"definition4"``: the same
    coefficients when the zero is dropped (``c s + k -> k``, Definition 4 / eq. 4).
    """
    import sympy as sp

    s = sp.symbols("s")
    m1, m2, c, c2, k = sp.symbols("m_1 m_2 c c_2 k", positive=True)
    A = m1 * m2 * s**2 + (c * (m1 + m2) + c2 * m1) * s + k * (m1 + m2) + c * c2 + k * c2 / s
    exact = sp.series(s**2 * A / (c * s + k), s, 0, order + 1).removeO()
    dropped = sp.expand(s**2 * A / k)
    out = {n: sp.simplify(exact.coeff(s, n)) for n in range(1, order + 1)}
    out["definition4"] = {n: sp.simplify(dropped.coeff(s, n)) for n in range(1, order + 1)}
    out["symbols"] = dict(m1=m1, m2=m2, c=c, c2=c2, k=k)
    return out


def jerk_coefficients(plant: TwoMassSpringDamper, rhos) -> dict:
    """The jerk coefficient at frozen rho: eq. (4) (zero dropped), the exact series, theta()."""
    rhos = _rhos(rhos)
    ser = frozen_inverse_series(3)
    sym = ser["symbols"]
    vals = {sym["m1"]: plant.m1, sym["m2"]: plant.m2, sym["c"]: plant.c, sym["c2"]: plant.c2}
    k = plant.k(rhos)
    exact = np.array([float(ser[3].subs(vals).subs(sym["k"], ki)) for ki in k])
    eq4 = np.array([float(ser["definition4"][3].subs(vals).subs(sym["k"], ki)) for ki in k])
    return {"rhos": rhos, "eq4": eq4, "exact": exact, "theta_jerk": plant.theta(rhos)["jerk"]}


# ------------------------------------------- snap feedforward vs true inverse (ch. 1)
def snap_force_comparison(plant: TwoMassSpringDamper, trajectory, Ts: float, fd_step: float = 1e-4) -> dict:
    """``theta(rho) r''''`` vs ``d2/dt2 (theta(rho) r'')`` with ``rho = r`` on ``trajectory``.

    ``true`` is the package's dynamic snap force (:class:`lpvff.model.spec.FeedforwardModel`), ``u_dyn``
    its eq.-(24) part.  As an independent check, ``fd_error`` is the largest difference
    between ``true`` and a central finite difference (step ``fd_step``) of
    ``theta(r(t)) r''(t)``, evaluated half a sample off the grid so that no stencil
    straddles a break of the trajectory (the breaks lie on the sample grid).
    """
    if not (Ts > 0 and 0 < fd_step < Ts / 2):
        raise LpvffError("need Ts > 0 and 0 < fd_step < Ts/2")
    truth = plant_model(plant)
    snap_only = type(truth)(type(truth.spec)((truth.spec.term("snap"),)), {"snap": truth.parameters["snap"]},
                            truth.rho_range)
    dyn = snap_only.for_simulation("dynamic")
    t, R = trajectory.sample(Ts)
    static = plant.theta_snap(R[0]) * R[4]
    true = dyn.force(R, R[:3])
    u_dyn = true_feedforwards(plant)["dynamic_lpv"].dynamic_part(R, R[:3])

    tm = t[:-1] + Ts / 2
    def g(tt):
        Rt = trajectory(tt, 2)
        return plant.theta_snap(Rt[0]) * Rt[2]
    fd = (g(tm + fd_step) - 2 * g(tm) + g(tm - fd_step)) / fd_step**2
    Rm = trajectory(tm, 4)
    fd_err = float(np.max(np.abs(fd - dyn.force(Rm, Rm[:3]))))
    return {"t": t, "R": R, "static": static, "true": true, "u_dyn": u_dyn,
            "fd_error": fd_err, "fd_scale": float(np.max(np.abs(true)))}


# ------------------------------------------------ symbolic eq. (8b) on eq. (9) (ch. 2)
def symbolic_force():
    """Apply eq. (8b) to eq. (9) symbolically, for general ``theta_i(rho(t))``.

    Returns ``(u, w, syms)``: ``u = d2/dt2 w`` with
    ``w = th1(rho) I r + th2(rho) r + th3(rho) r' + th4(rho) r''`` (``I r`` is ``q``,
    ``q' = r``), written in plain symbols: ``r0 .. r4`` for ``r`` and its four
    derivatives, ``p0, p1, p2`` for ``rho`` and its two derivatives, ``thi_0, thi_1,
    thi_2`` for ``theta_i`` and its first two rho-derivatives, and ``Ir`` for ``I r``.
    ``w`` is the sympy expression in functions of ``t``.
    """
    import sympy as sp

    t = sp.symbols("t")
    rho = sp.Function("rho")(t)
    r = sp.Function("r")(t)
    q = sp.Function("q")(t)                  # int r dt
    ths = [sp.Function(f"theta_{i}") for i in range(1, 5)]
    w = ths[0](rho) * q + ths[1](rho) * r + ths[2](rho) * r.diff(t) + ths[3](rho) * r.diff(t, 2)
    u = w.diff(t, 2)

    rs = sp.symbols("r0:5")
    ps = sp.symbols("p0:3")
    th = [sp.symbols(f"th{i}_0:3") for i in range(1, 5)]
    rep = {}
    for i, f in enumerate(ths):
        rep[sp.Derivative(f(rho), (rho, 2))] = th[i][2]
        rep[sp.Derivative(f(rho), rho)] = th[i][1]
    rep.update({q.diff(t, 2): rs[1], q.diff(t): rs[0]})
    rep.update({r.diff(t, n): rs[n] for n in range(1, 5)})
    rep.update({rho.diff(t, 2): ps[2], rho.diff(t): ps[1]})
    u = u.xreplace(rep)
    u = u.xreplace({f(rho): th[i][0] for i, f in enumerate(ths)})
    u = u.xreplace({r: rs[0], q: sp.Symbol("Ir"), rho: ps[0]})
    return sp.expand(u), w, {"r": rs, "rho": ps, "theta": th}


def symbolic_force_numeric(thetas, R, P) -> np.ndarray:
    """Evaluate :func:`symbolic_force` for parameters ``thetas`` (four ParameterFunctions).

    ``R`` (5, n) reference derivatives, ``P`` (3, n) scheduling derivatives.  The
    velocity parameter ``thetas[0]`` must be constant (its ``I r`` is not available).
    """
    import sympy as sp

    if len(thetas) != 4:
        raise LpvffError("need four parameter functions (velocity, acceleration, jerk, snap)")
    u, _, syms = symbolic_force()
    if sp.Symbol("Ir") in u.free_symbols and not thetas[0].is_constant:
        raise LpvffError("the velocity parameter must be constant")
    u = u.subs(sp.Symbol("Ir"), 0)
    args = list(syms["r"]) + list(syms["rho"]) + [s for tri in syms["theta"] for s in tri]
    fn = sp.lambdify(args, u, "numpy")
    R = np.asarray(R, dtype=float)
    P = np.asarray(P, dtype=float)
    vals = [th(P[0], d) for th in thetas for d in range(3)]
    return np.broadcast_to(fn(*R, *P, *vals), R.shape[1:]).astype(float)


# ------------------------------------------------ w-domain relation on data (ch. 2)
def fourth_order_second_derivative(t, x) -> np.ndarray:
    """``x''`` by the five-point stencil inside, the package's three-point stencil at the two ends."""
    x = np.asarray(x, dtype=float)
    Ts = signals.sample_time(t)
    d2 = signals.second_derivative(t, x)
    d2[2:-2] = (-x[4:] + 16 * x[3:-1] - 30 * x[2:-2] + 16 * x[1:-3] - x[:-4]) / (12 * Ts**2)
    return d2


def w_domain_check(data, plant: TwoMassSpringDamper, w=None) -> dict:
    """Residuals of the w-domain relations on a record ``data`` (t, u, y, rho, w).

    ``paper``: ``w - [c2 int(y-y0) + (m1+m2)(y-y0) + m1 m2 / k(rho) y'']`` - the
    three-term model of eq. (23a) with the plant's true parameters.
    ``exact``: ``w + (c/k) w' - [c2 int(y-y0) + (m1+m2+c c2/k)(y-y0)
    + ((c(m1+m2)+c2 m1)/k) y' + (m1 m2/k) y'']`` - eq. (3) divided by ``k``, which
    holds exactly also when ``k`` varies in time; what is left is the error of the
    numerical derivatives and integrals.
    ``predicted``: the paper residual expected from the (c/k)-terms,
    ``c2 m1 y'/k - (c m1/k) d'`` with the spring deflection ``d = x1 - x2`` taken
    from ``k d + c d' = m2 y'' + c2 y'`` to first order, ``d ~ (m2 y'' + c2 y')/k``.
    ``scale`` is ``max |w|``; all relative numbers divide by it.
    """
    t = np.asarray(data.t, dtype=float)
    y = np.asarray(data.y, dtype=float)
    if y.ndim != 1:
        raise LpvffError("w_domain_check needs a single realisation (1-D y)")
    w = np.asarray(data.w if w is None else w, dtype=float)
    k = plant.k(np.asarray(data.rho, dtype=float))
    m1, m2, c, c2 = plant.m1, plant.m2, plant.c, plant.c2
    dev = y - y[0]
    Iy = signals.integral(t, dev)
    yd = signals.derivative(t, y)
    ydd = fourth_order_second_derivative(t, y)
    wd = signals.integral(t, np.asarray(data.u, dtype=float))
    model = c2 * Iy + (m1 + m2) * dev + m1 * m2 / k * ydd
    paper = w - model
    exact = w + c / k * wd - (c2 * Iy + (m1 + m2 + c * c2 / k) * dev
                              + (c * (m1 + m2) + c2 * m1) / k * yd + m1 * m2 / k * ydd)
    d = (m2 * ydd + c2 * yd) / k
    predicted = c2 * m1 * yd / k - c * m1 / k * signals.derivative(t, d)
    scale = float(np.max(np.abs(w)))
    return {"t": t, "w": w, "model": model, "paper": paper, "exact": exact, "predicted": predicted,
            "scale": scale,
            "paper_rel": float(np.max(np.abs(paper)) / scale),
            "exact_rel": float(np.max(np.abs(exact)) / scale),
            "predicted_rel": float(np.max(np.abs(predicted)) / scale)}


def initial_condition_mismatch(data, plant: TwoMassSpringDamper) -> dict:
    """Residual of the model written in ``y`` instead of ``y - y0`` on a record starting at ``y0``.

    The computed ``w`` starts with ``w(0) = w'(0) = 0``; the model
    ``c2 int y + (m1+m2) y + ...`` starts at ``(m1+m2) y0`` with slope ``c2 y0``, so the
    residual is ``-(m1+m2) y0 - c2 y0 t`` plus the tiny (c/k)-terms.
    """
    t = np.asarray(data.t, dtype=float)
    y = np.asarray(data.y, dtype=float)
    k = plant.k(np.asarray(data.rho, dtype=float))
    m12 = plant.m1 + plant.m2
    raw = np.asarray(data.w) - (plant.c2 * signals.integral(t, y) + m12 * y
                                + plant.m1 * plant.m2 / k * fourth_order_second_derivative(t, y))
    expected = -m12 * y[0] - plant.c2 * y[0] * (t - t[0])
    return {"t": t, "residual": raw, "expected": expected, "y0": float(y[0]),
            "max_deviation": float(np.max(np.abs(raw - expected)))}


def force_offset_drift(trajectory, plant: TwoMassSpringDamper, controller, Ts: float, offset: float,
                       substeps: int = 8) -> dict:
    """Closed loop with an unknown constant force ``offset`` on mass 1 (the record keeps ``u``).

    The double integral of the recorded command misses ``offset t^2 / 2``, so the
    w-domain residual drifts like ``-offset t^2/2``; ``fitted_offset`` is the
    least-squares ``b`` in ``residual ~ -b t^2/2``.
    """
    if not np.isfinite(offset):
        raise LpvffError("offset must be a finite force [N]")
    data = simulate(trajectory, None, plant=plant, controller=controller, Ts=Ts, substeps=substeps,
                    disturbance=lambda tt, x: np.full(x.shape[1], float(offset)))
    chk = w_domain_check(data, plant)
    tau = data.t - data.t[0]
    basis = -tau**2 / 2
    b = float(basis @ chk["paper"] / (basis @ basis))
    return {"t": data.t, "residual": chk["paper"], "expected": offset * basis, "fitted_offset": b,
            "data": data}


def example6_parameters(plant: TwoMassSpringDamper) -> list:
    """The four parameters of eq. (9) as :class:`lpvff.gp.functions.ParameterFunction` objects (exact rho-derivatives).

    ``theta_1 = c2``, ``theta_2 = m1 + m2 + c c2 / k``, ``theta_3 = (c (m1+m2) + c2 m1) / k``,
    ``theta_4 = m1 m2 / k``; every ``1/k(rho) = rho (L - rho) / (E A)`` is a quadratic in rho.
    """
    g = 1.0 / (plant.m1 * plant.m2)               # 1/k = g * theta_snap

    def over_k(scale):
        return Analytic(lambda rho, d: scale * g * plant.theta_snap(rho, d))

    m12 = plant.m1 + plant.m2
    theta2 = Analytic(lambda rho, d: (m12 if d == 0 else 0.0)
                      + plant.c * plant.c2 * g * plant.theta_snap(rho, d))
    return [constant(plant.c2), theta2,
            over_k(plant.c * m12 + plant.c2 * plant.m1), over_k(plant.m1 * plant.m2)]


def draw_plant_schematic(ax):
    """Draw the two-mass-spring-damper of the paper's Fig. 2 into ``ax`` and return ``ax``.

    Pure drawing (boxes, a spring, dampers, arrows); it computes nothing and writes no file.
    """
    from matplotlib.patches import FancyArrowPatch, Rectangle

    ax.set_xlim(-0.6, 9.2)
    ax.set_ylim(-0.9, 2.6)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.plot([-0.5, 8.6], [-0.05, -0.05], color="k", lw=1)                 # floor
    for xs in np.arange(-0.4, 8.6, 0.3):
        ax.plot([xs, xs - 0.15], [-0.05, -0.25], color="k", lw=0.6)
    ax.plot([8.6, 8.6], [-0.05, 2.0], color="k", lw=1.5)                   # wall
    for ys in np.arange(0.05, 2.0, 0.3):
        ax.plot([8.6, 8.75], [ys, ys - 0.15], color="k", lw=0.6)
    for x0, name in ((0.8, "$m_1$"), (4.6, "$m_2$")):
        ax.add_patch(Rectangle((x0, 0.1), 1.4, 1.6, fc="0.85", ec="k"))
        ax.text(x0 + 0.7, 0.9, name, ha="center", va="center", fontsize=13)

    def spring(xa, xb, yy, n=7, amp=0.15):
        xs = np.linspace(xa + 0.3, xb - 0.3, 2 * n + 1)
        ys = yy + amp * np.array([0] + [(-1) ** i for i in range(2 * n - 1)] + [0])
        ax.plot(np.r_[xa, xs, xb], np.r_[yy, ys, yy], color="k", lw=1)

    def damper(xa, xb, yy):
        xm = (xa + xb) / 2
        ax.plot([xa, xm + 0.15], [yy, yy], color="k", lw=1)
        ax.plot([xm - 0.25, xm + 0.35, xm + 0.35, xm - 0.25], [yy + 0.15, yy + 0.15, yy - 0.15, yy - 0.15],
                color="k", lw=1)
        ax.plot([xm + 0.15, xm + 0.15], [yy - 0.1, yy + 0.1], color="k", lw=2)
        ax.plot([xm + 0.35, xb], [yy, yy], color="k", lw=1)

    spring(2.2, 4.6, 1.3)
    ax.add_patch(FancyArrowPatch((2.9, 0.95), (3.9, 1.7), arrowstyle="-|>", mutation_scale=10, lw=0.8))
    ax.text(3.4, 1.85, r"$k(\rho)$", ha="center", fontsize=11)
    damper(2.2, 4.6, 0.5)
    ax.text(3.4, 0.05, "$c$", ha="center", fontsize=11)
    damper(6.0, 8.6, 0.9)
    ax.text(7.3, 1.2, "$c_2$", ha="center", fontsize=11)
    ax.add_patch(FancyArrowPatch((-0.5, 0.9), (0.8, 0.9), arrowstyle="-|>", mutation_scale=14, lw=1.5))
    ax.text(0.0, 1.1, "$u$", ha="center", fontsize=12)
    ax.plot([5.3, 5.3], [1.7, 2.2], color="k", lw=0.8)
    ax.add_patch(FancyArrowPatch((5.3, 2.2), (6.2, 2.2), arrowstyle="-|>", mutation_scale=10, lw=1))
    ax.text(6.35, 2.2, "$y$", va="center", fontsize=12)
    return ax
