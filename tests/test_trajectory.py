"""Tests of the snap-limited trajectory planner (lpvff.systems.trajectory)."""
from __future__ import annotations

import numpy as np
import pytest
from lpvff.systems.trajectory import Bounds, Trajectory, multi_move, phase_durations, point_to_point

WEIGHTS = np.array([8, 4, 2, 1])          # T = 8 t1 + 4 t2 + 2 t3 + t4
PAPER = Bounds(v=1e-3, a=1e-2, j=0.25, d=20.0)
P_PAPER = 5e-4


def cumulative_trapezoid(y, x):
    """Cumulative trapezoidal integral of samples ``y(x)``, starting at 0."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(x))])


def peaks_from_durations(p, durations, snap):
    """Peak jerk, acceleration, velocity and the distance of the 15-segment profile."""
    t1, t2, t3, t4 = durations
    s1 = t1
    s2 = t1 + t2
    s3 = s1 + s2 + t3
    s4 = s1 + s2 + s3 + t4
    return snap * s1, snap * s1 * s2, snap * s1 * s2 * s3, snap * s1 * s2 * s3 * s4


def random_case(rng):
    bounds = Bounds(v=10 ** rng.uniform(-3, 0.5), a=10 ** rng.uniform(-2, 2),
                    j=10 ** rng.uniform(-1, 4), d=10 ** rng.uniform(0, 6))
    p = 10 ** rng.uniform(-6, 1)
    return p, bounds


def dense_times(traj, per_segment=25):
    """Times covering every segment densely, including both ends of each segment."""
    b = traj.breaks
    frac = np.linspace(0.0, 1.0, per_segment)
    return (b[:-1, None] + np.diff(b)[:, None] * frac[None, :]).ravel()


# ------------------------------------------------------------------ known values
def test_known_values_sampled():
    durations, snap = phase_durations(P_PAPER, PAPER, Ts=1e-3)
    np.testing.assert_allclose(durations, [0.013, 0.027, 0.047, 0.347], rtol=0, atol=1e-15)
    assert durations @ WEIGHTS == pytest.approx(0.653, abs=1e-14)
    assert round(snap, 4) == 19.2308
    assert snap == pytest.approx(P_PAPER / (0.013 * 0.040 * 0.100 * 0.5), rel=1e-14)


def test_known_values_continuous():
    durations, snap = phase_durations(P_PAPER, PAPER)
    np.testing.assert_allclose(durations, [0.0125, 0.0275, 0.0475, 0.3475], rtol=0, atol=1e-15)
    assert snap == 20.0


def test_known_trajectory_end_state_and_duration():
    traj = point_to_point(P_PAPER, PAPER, Ts=1e-3)
    assert traj.duration == pytest.approx(0.653, abs=1e-12)
    assert traj.breaks.size == 16 and traj.snap.size == 15
    # the planner's exact durations make the move end exactly at rest
    assert traj.states[-1][0] == pytest.approx(P_PAPER, rel=1e-14)
    np.testing.assert_array_equal(traj.states[-1][1:], 0.0)
    snap = phase_durations(P_PAPER, PAPER, Ts=1e-3)[1]
    np.testing.assert_allclose(np.abs(traj.snap[::2]), snap, rtol=1e-15)   # t1 segments
    np.testing.assert_array_equal(traj.snap[1::2], 0.0)                    # t2, t3, t4 segments


def test_all_bounds_active_total_time():
    T = phase_durations(P_PAPER, PAPER)[0] @ WEIGHTS
    b = PAPER
    assert T == pytest.approx(P_PAPER / b.v + b.v / b.a + b.a / b.j + b.j / b.d, rel=1e-14)

    rng = np.random.default_rng(7)
    n_active = 0
    for _ in range(300):
        p, b = random_case(rng)
        durations, snap = phase_durations(p, b)
        if np.all(durations > 1e-9 * (durations @ WEIGHTS)):
            n_active += 1
            assert durations @ WEIGHTS == pytest.approx(p / b.v + b.v / b.a + b.a / b.j + b.j / b.d, rel=1e-12)
            np.testing.assert_allclose(peaks_from_durations(p, durations, snap), [b.j, b.a, b.v, p], rtol=1e-12)
    assert n_active >= 10


# ------------------------------------------------------------------ random cases
@pytest.mark.parametrize("Ts", [None, 1e-4, 1e-3, 1e-2])
def test_random_moves_respect_bounds_and_hit_end(Ts):
    rng = np.random.default_rng(2023 if Ts is None else int(1 / Ts))
    for _ in range(100):
        p, b = random_case(rng)
        p *= rng.choice([-1.0, 1.0])
        start = rng.uniform(-1, 1)
        t0 = rng.uniform(-1, 1)
        durations, snap = phase_durations(abs(p), b, Ts)
        assert np.all(durations >= 0)
        assert 0 < snap <= b.d * (1 + 1e-12)
        if Ts is None:
            assert snap == pytest.approx(b.d, rel=1e-12)
        else:
            k = durations / Ts
            np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-6)
            # the sampled plan is feasible, so it cannot beat the continuous one
            T_cont = phase_durations(abs(p), b)[0] @ WEIGHTS
            assert durations @ WEIGHTS >= T_cont * (1 - 1e-12)

        traj = point_to_point(p, b, Ts, start=start, t0=t0)
        assert traj.breaks[0] == t0
        assert traj.duration == pytest.approx(durations @ WEIGHTS, rel=1e-12)
        if Ts is not None:
            k = (traj.breaks - t0) / Ts
            np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-6 * max(1.0, k[-1] * 1e-6))
        end = traj.states[-1]
        assert end[0] == pytest.approx(start + p, rel=1e-9, abs=1e-9 * abs(p))
        assert abs(end[1]) <= 1e-9 * b.v
        assert abs(end[2]) <= 1e-9 * b.a
        assert abs(end[3]) <= 1e-9 * b.j

        t = dense_times(traj)
        for side in ("left", "right"):
            R = traj(t, side=side)
            for row, bound in zip(R[1:], (b.v, b.a, b.j, b.d)):
                assert np.max(np.abs(row)) <= bound * (1 + 1e-9)
            # the position moves monotonically from start to end
            assert np.all(np.sign(p) * np.diff(R[0]) >= -1e-14 * (abs(p) + abs(start)))


def test_minimum_time_within_profile_family():
    """No randomly perturbed feasible set of durations is faster than the plan."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        p, b = random_case(rng)
        durations, _ = phase_durations(p, b)
        T = durations @ WEIGHTS
        cand = durations * 10 ** rng.uniform(-0.5, 0.5, (20000, 4))
        cand += T * rng.uniform(0, 0.05, (20000, 4)) * (rng.random((20000, 4)) < 0.3)
        t1, t2, t3, t4 = cand.T
        s1, s2 = t1, t1 + t2
        s3 = s1 + s2 + t3
        s4 = s1 + s2 + s3 + t4
        snap = p / (s1 * s2 * s3 * s4)
        feasible = ((snap <= b.d) & (snap * s1 <= b.j) & (snap * s1 * s2 <= b.a)
                    & (snap * s1 * s2 * s3 <= b.v))
        assert feasible.sum() > 100
        assert np.min(cand[feasible] @ WEIGHTS) >= T * (1 - 1e-12)


