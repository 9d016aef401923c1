"""Signal operations on sampled records: the double integral w and the regressors psi_i y.

``w = iint u dt^2`` (paper eq. 12) is two cumulative trapezoidal integrals with
the Euler-Maclaurin end correction, which makes each of them fourth-order
accurate for a smooth force (the trapezoid's error telescopes to
``-Ts^2/12 (f'(t) - f'(0))``):

    w'(t) = trapz_0^t u  - Ts^2/12 (u'(t) - u'(0))
    w(t)  = trapz_0^t w' - Ts^2/12 (u(t) - u(0)),        w(0) = w'(0) = 0.

A measured force that steps at a sample (a snap feedforward at each snap switch, a pulse: a
drive holds each value until the next sample, a simulator records the right limit) can be
integrated over the interval before each step with the force's left limit there instead of the
trapezoid's mean of the two values (:func:`held_steps`, ``steps=``): the trapezoid adds ``Ts/2``
times the step to the momentum at every step. It is not identify's default: a snap
feedforward's steps sum to zero over a move, so the trapezoid's errors largely cancel, and a
detector that finds only some of them does harm (on the 1e6-sample snap record of issue 18,
finding only the steps above 1 % of the range moved theta_snap from 0.3 % to 9 % off), while on
a measured force it finds jumps that are not held steps at all (EMPS: six jumps of 0.15 % of the
range, which moved chapter 8's fit of the paper's model to another optimum). A long experiment
is split at its rests instead (:func:`lpvff.identification.identify.fitted_parts`).

Derivatives of the output use central differences, optionally after a zero-phase
Butterworth low-pass (paper Remark 7: under noise the output has to be smoothed
before it is differentiated).
"""
from __future__ import annotations

from functools import lru_cache
from math import comb

import numpy as np

from lpvff.errors import DataError


def sample_time(t) -> float:
    t = np.asarray(t, dtype=float)
    return float((t[-1] - t[0]) / (t.size - 1))


STEP_SPIKE = 8.0
"""A step of a sampled force changes its first difference at one sample by at least this many times the
change two and three samples away (a smooth force's first differences change slowly, a kink's for good)."""

STEP_FLOOR = 1e-3
"""... and by more than this fraction of the force's range (noise is not a step)."""


def held_steps(u) -> np.ndarray:
    """Rows ``k`` at which the sampled force ``u`` (one signal) steps: between samples ``k - 1`` and
    ``k`` it jumps by far more than its neighbouring first differences change.

    With ``d`` the first differences and ``s_k = d_{k-1} - (d_{k-2} + d_k) / 2`` (the jump less the
    local slope), a step at ``k`` is ``|s_k|`` above :data:`STEP_SPIKE` times ``|s|`` two and three
    samples away and above :data:`STEP_FLOOR` of the range, with ``s_{k-1}`` and ``s_{k+1}`` of the
    other sign (a step's signature; a spike or a kink has another). Two steps within three samples of
    each other are not told apart and are left to the trapezoid."""
    u = np.asarray(u, dtype=float)
    n = u.size
    if u.ndim != 1 or n < 8:
        return np.zeros(0, dtype=int)
    d = np.diff(u)
    s = np.zeros(n)
    s[2:-1] = d[1:-1] - 0.5 * (d[:-2] + d[2:])
    a = np.abs(s)
    near = np.zeros(n)
    for off in (2, 3):
        np.maximum(near[off:], a[:-off], out=near[off:])
        np.maximum(near[:-off], a[off:], out=near[:-off])
    sign = np.zeros(n, dtype=bool)
    sign[1:-1] = (s[:-2] * s[1:-1] < 0) & (s[2:] * s[1:-1] < 0)
    hit = sign & (a > STEP_SPIKE * near) & (a > STEP_FLOOR * float(np.ptp(u)))
    hit[:3] = hit[-2:] = False
    return np.flatnonzero(hit)


def _held_correction(u, steps, Ts) -> np.ndarray | None:
    """Running correction of the trapezoid of ``u`` for the held steps at rows ``steps``: over the
    interval before row ``k`` the force is its left limit ``2 u_{k-1} - u_{k-2}`` (extrapolated from
    the left), not ``u_k``."""
    if steps is None or len(steps) == 0:
        return None
    k = np.asarray(steps, dtype=int)
    delta = np.zeros(u.shape[0])
    delta[k] = Ts * (2 * u[k - 1] - u[k - 2] - u[k]) / 2
    return np.cumsum(delta)


