"""The "after the smoothed history" prefix: the points the model was given, never padding."""

from pathlib import Path

import numpy as np

from siptraj.data.dataset import Split
from siptraj.evaluation.evaluate import smoothed_history_prefix

DT = 0.1


def _split(observed_last3: bool) -> Split:
    T_h, C = 5, 16
    hist = np.zeros((1, 1, T_h, C), np.float32)
    t = np.arange(T_h) - (T_h - 1)
    hist[0, 0, :, 0] = 2.0 * t * DT  # x at 2 m/s, ending at the origin
    hist[0, 0, :, 2] = 2.0  # vx
    mask = np.ones((1, 1, T_h), bool)
    if not observed_last3:
        mask[0, 0, -2] = False
        hist[0, 0, -2, :2] = 0.0  # padding, not a position
    arrays = {
        "agent_hist": hist,
        "agent_mask": mask,
        "agent_pos": np.zeros((1, 1, 2), np.float32),
        "agent_vel": np.array([[[2.0, 0.0]]], np.float32),
    }
    return Split(Path("."), arrays, np.zeros((1, 1, 1, 1), np.uint8), np.zeros(1, np.int64), [{}])


def test_observed_history_is_used_as_it_is():
    h = smoothed_history_prefix(_split(True), np.array([0]), DT)
    np.testing.assert_allclose(h[0, :, 0], [-0.4, -0.2, 0.0], atol=1e-6)


def test_an_unobserved_step_is_replaced_by_the_state_s_implied_points():
    h = smoothed_history_prefix(_split(False), np.array([0]), DT)
    # p - v dt - (v - a dt) dt, p - v dt, p with v = 2 m/s, a = 0
    np.testing.assert_allclose(h[0, :, 0], [-0.4, -0.2, 0.0], atol=1e-6)
    assert not np.allclose(_split(False).arrays["agent_hist"][0, 0, -3:, 0], h[0, :, 0])