def test_bound_not_reached_cases():
    b = Bounds(v=1.0, a=1.0, j=1.0, d=1.0)
    # tiny move: only snap pulses, p = 8 d t1^4
    durations, snap = phase_durations(1e-6, b)
    np.testing.assert_allclose(durations[1:], 0, atol=1e-18)
    assert durations[0] == pytest.approx((1e-6 / 8) ** 0.25, rel=1e-12)
    # velocity bound decides t1 when v is tight: 2 d t1^3 = v, then t4 > 0
    b = Bounds(v=1e-3, a=1.0, j=1.0, d=1.0)
    durations, _ = phase_durations(1.0, b)
    assert durations[0] == pytest.approx((1e-3 / 2) ** (1 / 3), rel=1e-12)
    np.testing.assert_allclose(durations[1:3], 0, atol=1e-15)
    assert durations[3] == pytest.approx(1.0 / 1e-3 - 4 * durations[0], rel=1e-12)
    # acceleration bound decides t1 (d t1^2 = a, so t2 = 0); the velocity bound
    # is not reached, so t4 = 0 and t3 follows from the distance
    b = Bounds(v=1.0, a=1e-2, j=1.0, d=1.0)
    durations, snap = phase_durations(1.0, b)
    assert durations[0] == pytest.approx(0.1, rel=1e-12)
    assert durations[1] == 0.0 and durations[3] == 0.0 and durations[2] > 0
    J, A, V, p = peaks_from_durations(1.0, durations, snap)
    assert (J, A, p) == (pytest.approx(0.1, rel=1e-12), pytest.approx(1e-2, rel=1e-12), pytest.approx(1.0, rel=1e-12))
    assert V < b.v
    # jerk bound reached, acceleration not: t3 = 0, t2 from the velocity bound, t4 > 0
    b = Bounds(v=1e-2, a=10.0, j=1.0, d=100.0)
    durations, snap = phase_durations(10.0, b)
    assert durations[0] == pytest.approx(0.01, rel=1e-12)
    assert durations[1] > 0 and durations[2] == 0.0 and durations[3] > 0
    J, A, V, p = peaks_from_durations(10.0, durations, snap)
    assert (J, V, p) == (pytest.approx(1.0, rel=1e-12), pytest.approx(1e-2, rel=1e-12), pytest.approx(10.0, rel=1e-12))
    assert A < b.a


