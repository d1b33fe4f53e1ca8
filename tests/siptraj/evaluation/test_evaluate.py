"""The prefixes the verdicts judge the modes after (the smoothed history: the points the model was
given, never padding), and the feasible output's projection after the state."""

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


class _StateSplit:
    """The arrays feasible_after_state reads: straight drives at 10 m/s along +x, no acceleration."""

    def __init__(self, n):
        hist = np.zeros((n, 1, 20, 18), np.float32)
        self.arrays = {
            "agent_pos": np.zeros((n, 1, 2), np.float32),
            "agent_vel": np.tile(np.array([[[10.0, 0.0]]], np.float32), (n, 1, 1)),
            "agent_hist": hist,
            "agent_heading": np.zeros((n, 1), np.float32),
        }
        self.info = [{"agent_class": "vehicle"} for _ in range(n)]


def _modes(n, K=3, T=30):
    t = np.arange(1, T + 1) * 0.1
    pred = np.zeros((n, K, T, 2))
    pred[..., 0] = 10.0 * t
    pred[:, 1, 12, 1] += 0.3  # a 30 cm kink: infeasible (jerk) after the state
    pred[:, 2, :, 0] += 0.4  # a jump at the junction: 4 m/s more than the state's velocity
    return pred


def test_feasible_after_state_projects_what_fails_and_keeps_the_rest():
    from kinprior.feasibility.audit import audit
    from siptraj.evaluation.evaluate import feasible_after_state, state_prefix_of

    sp = _StateSplit(4)
    pred = _modes(4)
    out, info = feasible_after_state(pred, sp, np.arange(4), 0.1, workers=1)
    pre = state_prefix_of(sp, np.arange(4), 0.1)
    for b in range(4):
        assert audit(out[b], 0.1, "vehicle", history_m=pre[b]).strictly_feasible.all()
    np.testing.assert_array_equal(out[:, 0], pred[:, 0])  # the feasible mode is untouched
    assert info["modes"] == 12 and info["feasible_input"] == 4 and info["projected"] == 8 and info["tracked"] == 0
    # the nearest feasible trajectory: the kink is flattened locally, not the whole mode moved
    dev = np.linalg.norm(out[:, 1] - pred[:, 1], axis=-1)
    assert dev.max() < 0.3 and dev[:, :5].max() < 0.05


def test_feasible_after_state_tracks_what_the_solver_does_not_solve(monkeypatch):
    import kinprior.projection.project as projection
    from kinprior.feasibility.audit import audit
    from siptraj.evaluation.evaluate import feasible_after_state, state_prefix_of

    real = projection.project

    def failing(*args, **kwargs):  # a solver that returns its input and reports no success
        r = real(*args, **kwargs)
        r.success[:] = False
        return r

    monkeypatch.setattr(projection, "project", failing)
    sp = _StateSplit(2)
    pred = _modes(2)
    out, info = feasible_after_state(pred, sp, np.arange(2), 0.1, workers=1)
    assert info["projected"] == 0 and info["tracked"] == 4 and info["still_infeasible"] == 0
    pre = state_prefix_of(sp, np.arange(2), 0.1)
    for b in range(2):
        assert audit(out[b], 0.1, "vehicle", history_m=pre[b]).strictly_feasible.all()
