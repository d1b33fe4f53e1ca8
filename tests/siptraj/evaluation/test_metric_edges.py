"""Edge cases of the metrics and baselines, each against a value computed by hand here.

Each case is one where a plausible bug gives another number: the top-k cut off by one, the mask
ignored in the mean, the nuScenes miss taken at the final instead of the maximum error, the miss
threshold's side, the constant-velocity baseline divided by the wrong count, the probabilities of
a submission dropped, the sign of the acceleration in the state's prefix.
"""

from __future__ import annotations

import numpy as np
import pytest

from siptraj.evaluation.metrics import av2_metrics, nuscenes_metrics, prediction_metrics


def _offset_modes(offsets_m: np.ndarray, T: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth x = 1..T on the x axis; mode k the same shifted by offsets_m[k] in y."""
    gt = np.zeros((1, T, 2))
    gt[0, :, 0] = np.arange(1, T + 1)
    pred = np.repeat(gt[:, None], len(offsets_m), 1).copy()
    pred[0, :, :, 1] += np.asarray(offsets_m, float)[:, None]
    return pred, gt


def test_the_sixth_most_probable_mode_is_best_mADE5_does_not_see_it():
    # probabilities strictly decreasing in this order: 3, 8, 1, 0, 9, [5], 2, 4, 6, 7
    rank = [3, 8, 1, 0, 9, 5, 2, 4, 6, 7]
    prob = np.zeros((1, 10))
    prob[0, rank] = np.linspace(0.2, 0.02, 10)
    offsets = np.full(10, 9.0)
    offsets[rank[:5]] = [4.0, 3.0, 5.0, 6.0, 2.0]  # the top five: best 2.0 (mode 9)
    offsets[5] = 0.25  # the sixth most probable: the best of all
    pred, gt = _offset_modes(offsets)
    m = prediction_metrics(pred, prob / prob.sum(), gt)
    assert m["mADE5"][0] == pytest.approx(2.0)  # over the top six it would be 0.25
    assert m["mADE10"][0] == pytest.approx(0.25) and m["mFDE10"][0] == pytest.approx(0.25)
    assert m["mFDE1"][0] == pytest.approx(4.0)  # mode 3
    n = nuscenes_metrics(pred, prob / prob.sum(), gt, ks=(5, 10))
    assert n["MinADE_5"][0] == pytest.approx(2.0) and n["MinADE_10"][0] == pytest.approx(0.25)
    a = av2_metrics(pred, prob / prob.sum(), gt)  # K = 6 takes it
    assert a["minADE"][0] == pytest.approx(0.25)


def test_masked_ade_skips_an_invalid_middle_step_and_fde_takes_the_last_valid():
    gt = np.zeros((1, 3, 2))
    pred = np.zeros((1, 1, 3, 2))
    pred[0, 0, :, 0] = [1.0, 100.0, 3.0]  # errors 1, 100, 3
    mid_invalid = np.array([[True, False, True]])
    m = prediction_metrics(pred, np.ones((1, 1)), gt, mid_invalid)
    assert m["mADE10"][0] == pytest.approx(2.0)  # (1 + 3) / 2; with the mask ignored 104 / 3
    assert m["mFDE10"][0] == pytest.approx(3.0)
    last_invalid = np.array([[True, True, False]])
    m = prediction_metrics(pred, np.ones((1, 1)), gt, last_invalid)
    assert m["mADE10"][0] == pytest.approx(50.5) and m["mFDE10"][0] == pytest.approx(100.0)
    n = nuscenes_metrics(pred, np.ones((1, 1)), gt, mid_invalid, ks=(1,))
    assert n["MinADE_1"][0] == pytest.approx(2.0)
    # the maximum error is over valid steps only: 3 (>= 2, a miss), never the invalid 100
    assert n["MissRateTopK_2_1"][0] == 1.0
    gt_far = gt.copy()
    gt_far[0, 1] = [100.0, 0.0]  # the invalid step's ground truth is garbage: no effect
    assert prediction_metrics(pred, np.ones((1, 1)), gt_far, mid_invalid)["mADE10"][0] == pytest.approx(2.0)


def test_nuscenes_miss_is_by_the_maximum_error_not_the_final_one():
    gt = np.zeros((1, 4, 2))
    pred = np.zeros((1, 1, 4, 2))
    pred[0, 0, :, 1] = [0.5, 2.5, 1.0, 1.0]  # final error 1 m < 2, maximum 2.5 m >= 2
    n = nuscenes_metrics(pred, np.ones((1, 1)), gt, ks=(1,))
    assert n["MinFDE_1"][0] == pytest.approx(1.0)
    assert n["MissRateTopK_2_1"][0] == 1.0
    assert prediction_metrics(pred, np.ones((1, 1)), gt)["MR"][0] == 0.0  # project MR: by final error
    assert av2_metrics(pred, np.ones((1, 1)), gt)["MR"][0] == 0.0


def test_miss_threshold_at_exactly_2_m():
    """Project and Argoverse: a miss is an error > 2 m (2.0 exactly is a hit); nuScenes (the
    devkit's ``>=``): a maximum error of exactly 2.0 m is a miss. 2.0 is exact in binary."""
    gt = np.zeros((1, 3, 2))
    pred = np.zeros((1, 1, 3, 2))
    pred[0, 0, -1] = [2.0, 0.0]
    one = np.ones((1, 1))
    assert prediction_metrics(pred, one, gt)["mFDE10"][0] == 2.0
    assert prediction_metrics(pred, one, gt)["MR"][0] == 0.0
    assert av2_metrics(pred, one, gt)["MR"][0] == 0.0
    assert nuscenes_metrics(pred, one, gt, ks=(1,))["MissRateTopK_2_1"][0] == 1.0
    pred[0, 0, -1] = [np.nextafter(2.0, 3.0), 0.0]
    assert prediction_metrics(pred, one, gt)["MR"][0] == 1.0 and av2_metrics(pred, one, gt)["MR"][0] == 1.0
    pred[0, 0, -1] = [np.nextafter(2.0, 1.0), 0.0]
    assert nuscenes_metrics(pred, one, gt, ks=(1,))["MissRateTopK_2_1"][0] == 0.0


class _FakeSplit:
    """Stands in for a split: constant_velocity_mean reads it only through raw_target_history."""

    def __init__(self, raw_hist: np.ndarray) -> None:
        self.raw = raw_hist


def test_argoverse_constant_velocity_baseline_by_hand(monkeypatch):
    """Argoverse's baseline: the mean velocity over the observed window, (p_last - p_first) /
    (T_h - 1) per step, continued from the last point. History x = 0, 1, 4, 9 (accelerating):
    mean step 3 m, so the future is 12, 15, 18 (not the last step's 5 m: 14, 19, 24)."""
    import siptraj.evaluation.baselines as bl

    hist = np.zeros((1, 4, 2))
    hist[0, :, 0] = [0.0, 1.0, 4.0, 9.0]
    hist[0, :, 1] = [0.0, 0.5, 1.0, 1.5]  # 0.5 m per step across
    monkeypatch.setattr(bl, "raw_target_history", lambda split: split.raw)
    traj, prob = bl.constant_velocity_mean(_FakeSplit(hist), n_modes=6, future_steps=3)
    assert traj.shape == (1, 6, 3, 2) and prob.shape == (1, 6)
    np.testing.assert_allclose(traj[0, 0, :, 0], [12.0, 15.0, 18.0])
    np.testing.assert_allclose(traj[0, 0, :, 1], [2.0, 2.5, 3.0])
    assert np.all(traj[0] == traj[0, :1])  # K identical modes
    assert prob[0].tolist() == [1.0, 0, 0, 0, 0, 0]


def test_av2_submission_reader_keeps_each_modes_probability(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    from kinprior.io.predictions import read_predictions

    probs = [0.05, 0.6, 0.1, 0.25]
    table = pa.table(
        {
            "scenario_id": ["s1"] * 3 + ["s2"],
            "track_id": ["a"] * 3 + ["b"],
            "probability": probs,
            "predicted_trajectory_x": [list(np.arange(60) * (k + 1.0)) for k in range(4)],
            "predicted_trajectory_y": [[float(k)] * 60 for k in range(4)],
        }
    )
    pq.write_table(table, tmp_path / "sub.parquet")
    ps = read_predictions(tmp_path / "sub.parquet")
    # each row's probability travels with its own trajectory (identified by its y offset)
    got = {float(ps.trajectories_m[i, 0, 1]): float(ps.probability[i]) for i in range(len(ps.track_id))}
    assert got == {float(k): probs[k] for k in range(4)}
    assert list(ps.track_id).count("a") == 3


def test_state_prefix_with_a_nonzero_acceleration_by_hand():
    """p = (0, 0), v = (10, 1) m/s, a = (2, -4) m/s^2, dt = 0.1: the prefix is
    [p - v dt - (v - a dt) dt, p - v dt, p] = [(-1.98, -0.24), (-1, -0.1), (0, 0)], whose first
    difference is v and second difference a (a flipped sign gives (-2.02, -0.16), a = -a)."""
    from kinprior.kinematics import state_prefix

    pre = state_prefix(np.zeros(2), np.array([10.0, 1.0]), np.array([2.0, -4.0]), 0.1)
    np.testing.assert_allclose(pre, [[-1.98, -0.24], [-1.0, -0.1], [0.0, 0.0]], atol=1e-12)
    v = (pre[2] - pre[1]) / 0.1
    a = (pre[2] - 2 * pre[1] + pre[0]) / 0.01
    np.testing.assert_allclose(v, [10.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(a, [2.0, -4.0], atol=1e-9)