# ------------------------------------------------------------- consistency
def test_derivatives_match_numerical_integration():
    traj = point_to_point(P_PAPER, PAPER)           # breaks not on the grid below
    T = traj.duration
    t = np.linspace(traj.breaks[0], traj.breaks[-1], 200_001)
    h = t[1] - t[0]
    R = traj(t)
    jumps = np.abs(np.diff(np.concatenate([[0.0], traj.snap, [0.0]]))).sum()
    smax = np.abs(traj.snap).max()
    jmax = np.abs(R[3]).max()
    # trapezoid error bounds: jump (h/2 per unit jump), kink (h^2/8 per unit slope change),
    # smooth part (T h^2 max|f''| / 12)
    tolerances = [T * h**2 * jmax / 12, T * h**2 * smax / 12, h**2 * jumps / 8, h * jumps / 2]
    for lower in range(4):
        integral = R[lower][0] + cumulative_trapezoid(R[lower + 1], t)
        err = np.max(np.abs(integral - R[lower]))
        scale = np.max(np.abs(R[lower]))
        tol = 1.01 * tolerances[lower] + 1e-12 * scale
        assert tol < 1e-2 * scale                      # the check is not vacuous
        assert err <= tol, (lower, err, tol)


def test_exact_jerk_increments_within_segments():
    traj = point_to_point(-3e-3, PAPER, Ts=1e-4)
    frac = np.linspace(0.05, 0.95, 7)
    t = traj.breaks[:-1, None] + np.diff(traj.breaks)[:, None] * frac        # interior points
    jerk = traj(t.ravel())[3].reshape(t.shape)
    np.testing.assert_allclose(np.diff(jerk, axis=1), traj.snap[:, None] * np.diff(t, axis=1),
                               rtol=1e-9, atol=1e-12 * PAPER.j)


def test_continuity_across_breaks_and_snap_jumps():
    traj = point_to_point(P_PAPER, PAPER, Ts=1e-3, start=0.3, t0=2.0)
    inner = traj.breaks[1:-1]
    left = traj(inner, side="left")
    right = traj(inner, side="right")
    scales = np.array([1, PAPER.v, PAPER.a, PAPER.j])[:, None]
    np.testing.assert_allclose(left[:4] / scales, right[:4] / scales, rtol=0, atol=1e-12)
    np.testing.assert_allclose(right[:4].T, traj.states[1:-1], rtol=0, atol=1e-15)
    snap = phase_durations(P_PAPER, PAPER, Ts=1e-3)[1]
    # all four phases are non-zero, so the snap changes by +-snap at every inner break
    np.testing.assert_allclose(np.abs(right[4] - left[4]), snap, rtol=1e-12)