def _gradient(u, steps, Ts) -> np.ndarray:
    """``du/dt`` for the Euler-Maclaurin terms: central differences, one-sided on either side of a held step
    (a difference across the step is no derivative of either side)."""
    du = np.gradient(u, Ts, edge_order=2, axis=0)
    if steps is not None and len(steps):
        k = np.asarray(steps, dtype=int)
        du[k - 1] = (3 * u[k - 1] - 4 * u[k - 2] + u[k - 3]) / (2 * Ts)
        du[k] = (-3 * u[k] + 4 * u[k + 1] - u[k + 2]) / (2 * Ts)
    return du


def double_integral(t, u, steps=None) -> np.ndarray:
    """``w(t_k) = int_0^t_k int_0^s u`` with ``w(t_0) = w'(t_0) = 0`` (fourth order for smooth u).

    ``u`` is one signal or a matrix of signals in its columns (time along axis 0), as every
    operation of this module: each column is integrated as it would be alone. ``steps`` (one
    signal): rows at which ``u`` steps (:func:`held_steps`), integrated with the left limit before them."""
    u = np.asarray(u, dtype=float)
    Ts = sample_time(t)
    c = Ts**2 / 12
    # in place, in the order of  wd = integral(u) - c (du - du[0]),  w = integral(wd) - c (u - u[0])
    du = _gradient(u, steps, Ts)
    du -= du[0]
    du *= c
    wd = integral(t, u)
    wd -= du
    held = _held_correction(u, steps, Ts)
    if held is not None:
        wd += held
    w = integral(t, wd)
    del wd
    np.subtract(u, u[0], out=du)
    du *= c
    w -= du
    return w


def single_integral(t, u, steps=None) -> np.ndarray:
    """``int_0^t_k u`` with the Euler-Maclaurin end correction (fourth order for smooth u): ``w`` for n = 1
    (``steps`` as in :func:`double_integral`)."""
    u = np.asarray(u, dtype=float)
    Ts = sample_time(t)
    du = _gradient(u, steps, Ts)
    out = integral(t, u) - Ts**2 / 12 * (du - du[0])
    held = _held_correction(u, steps, Ts)
    return out if held is None else out + held


def integral(t, y) -> np.ndarray:
    """Cumulative trapezoidal integral ``int_0^t y`` starting at zero."""
    y = np.asarray(y, dtype=float)
    Ts = sample_time(t)
    out = np.empty(y.shape)
    out[0] = 0.0
    step = out[1:]                       # Ts (y_k + y_k+1) / 2, in place, then its running sum
    np.add(y[:-1], y[1:], out=step)
    np.multiply(Ts, step, out=step)
    step /= 2
    np.cumsum(step, axis=0, out=step)
    return out


def lowpass(t, x, cutoff: float | None, order: int = 4, design: str = "butter") -> np.ndarray:
    """Zero-phase low-pass (``filtfilt`` on second-order sections); None: unchanged.

    ``design="butter"``: Butterworth of ``order``.  ``design="cheby1"``: Chebyshev type I of ``order``
    with 0.05 dB ripple, the anti-aliasing filter of MATLAB's and SciPy's ``decimate`` (order 8),
    which the EMPS benchmark's published errors are computed with.
    """
    x = np.asarray(x, dtype=float)
    if cutoff is None:
        return x
    fs = 1 / sample_time(t)
    if not 0 < cutoff < fs / 2:
        raise ValueError(f"cutoff {cutoff:g} Hz must lie between 0 and the Nyquist frequency {fs / 2:g} Hz")
    if design not in ("butter", "cheby1"):
        raise ValueError(f"design must be 'butter' or 'cheby1', got {design!r}")
    # scipy.signal takes about 1 s to import: only the commands that filter pay for it
    from scipy import signal

    sos, zi, edge = _design(int(order), float(cutoff) / fs, design)
    if x.ndim == 2 and x.shape[1] == 0:
        return x.copy()
    if x.ndim not in (1, 2) or x.shape[0] <= edge:
        return signal.sosfiltfilt(sos, x, axis=0)          # scipy's own checks and messages
    # scipy's sosfiltfilt (odd extension by 3 (2 sections + 1) samples, forward and backward passes
    # started at the steady state of the ends), with the design and its initial state computed once;
    # a matrix is filtered along its columns in one call (each column as it would be alone)
    ext = np.concatenate((2 * x[:1] - x[edge:0:-1], x, 2 * x[-1:] - x[-2:-(edge + 2):-1]))
    z = zi if x.ndim == 1 else zi[:, :, None]
    y, _ = signal.sosfilt(sos, ext, axis=0, zi=z * ext[:1])
    y, _ = signal.sosfilt(sos, y[::-1], axis=0, zi=z * y[-1:])
    return y[::-1][edge:-edge]


