"""Double integral and derivatives of sampled signals."""
import numpy as np
import pytest

from lpvff import signals


def test_double_integral_is_fourth_order():
    errs = []
    for n in (501, 1001):
        t = np.linspace(0, 2, n)
        u = np.sin(3 * t) + t**2
        exact = -np.sin(3 * t) / 9 + t / 3 + t**4 / 12
        errs.append(np.max(np.abs(signals.double_integral(t, u) - exact)))
    assert errs[0] / errs[1] > 12          # ~16 for fourth order
    assert errs[1] < 1e-10


def test_double_integral_starts_at_zero_with_zero_slope():
    t = np.linspace(0, 1, 101)
    w = signals.double_integral(t, np.ones_like(t))
    assert w[0] == 0.0 and np.allclose(w, t**2 / 2, atol=1e-14)


def test_second_derivative_of_a_cubic_is_exact_inside():
    t = np.linspace(0, 1, 201)
    d2 = signals.second_derivative(t, t**3)
    assert np.allclose(d2, 6 * t, atol=1e-8)


def test_lowpass_rejects_cutoff_above_nyquist():
    t = np.linspace(0, 1, 1001)
    with pytest.raises(ValueError, match="Nyquist"):
        signals.lowpass(t, t, 600.0)


def test_lowpass_equals_scipys_sosfiltfilt_bit_for_bit():
    """lowpass caches the design and its initial state; the filtering is scipy's sosfiltfilt."""
    from scipy import signal as sps

    from lpvff.signals import lowpass

    rng = np.random.default_rng(4)
    for n in (50, 3000, 100_001):
        t = np.arange(n) * 1e-3
        x = np.cumsum(rng.standard_normal(n))
        for cutoff, order in ((10.0, 4), (123.0, 2), (3.3, 6)):
            sos = sps.butter(order, cutoff, fs=1e3, output="sos")
            np.testing.assert_array_equal(lowpass(t, x, cutoff, order), sps.sosfiltfilt(sos, x))


def test_a_matrix_is_processed_column_by_column_bit_for_bit():
    """The signal operations take a matrix of signals in its columns (the estimator sends every
    basis column of a force-placed term through them at once): each column as it would be alone."""
    rng = np.random.default_rng(7)
    t = np.arange(2000) * 1e-3
    A = np.cumsum(rng.standard_normal((t.size, 5)), axis=0)
    ops = [lambda x: signals.lowpass(t, x, 20.0), lambda x: signals.lowpass(t, x, 40.0, 8, "cheby1"),
           lambda x: signals.integral(t, x), lambda x: signals.single_integral(t, x),
           lambda x: signals.double_integral(t, x)]
    for op in ops:
        np.testing.assert_array_equal(op(A), np.column_stack([op(A[:, j]) for j in range(A.shape[1])]))
    assert signals.lowpass(t, np.zeros((t.size, 0)), 20.0).shape == (t.size, 0)


def test_advance_is_exact_for_a_cubic_and_holds_the_ends():
    """signals.advance (the one shift of samples): a cubic spline reproduces a cubic, so inside the
    record x(t + d) is exact; beyond its end the last sample is held; a negative delay retards; the
    columns of a 2-D signal are shifted independently."""
    t = np.linspace(0, 1, 101)
    x = 2 * t**3 - t**2 + 0.5 * t - 0.1
    d = 0.0237                                    # not a multiple of the 0.01 s sample time
    inside = t + d <= 1
    exact = 2 * (t + d) ** 3 - (t + d) ** 2 + 0.5 * (t + d) - 0.1
    assert np.allclose(signals.advance(t, x, d)[inside], exact[inside], rtol=0, atol=1e-12)
    assert np.allclose(signals.advance(t, x, d)[~inside], x[-1], rtol=0, atol=1e-12)
    back, late = signals.advance(t, x, -d), t >= d
    assert np.allclose(back[late], (2 * (t - d) ** 3 - (t - d) ** 2 + 0.5 * (t - d) - 0.1)[late], atol=1e-12)
    both = signals.advance(t, np.column_stack([x, np.sin(5 * t)]), d)
    assert np.array_equal(both[:, 0], signals.advance(t, x, d))
    assert np.allclose(both[:, 1], signals.advance(t, np.sin(5 * t), d), rtol=0, atol=1e-15)
    assert np.array_equal(signals.advance(t, x, 0.0), x)