def test_evaluation_outside_scalar_and_sample():
    traj = point_to_point(2e-3, PAPER, Ts=1e-3, start=1.0, t0=0.5)
    before = traj([0.0, 0.5], side="left")
    after = traj([traj.breaks[-1], 10.0], side="right")
    np.testing.assert_array_equal(before[0], 1.0)
    np.testing.assert_array_equal(before[1:], 0.0)
    np.testing.assert_allclose(after[0], 1.002, rtol=1e-12)
    np.testing.assert_array_equal(after[1:], 0.0)
    x = traj(0.6)
    assert x.shape == (5,)
    np.testing.assert_array_equal(x, traj([0.6])[:, 0])
    assert traj(0.6, nderiv=1).shape == (2,)
    assert traj([0.6, 0.7], nderiv=2).shape == (3, 2)
    t, R = traj.sample(1e-3)
    assert t.size == round(traj.duration / 1e-3) + 1
    assert t[0] == traj.breaks[0] and t[-1] == pytest.approx(traj.breaks[-1], abs=1e-12)
    assert R.shape == (5, t.size)
    np.testing.assert_array_equal(R, traj(t))


def test_negative_distance_is_mirrored():
    pos = point_to_point(1e-3, PAPER, Ts=1e-3)
    neg = point_to_point(-1e-3, PAPER, Ts=1e-3, start=1e-3)
    t = dense_times(pos)
    np.testing.assert_array_equal(neg.breaks, pos.breaks)
    Rp, Rn = pos(t), neg(t)
    np.testing.assert_allclose(Rn[0], 1e-3 - Rp[0], rtol=0, atol=1e-18)
    np.testing.assert_allclose(Rn[1:], -Rp[1:], rtol=0, atol=1e-15)


def test_zero_length_segments_are_harmless():
    # a general Trajectory with a duplicated break: evaluation ignores the empty piece
    traj = Trajectory(breaks=[0.0, 1.0, 1.0, 2.0], snap=[1.0, 5.0, -1.0])
    assert traj(1.0, side="right")[4] == -1.0
    assert traj(1.0, side="left")[4] == 1.0
    np.testing.assert_allclose(traj.states[1], traj.states[2])
    # snap +1 for 1 s then -1 for 1 s: j = 0, a = 1, v = 1, r = 7/12
    np.testing.assert_allclose(traj.states[-1], [7 / 12, 1.0, 1.0, 0.0], rtol=1e-15, atol=1e-15)
    # short move: t2 = t3 = t4 = 0 are dropped, the profile still ends at rest
    short = point_to_point(1e-9, PAPER, Ts=1e-3)
    assert short.snap.size == 8
    assert np.all(np.diff(short.breaks) > 0)
    assert short.states[-1][0] == pytest.approx(1e-9, rel=1e-9)


# ------------------------------------------------------------------ multi moves
def test_multi_move_there_and_back():
    Ts, dwell, t0 = 1e-3, 0.1005, 3.25
    traj = multi_move([0.2, 0.2 + 5e-4, 0.2], PAPER, Ts=Ts, dwell=dwell, t0=t0)
    k = (traj.breaks - t0) / Ts
    np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-6)
    n_dwell = 101                                   # 0.1005 s rounded up to samples
    move = point_to_point(5e-4, PAPER, Ts=Ts)
    n_move = round(move.duration / Ts)
    assert round(traj.duration / Ts) == 3 * n_dwell + 2 * n_move
    assert traj.states[-1][0] == pytest.approx(0.2, abs=1e-15)
    np.testing.assert_array_equal(traj.states[-1][1:], 0.0)      # exactly at rest

    # rests: constant position, zero derivatives, on the three dwell intervals
    starts = [0, n_dwell + n_move, 2 * n_dwell + 2 * n_move]
    positions = [0.2, 0.2 + 5e-4, 0.2]
    for s, r in zip(starts, positions):
        t = t0 + Ts * np.linspace(s, s + n_dwell, 50)
        # closed rest interval: right limits at its start, left limits at its end
        R = np.hstack([traj(t[:-1], side="right"), traj(t[1:], side="left")])
        np.testing.assert_allclose(R[0], r, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(R[1:], 0.0)
    # the motion starts right after the first rest and is the single move shifted in time
    t = move.breaks[0] + dense_times(move)
    np.testing.assert_allclose(traj(t0 + n_dwell * Ts + t)[1:], move(t)[1:], rtol=0, atol=1e-12)
    moving = np.flatnonzero(traj.snap != 0)
    assert traj.breaks[moving[0]] == pytest.approx(t0 + n_dwell * Ts, abs=1e-12)


def test_multi_move_continuous_and_repeated_waypoint():
    traj = multi_move([0.0, 1e-3, 1e-3, -2e-3], PAPER, dwell=0.05)
    T1 = phase_durations(1e-3, PAPER)[0] @ WEIGHTS
    T2 = phase_durations(3e-3, PAPER)[0] @ WEIGHTS
    assert traj.duration == pytest.approx(4 * 0.05 + T1 + T2, rel=1e-12)
    assert traj.states[-1][0] == pytest.approx(-2e-3, abs=1e-15)
    t = dense_times(traj)
    R = traj(t)
    for row, bound in zip(R[1:], (PAPER.v, PAPER.a, PAPER.j, PAPER.d)):
        assert np.max(np.abs(row)) <= bound * (1 + 1e-9)


def test_multi_move_no_drift_on_long_sequences():
    Ts = 1e-4
    rng = np.random.default_rng(5)
    w = np.cumsum(rng.uniform(-1e-2, 1e-2, 60))
    traj = multi_move(w, PAPER, Ts=Ts, dwell=0.01234, t0=1e3)
    k = (traj.breaks - 1e3) / Ts
    np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-3)
    assert traj.states[-1][0] == pytest.approx(w[-1], abs=1e-12)