@lru_cache(maxsize=64)
def _design(order: int, fraction: float, design: str = "butter"):
    """``(sos, zi, edge)`` of the low-pass at ``fraction`` of the sample rate, cached: a record of many
    experiments filters each with the same design (designing it and its initial state costs about
    2 ms, filtering 3000 samples 0.2 ms)."""
    from scipy import signal

    if design == "cheby1":
        sos = signal.cheby1(order, 0.05, fraction, fs=1.0, output="sos")
    else:
        sos = signal.butter(order, fraction, fs=1.0, output="sos")
    ntaps = 2 * sos.shape[0] + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return sos, signal.sosfilt_zi(sos), 3 * ntaps


def derivative(t, x, order: int = 1) -> np.ndarray:
    """``d^order x / dt^order`` by repeated second-order central differences (one-sided at the ends),
    along axis 0 (a matrix: each column)."""
    x = np.asarray(x, dtype=float)
    Ts = sample_time(t)
    for _ in range(order):
        x = np.gradient(x, Ts, edge_order=2, axis=0)
    return x


def smoothed_speed(t, y, window: float) -> np.ndarray:
    """``|dy/dt|`` of the moving average of ``y`` over ``window`` seconds (first differences of
    cumulative sums: O(N), no filter design), as many samples as ``y`` (the last value held)."""
    Ts = sample_time(t)
    y = np.asarray(y, dtype=float)
    k = int(min(max(1, round(window / Ts)), max(1, y.size // 4)))
    c = np.concatenate([[0.0], np.cumsum(y - y[0])])
    ys = (c[k:] - c[:-k]) / k
    v = np.abs(np.diff(ys)) / Ts
    return np.concatenate([v, np.full(y.size - v.size, v[-1] if v.size else 0.0)])


def causal_lowpass(t, x, corner: float) -> np.ndarray:
    """First-order causal low-pass with its corner at ``corner`` [Hz] (the discrete pole
    ``exp(-2 pi corner Ts)``, unit gain at DC), started at rest at ``x[0]``."""
    from scipy import signal

    p = float(np.exp(-2 * np.pi * corner * sample_time(t)))
    x = np.asarray(x, dtype=float)
    return signal.lfilter([1 - p], [1, -p], x, zi=[p * x[0]])[0]


def second_derivative(t, x) -> np.ndarray:
    """``d2x/dt2`` by the three-point stencil ``(x_{k+1} - 2 x_k + x_{k-1}) / Ts^2``."""
    x = np.asarray(x, dtype=float)
    Ts = sample_time(t)
    d2 = np.empty_like(x)
    inner = d2[1:-1]                     # (x_k+1 - 2 x_k + x_k-1) / Ts^2, in place
    np.multiply(2, x[1:-1], out=inner)
    np.subtract(x[2:], inner, out=inner)
    inner += x[:-2]
    inner /= Ts**2
    d2[0] = (2 * x[0] - 5 * x[1] + 4 * x[2] - x[3]) / Ts**2
    d2[-1] = (2 * x[-1] - 5 * x[-2] + 4 * x[-3] - x[-4]) / Ts**2
    return d2


def advance(t, x, delay: float) -> np.ndarray:
    """``x(t + delay)`` from the samples ``x`` (along the first axis), by a cubic spline through them
    (not-a-knot: exact for a cubic), the ends held; a negative ``delay`` retards.  The one fractional
    shift of sampled signals: a model's ``delay`` applied to the measured output's regressors
    (:func:`lpvff.model.spec.regressors`) and to a sampled reference
    (:meth:`lpvff.model.spec.Reference.shifted`).

    Two other delays in the package are not shifts of samples, and stay apart on purpose:

    * :class:`lpvff.model.spec.SampledFeedforward` (the simulator's feedforward) is handed the exact
      derivatives of the reference (``r`` to its fourth derivative) at each integration stage's
      instant, not samples on a grid; its delay is the Taylor series in those derivatives
      (``_taylor_shift``), exact for the piecewise-quartic reference within a piece, with no
      neighbouring samples to interpolate.
    * :func:`lpvff.systems.simulation.simulate` with ``input_delay`` reads the plant's late input
      from the history of commands that the integrator fills as it goes (linear interpolation on the
      half-step grid): causal, since the later samples a spline would need do not exist yet.
    """
    x = np.asarray(x, dtype=float)
    if not delay:
        return x
    from scipy.interpolate import CubicSpline      # as scipy.signal in lowpass: imported when used

    t = np.asarray(t, dtype=float)
    return CubicSpline(t, x, axis=0)(np.clip(t + delay, t[0], t[-1]))


def second_derivative_matrix(N: int, Ts: float):
    """The sparse (CSR) matrix of :func:`second_derivative` (one-sided four-point rows at the ends)."""
    from scipy import sparse

    D = sparse.lil_matrix((N, N))
    D.setdiag(-2.0)
    D.setdiag(1.0, 1)
    D.setdiag(1.0, -1)
    D[0, :] = 0
    D[N - 1, :] = 0
    D[0, :4] = [2, -5, 4, -1]
    D[N - 1, N - 4:] = [-1, 4, -5, 2]
    return (D / Ts**2).tocsr()


# ------------------------------------------------------------ noise level
def noise_std(y, order: int = 4) -> float:
    """Standard deviation of white measurement noise in ``y`` from its ``order``-th differences.

    For white noise the ``k``-th difference has variance ``C(2k, k) sigma^2``; a
    smooth signal contributes ``Ts^k y^(k)``, negligible for a sampled motion
    record at ``k = 4``.  The median absolute deviation makes the estimate
    insensitive to the few samples where the trajectory's snap jumps.
    """
    y = np.asarray(y, dtype=float)
    if y.ndim != 1 or y.size < order + 10:
        raise DataError(f"noise_std needs a 1-D record of at least {order + 10} samples")
    d = np.diff(y, order)
    mad = np.median(np.abs(d - np.median(d)))
    return float(1.482602218505602 * mad / np.sqrt(comb(2 * order, order)))


def choose_cutoff(t, y, sigma: float | None = None, *, snr: float = 100.0, fmin: float = 2.0,
                  fmax_fraction: float = 0.4, bands_per_octave: int = 3) -> float:
    """Cutoff [Hz] where the measured acceleration spectrum falls to ``snr`` times the noise floor.

    The noise floor of the second difference of white noise is
    ``S_n(f) = 2 sigma^2 Ts (4 sin^2(pi f Ts) / Ts^2)^2`` (one-sided); the signal
    spectrum is the periodogram of the measured ``y''``.  Both are summed over
    fractional-octave bands (``bands_per_octave``), so the gaps between the
    harmonics of a periodic or long record do not matter.  The cutoff is the
    lower edge of the first band (from ``fmin`` up) whose measured power is below
    ``snr`` times the noise power in that band, clipped to
    ``[fmin, fmax_fraction * fs]``: above it the regressor is mostly noise.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    Ts = sample_time(t)
    fs = 1 / Ts
    sigma = noise_std(y) if sigma is None else float(sigma)
    fmax = fmax_fraction * fs
    if not 0 < fmin < fmax:
        raise DataError(f"fmin {fmin:g} Hz must lie between 0 and {fmax:g} Hz")
    a = second_derivative(t, y - y[0])[1:-1]
    win = np.hanning(a.size)
    spec = np.abs(np.fft.rfft(a * win)) ** 2 * 2 * Ts / np.sum(win**2)
    f = np.fft.rfftfreq(a.size, Ts)
    floor = 2 * sigma**2 * Ts * (4 * np.sin(np.pi * f * Ts) ** 2 / Ts**2) ** 2
    edges = fmin * 2.0 ** (np.arange(0, 64) / bands_per_octave)
    edges = edges[edges <= fmax]
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (f >= lo) & (f < hi)
        if sel.any() and spec[sel].sum() < snr * floor[sel].sum():
            return float(lo)
    return float(fmax)
