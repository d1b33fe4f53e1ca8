import numpy as np
import pytest

from kinprior.core.limits import comfort_limits, default_limits
from kinprior.dynamics.lqr import LQRPathTracker, resample_path
from kinprior.dynamics.models import (
    State,
    bicycle_step,
    inverse_bicycle,
    inverse_bicycle_from_positions,
    rollout_bicycle,
    rollout_ca,
    rollout_ctra,
    rollout_ctrv,
    rollout_cv,
    rollout_unicycle,
)
from kinprior.feasibility.audit import audit

DT = 0.1


@pytest.mark.parametrize("batch", [(), (3,), (2, 4)], ids=["single", "agents", "agents_x_modes"])
def test_bicycle_inverse_round_trip(batch):
    rng = np.random.default_rng(1)
    s0 = np.concatenate([rng.normal(size=batch + (3,)), rng.uniform(2, 15, batch + (1,))], -1)
    u = np.stack([rng.uniform(-1, 1, batch + (40,)), rng.uniform(-0.3, 0.3, batch + (40,))], -1)
    states = rollout_bicycle(s0, u, DT, 2.7)
    assert states.shape == batch + (41, 4)
    np.testing.assert_allclose(inverse_bicycle(states, DT, 2.7), u, atol=1e-9)


def test_bicycle_constant_steering_is_a_circle():
    delta, L, v = 0.2, 2.7, 8.0
    states = rollout_bicycle(np.array([0, 0, 0, v]), np.tile([0.0, delta], (100, 1)), DT, L)
    R = L / np.tan(delta)
    centre = np.array([0.0, R])
    np.testing.assert_allclose(np.linalg.norm(states[:, :2] - centre, axis=1), R, rtol=1e-7)


def test_inverse_from_positions_matches_controls():
    u = np.tile([0.5, 0.1], (50, 1))
    states = rollout_bicycle(np.array([0, 0, 0.3, 10.0]), u, DT, 2.7)
    est = inverse_bicycle_from_positions(states[:, :2], DT, 2.7)
    np.testing.assert_allclose(est, u[1:], atol=1e-3)


def test_closed_forms():
    p = rollout_cv(np.zeros(2), np.array([1.0, 2.0]), 10, DT)
    np.testing.assert_allclose(p[-1], [1.0, 2.0])
    p = rollout_ca(np.zeros((3, 2)), np.zeros((3, 2)), np.ones((3, 2)), 10, DT)
    np.testing.assert_allclose(p[:, -1], 0.5)
    s = rollout_ctrv(np.array([0, 0, 0, 5.0]), 0.5, 40, DT)  # circle radius 10
    np.testing.assert_allclose(np.linalg.norm(s[:, :2] - [0, 10.0], axis=1), 10.0, rtol=1e-8)
    s = rollout_ctra(np.array([0, 0, 0, 5.0]), 1.0, 0.0, 20, DT)
    np.testing.assert_allclose(s[-1, State.X], 5 * 2 + 0.5 * 4, rtol=1e-12)
    u = rollout_unicycle(np.zeros(4), np.tile([1.0, 0.0], (10, 1)), DT)
    assert u[-1, State.V] == pytest.approx(1.0)


def test_bicycle_step_is_the_rollouts_step_to_the_bit():
    """The LQR tracker's fast step against rollout_bicycle's one-step rollout, on states and
    controls the tracker never sees (reversing, standing, full lock, large headings)."""
    rng = np.random.default_rng(7)
    n = 500
    state = np.stack(
        [rng.normal(0, 100, n), rng.normal(0, 100, n), rng.uniform(-10, 10, n), rng.uniform(-5, 40, n)], -1
    )
    state[:10, 3] = 0.0
    accel = rng.normal(0, 4, n)
    steer = rng.uniform(-0.7, 0.7, n)
    for dt_s, L, substeps in ((0.1, 2.8, 4), (0.5, 1.1, 2), (0.04, 3.5, 1)):
        want = rollout_bicycle(state, np.stack([accel, steer], -1)[:, None], dt_s, L, substeps)[:, -1]
        got = bicycle_step(state, accel, steer, dt_s, L, substeps)
        assert got.shape == (n, 4)
        assert np.array_equal(got, want)


def test_bicycle_step_on_a_circle():
    """Constant speed and steering: the rear axle moves on the circle of radius L / tan(delta),
    turning by v tan(delta) / L dt (closed form, RK4 error far below 1e-9 m over one step)."""
    L, v, delta, dt_s = 2.7, 12.0, 0.15, 0.1
    got = bicycle_step(np.array([[0.0, 0.0, 0.0, v]]), np.zeros(1), np.full(1, delta), dt_s, L)[0]
    R = L / np.tan(delta)
    phi = v * dt_s / R
    assert got == pytest.approx([R * np.sin(phi), R * (1 - np.cos(phi)), phi, v], abs=1e-9)


def test_bad_arguments():
    with pytest.raises(ValueError, match="dt_s"):
        rollout_bicycle(np.zeros(4), np.zeros((3, 2)), 0.0, 2.7)
    with pytest.raises(ValueError, match="wheelbase"):
        rollout_bicycle(np.zeros(4), np.zeros((3, 2)), 0.1, -1.0)
    with pytest.raises(ValueError, match="batch shape"):
        rollout_bicycle(np.zeros((2, 4)), np.zeros((3, 5, 2)), 0.1, 2.7)


def turn_path():
    s = np.linspace(0, 30, 61)
    th = np.linspace(0, np.pi / 2, 50)
    path = np.concatenate(
        [
            np.stack([s, np.zeros_like(s)], -1),
            np.stack([30 + 15 * np.sin(th), 15 - 15 * np.cos(th)], -1),
            np.stack([np.full(40, 45.0), 15 + np.linspace(0.5, 40, 40)], -1),
        ]
    )
    return resample_path(path, 0.5)


def test_lqr_tracker_follows_a_turn_within_limits():
    lim = comfort_limits("vehicle")
    tracker = LQRPathTracker(lim, DT)
    P = turn_path()
    res = tracker.track(np.stack([P, P]), np.array([7.0, 5.0]), np.array([[0, 1.0, 0.1, 7.0], [0, -0.5, 0, 3.0]]), 110)
    assert np.abs(res.lateral_error_m[:, 30:]).max() < 0.5
    assert abs(res.states[1, -1, State.V] - 5.0) < 0.2
    assert audit(res.states[..., :2], DT, lim).feasible.all()


def test_lqr_saturates_when_the_reference_is_impossible():
    """Too fast for the corner: the tracker leaves the path rather than the limits."""
    lim = comfort_limits("vehicle")
    P = turn_path()
    res = LQRPathTracker(lim, DT).track(P[None], np.array([15.0]), np.array([[0, 0, 0, 15.0]]), 100)
    assert np.abs(res.lateral_error_m).max() > 2.0
    assert audit(res.states[..., :2], DT, lim).feasible.all()
    assert audit(res.states[..., :2], DT, default_limits("vehicle")).feasible.all()