# ------------------------------------------------------------------- bad input
@pytest.mark.parametrize("field", ["v", "a", "j", "d"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_bounds_must_be_positive(field, value):
    kwargs = dict(v=1.0, a=1.0, j=1.0, d=1.0)
    kwargs[field] = value
    with pytest.raises(ValueError, match=rf"bound Bounds\.{field} must be a positive"):
        Bounds(**kwargs)


def test_bad_distance_and_sample_time():
    with pytest.raises(ValueError, match="distance must be non-zero"):
        point_to_point(0.0, PAPER)
    with pytest.raises(ValueError, match="distance must be a positive"):
        phase_durations(0.0, PAPER)
    with pytest.raises(ValueError, match="distance must be a positive"):
        phase_durations(-1.0, PAPER)
    with pytest.raises(ValueError, match="distance must be a finite"):
        point_to_point(float("nan"), PAPER)
    for Ts in (0.0, -1e-3, float("nan")):
        with pytest.raises(ValueError, match="sample time Ts must be a positive"):
            phase_durations(1e-3, PAPER, Ts=Ts)
        with pytest.raises(ValueError, match="sample time Ts must be a positive"):
            point_to_point(1e-3, PAPER, Ts=Ts)
        with pytest.raises(ValueError, match="sample time Ts must be a positive"):
            multi_move([0, 1e-3], PAPER, Ts=Ts)
    with pytest.raises(ValueError, match="sample time Ts must be a positive"):
        point_to_point(1e-3, PAPER).sample(0.0)


def test_bad_multi_move_and_evaluation_input():
    with pytest.raises(ValueError, match="dwell must be non-negative"):
        multi_move([0, 1e-3], PAPER, dwell=-0.1)
    with pytest.raises(ValueError, match="at least two"):
        multi_move([0.0], PAPER)
    with pytest.raises(ValueError, match="bounds must be a Bounds"):
        point_to_point(1e-3, (1, 1, 1, 1))
    traj = point_to_point(1e-3, PAPER)
    with pytest.raises(ValueError, match="side must be"):
        traj(0.1, side="middle")
    with pytest.raises(ValueError, match="nderiv must be"):
        traj(0.1, nderiv=5)
    with pytest.raises(ValueError, match="non-decreasing"):
        Trajectory(breaks=[0.0, 2.0, 1.0], snap=[1.0, 1.0])
    with pytest.raises(ValueError, match="len\\(snap\\)"):
        Trajectory(breaks=[0.0, 1.0], snap=[1.0, 1.0])
    with pytest.raises(ValueError, match="durations must equal"):
        Trajectory(breaks=[0.0, 1.0, 2.0], snap=[1.0, -1.0], durations=[1.0, 1.1])


def test_states_without_exact_durations_agree():
    """Rebuilding from breaks alone (durations = diff(breaks)) gives the same states to round-off."""
    traj = point_to_point(P_PAPER, PAPER, Ts=1e-3, t0=100.0)
    plain = Trajectory(breaks=traj.breaks, snap=traj.snap, initial=traj.initial)
    scales = np.array([P_PAPER, PAPER.v, PAPER.a, PAPER.j])
    np.testing.assert_allclose(plain.states / scales, traj.states / scales, rtol=0, atol=1e-9)