def test_smoothed_speed_of_a_ramp_is_its_slope_and_causal_lowpass_is_the_first_order_step():
    """smoothed_speed: a ramp's moving average moves at the ramp's slope; causal_lowpass: the
    response to a unit step from rest is 1 - p^(k+1) with p = exp(-2 pi f Ts) (the recursion
    y_k = p y_(k-1) + (1 - p) x_k, in closed form)."""
    t = np.arange(500) * 1e-3
    np.testing.assert_allclose(signals.smoothed_speed(t, 0.3 * t, 0.01), 0.3, rtol=1e-9)
    x = np.r_[0.0, np.ones(t.size - 1)]
    p = np.exp(-2 * np.pi * 5.0 * 1e-3)
    k = np.arange(t.size)
    expected = np.where(k > 0, 1 - p ** k, 0.0)
    np.testing.assert_allclose(signals.causal_lowpass(t, x, 5.0), expected, atol=1e-12)
    D = signals.derivative(t, np.column_stack([t**2, t**3]), 1)
    np.testing.assert_allclose(D[5:-5], np.column_stack([2 * t, 3 * t**2])[5:-5], atol=1e-6)


# ------------------------------------------------------------------ held steps of a force
def _stepping_force(n=4001, Ts=1e-3):
    """sin(2 pi t) plus steps of +-0.3 at grid instants, the right limit recorded at each (what a
    drive's hold or a simulator's sampling of a switching force gives), and its exact double integral."""
    t = Ts * np.arange(n)
    at = np.array([400, 1150, 1900, 2600, 3350])
    size = np.array([0.3, -0.3, 0.3, -0.3, 0.3])
    u = np.sin(2 * np.pi * t)
    exact = t / (2 * np.pi) - np.sin(2 * np.pi * t) / (2 * np.pi) ** 2
    for k, a in zip(at, size):
        u[k:] += a
        exact[k:] += a * (t[k:] - t[k]) ** 2 / 2
    return t, u, exact, at


def _stepping_force_integral(t, at):
    v = (1 - np.cos(2 * np.pi * t)) / (2 * np.pi)
    for k, a in zip(at, [0.3, -0.3, 0.3, -0.3, 0.3]):
        v[k:] += a * (t[k:] - t[k])
    return v


def test_held_steps_are_found_and_integrated_with_their_left_limit():
    t, u, exact, at = _stepping_force()
    found = signals.held_steps(u)
    np.testing.assert_array_equal(found, at)
    trap = np.max(np.abs(signals.double_integral(t, u) - exact))
    held = np.max(np.abs(signals.double_integral(t, u, found) - exact))
    # the trapezoid adds Ts/2 of each step to the momentum: a ramp in w; the left limit removes it
    assert trap > 1e-4
    assert held < 1e-3 * trap
    v = _stepping_force_integral(t, at)
    one = np.max(np.abs(signals.single_integral(t, u, found) - v))
    assert one < 1e-3 * np.max(np.abs(signals.single_integral(t, u) - v))


def test_a_smooth_noisy_force_a_kink_and_a_spike_are_not_held_steps():
    t = 1e-3 * np.arange(5000)
    rng = np.random.default_rng(3)
    noisy = np.sin(2 * np.pi * t) + 1e-3 * rng.standard_normal(t.size)
    assert signals.held_steps(noisy).size <= 2          # noise at 1e-3 of the range: (almost) never
    kink = np.abs(t - 2.5005)
    assert signals.held_steps(kink).size == 0
    spike = np.sin(2 * np.pi * t)
    spike[2000] += 0.5
    assert signals.held_steps(spike).size == 0
    # no steps: the integral is the trapezoid's, bit for bit
    np.testing.assert_array_equal(signals.double_integral(t, noisy, signals.held_steps(kink)),
                                  signals.double_integral(t, noisy))


def test_a_held_pulse_integrates_as_the_drive_applies_it():
    """A zero-order-hold pulse (the value at each sample applied until the next): the held-step rule
    integrates it as held, to the Euler-Maclaurin term's Ts^2 |step| / 12 at each edge."""
    Ts = 1e-3
    t = Ts * np.arange(3000)
    u = np.zeros(t.size)
    u[1000:1800] = 2.0
    exact = np.zeros(t.size)
    inside = (t >= t[1000])
    exact[inside] = 2.0 * (t[inside] - t[1000]) ** 2 / 2
    after = t >= t[1800]
    exact[after] -= 2.0 * (t[after] - t[1800]) ** 2 / 2
    found = signals.held_steps(u)
    np.testing.assert_array_equal(found, [1000, 1800])
    assert np.max(np.abs(signals.double_integral(t, u, found) - exact)) < 2 * Ts**2 * 2.0 / 12 * 2
    assert np.max(np.abs(signals.double_integral(t, u) - exact)) > 100 * Ts**2
