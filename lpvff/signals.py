"""Signal operations on sampled records: the double integral w and the regressors psi_i y.

``w = iint u dt^2`` (paper eq. 12) is two cumulative trapezoidal integrals with
the Euler-Maclaurin end correction, which makes each of them fourth-order
accurate for a smooth force (the trapezoid's error telescopes to
``-Ts^2/12 (f'(t) - f'(0))``):

    w'(t) = trapz_0^t u  - Ts^2/12 (u'(t) - u'(0))
    w(t)  = trapz_0^t w' - Ts^2/12 (u(t) - u(0)),        w(0) = w'(0) = 0.

Derivatives of the output use central differences, optionally after a zero-phase
Butterworth low-pass (paper Remark 7: under noise the output has to be smoothed
before it is differentiated).
"""
from __future__ import annotations

import numpy as np


def sample_time(t) -> float:
    t = np.asarray(t, dtype=float)
    return float((t[-1] - t[0]) / (t.size - 1))


def double_integral(t, u) -> np.ndarray:
    """``w(t_k) = int_0^t_k int_0^s u`` with ``w(t_0) = w'(t_0) = 0`` (fourth order for smooth u)."""
    u = np.asarray(u, dtype=float)
    Ts = sample_time(t)
    c = Ts**2 / 12
    # in place, in the order of  wd = integral(u) - c (du - du[0]),  w = integral(wd) - c (u - u[0])
    du = np.gradient(u, Ts, edge_order=2)
    du -= du[0]
    du *= c
    wd = integral(t, u)
    wd -= du
    w = integral(t, wd)
    del wd
    np.subtract(u, u[0], out=du)
    du *= c
    w -= du
    return w


def integral(t, y) -> np.ndarray:
    """Cumulative trapezoidal integral ``int_0^t y`` starting at zero."""
    y = np.asarray(y, dtype=float)
    Ts = sample_time(t)
    out = np.empty(y.size)
    out[0] = 0.0
    step = out[1:]                       # Ts (y_k + y_k+1) / 2, in place, then its running sum
    np.add(y[:-1], y[1:], out=step)
    np.multiply(Ts, step, out=step)
    step /= 2
    np.cumsum(step, out=step)
    return out


def lowpass(t, x, cutoff: float | None, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass (``filtfilt`` on second-order sections); None: unchanged."""
    x = np.asarray(x, dtype=float)
    if cutoff is None:
        return x
    fs = 1 / sample_time(t)
    if not 0 < cutoff < fs / 2:
        raise ValueError(f"cutoff {cutoff:g} Hz must lie between 0 and the Nyquist frequency {fs / 2:g} Hz")
    # scipy.signal takes about 1 s to import: only the commands that filter pay for it
    from scipy import signal

    sos = signal.butter(order, cutoff, fs=fs, output="sos")
    return signal.sosfiltfilt(sos, x)


def derivative(t, x, order: int = 1) -> np.ndarray:
    """``d^order x / dt^order`` by repeated second-order central differences (one-sided at the ends)."""
    x = np.asarray(x, dtype=float)
    Ts = sample_time(t)
    for _ in range(order):
        x = np.gradient(x, Ts, edge_order=2)
    return x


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
