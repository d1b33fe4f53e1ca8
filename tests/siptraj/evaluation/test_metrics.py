"""SIPTraj's metrics on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from siptraj.evaluation.metrics import av2_metrics, feasibility_metrics, nuscenes_metrics, prediction_metrics, summarise


def test_project_metrics_hand_computed():
    gt = np.zeros((1, 4, 2))
    gt[0, :, 0] = [1, 2, 3, 4]
    pred = np.repeat(gt[:, None], 10, 1).copy()
    offsets = np.arange(10, dtype=float)  # mode k is off by k metres in y
    pred[0, :, :, 1] += offsets[:, None]
    prob = np.full((1, 10), 0.05)
    prob[0, 7] = 0.55  # the most probable mode is 7 m off
    m = prediction_metrics(pred, prob, gt)
    assert m["mFDE1"][0] == pytest.approx(7.0)
    assert m["mADE10"][0] == pytest.approx(0.0) and m["mFDE10"][0] == pytest.approx(0.0)
    # top 5 by probability: 7 then the first four (stable order) 0, 1, 2, 3 -> min ADE 0
    assert m["mADE5"][0] == pytest.approx(0.0)
    assert m["MR"][0] == 0.0
    mask = np.array([[True, True, True, False]])  # (mode 0 is exact: this only checks the mask)
    pred[0, 0, 3] = [100, 100]  # the invalid last step of mode 0 must not count
    assert prediction_metrics(pred, prob, gt, mask)["mFDE10"][0] == pytest.approx(0.0)
    far = pred + np.array([0.0, 2.5])
    assert prediction_metrics(far, prob, gt)["MR"][0] == 1.0


def test_top_k_selection_is_by_probability():
    """Modes off by distinct offsets, distinct probabilities: top 5 by probability are modes
    7, 6, 0, 5, 3 (offsets 4, 2.5, 3, 6.5, 7 -> mADE5 2.5). Any other choice of five gives
    another value: the first five 3, the last five 0, the five least probable 0."""
    gt = np.zeros((1, 4, 2))
    gt[0, :, 0] = [1, 2, 3, 4]
    offsets = np.array([3.0, 9.0, 8.0, 7.0, 6.0, 6.5, 2.5, 4.0, 0.0, 1.0])
    pred = np.repeat(gt[:, None], 10, 1).copy()
    pred[0, :, :, 1] += offsets[:, None]
    prob = np.array([[0.1, 0.02, 0.03, 0.04, 0.01, 0.09, 0.12, 0.3, 0.015, 0.005]])
    m = prediction_metrics(pred, prob / prob.sum(), gt)
    assert m["mADE5"][0] == pytest.approx(2.5) and m["mFDE1"][0] == pytest.approx(4.0)
    assert m["mADE10"][0] == pytest.approx(0.0)
    n = nuscenes_metrics(pred, prob / prob.sum(), gt, ks=(1, 5))
    assert n["MinADE_5"][0] == pytest.approx(2.5) and n["MinFDE_1"][0] == pytest.approx(4.0)


def test_av2_metrics_take_the_top_six_and_renormalise():
    """8 modes; the exact one (mode 7) is the least probable, so the top 6 (modes 0..5 by
    probability) exclude it; the best of those by FDE is mode 2 (1 m off), whose probability
    renormalised over the six is 0.15 / 0.9."""
    gt = np.zeros((1, 5, 2))
    gt[0, :, 0] = np.arange(5.0)
    offsets = np.array([5.0, 4.0, 1.0, 3.0, 6.0, 2.0, 0.5, 0.0])
    pred = np.repeat(gt[:, None], 8, 1).copy()
    pred[0, :, :, 1] += offsets[:, None]
    prob = np.array([[0.2, 0.2, 0.15, 0.15, 0.1, 0.1, 0.06, 0.04]])
    a = av2_metrics(pred, prob, gt)
    assert a["minFDE"][0] == pytest.approx(1.0) and a["minADE"][0] == pytest.approx(1.0)
    assert a["brier_minFDE"][0] == pytest.approx(1.0 + (1.0 - 0.15 / 0.9) ** 2)
    assert a["MR"][0] == 0.0
    # with all 8 the exact mode wins; without the renormalisation the Brier term would be 0.85^2
    assert av2_metrics(pred, prob, gt, k=8)["minFDE"][0] == pytest.approx(0.0)


def test_official_variants_hand_computed():
    gt = np.zeros((1, 3, 2))
    pred = np.zeros((1, 6, 3, 2))
    pred[0, :, :, 0] = np.arange(6)[:, None] + 1.0  # mode k is off by k + 1 everywhere
    pred[0, 2, 1] = [10.0, 0.0]  # mode 2: small end error, large middle error
    pred[0, 2, 2] = [0.5, 0.0]
    prob = np.array([[0.3, 0.2, 0.1, 0.2, 0.1, 0.1]])
    a = av2_metrics(pred, prob, gt)
    assert a["minFDE"][0] == pytest.approx(0.5)  # mode 2 by FDE
    assert a["minADE"][0] == pytest.approx((3.0 + 10.0 + 0.5) / 3)  # ADE of the FDE-best mode
    assert a["brier_minFDE"][0] == pytest.approx(0.5 + 0.9**2)
    n = nuscenes_metrics(pred, prob, gt, ks=(1, 5))
    assert n["MinFDE_1"][0] == pytest.approx(1.0)  # most probable mode 0
    assert n["MinADE_5"][0] == pytest.approx(1.0)  # mode 0
    # max pointwise errors: mode 0: 1, mode 2: 10 -> best of top 5 is 1 < 2: not a miss
    assert n["MissRateTopK_2_5"][0] == 0.0 and n["MissRateTopK_2_1"][0] == 0.0
    assert summarise({"x": np.array([1.0, 3.0])}) == {"x": 2.0}


def test_metrics_reject_bad_input():
    with pytest.raises(ValueError, match="predictions: expected"):
        prediction_metrics(np.zeros((2, 3, 2)), np.zeros((2, 3)), np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="probabilities: expected"):
        prediction_metrics(np.zeros((2, 3, 4, 2)), np.zeros((2, 4)), np.zeros((2, 4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        prediction_metrics(np.full((1, 1, 4, 2), np.nan), np.ones((1, 1)), np.zeros((1, 4, 2)))
    # ground truth: NaN where the mask says missing is fine, NaN at a valid step is not
    gt = np.zeros((1, 4, 2))
    gt[0, 2] = np.nan
    mask = np.array([[True, True, False, True]])
    out = prediction_metrics(np.ones((1, 1, 4, 2)), np.ones((1, 1)), gt, mask)
    assert out["mADE10"][0] == pytest.approx(np.sqrt(2.0))
    with pytest.raises(ValueError, match="ground truth"):
        prediction_metrics(np.ones((1, 1, 4, 2)), np.ones((1, 1)), gt)
    gt[0, 2] = np.inf
    with pytest.raises(ValueError, match="ground truth"):
        prediction_metrics(np.ones((1, 1, 4, 2)), np.ones((1, 1)), gt, np.ones((1, 4), bool))


def test_feasibility_metrics_flag_the_infeasible_mode():
    t = np.arange(1, 21)[:, None] * 0.2
    ok = np.c_[10 * t[:, 0], 0 * t[:, 0]]
    bad = ok.copy()
    bad[10:, 1] += 3.0  # a 3 m lateral teleport
    f = feasibility_metrics(
        np.stack([ok, bad])[None], ["vehicle"], 0.2, history=np.array([[[-4.0, 0.0], [-2.0, 0.0], [0.0, 0.0]]])
    )
    assert f["infeasible_rate"] == pytest.approx(0.5)
    assert f["infeasible_rate_lateral_acceleration"] == pytest.approx(0.5)


def test_nuscenes_metrics_default_to_the_papers_k_1_5_10():
    """The paper's table reports mADE5, mADE10, mFDE1, mFDE10 and MR (top 5 and 10): the default
    ``ks`` gives exactly those keys, computed over the k most probable modes."""
    rng = np.random.default_rng(0)
    pred = rng.normal(0, 3, size=(4, 12, 6, 2))
    prob = rng.dirichlet(np.ones(12), size=4)
    gt = rng.normal(0, 3, size=(4, 6, 2))
    out = nuscenes_metrics(pred, prob, gt)
    assert set(out) == {f"{m}_{k}" for m in ("MinADE", "MinFDE", "MissRateTopK_2") for k in (1, 5, 10)}
    order = np.argsort(-prob, axis=1)
    ade = np.linalg.norm(pred - gt[:, None], axis=-1).mean(-1)  # (4, 12), by hand
    for k in (1, 5, 10):
        top = np.take_along_axis(ade, order[:, :k], 1)
        np.testing.assert_allclose(out[f"MinADE_{k}"], top.min(1))


def _cv_sample(speed_mps: float, heading: float, T: int = 20, dt: float = 0.1):
    """A constant-velocity future (T, 2) and the 3-point state prefix it continues."""
    v = speed_mps * np.array([np.cos(heading), np.sin(heading)])
    t = dt * np.arange(-2, T + 1)[:, None]
    pts = t * v
    return pts[3:], pts[:3]


def test_verdict_metrics_count_distinct_infeasible_modes_and_their_projections():
    """Of the modes infeasible after the state, each distinct mode is projected once: a copy of
    an earlier mode of its sample (a single-mode baseline's modes) is not counted again; every
    distinct one is (fewer than ``distance_sample``); all feasible: no distance, zeros."""
    from siptraj.evaluation.metrics import verdict_metrics

    f0, pre0 = _cv_sample(10.0, 0.3)
    f1, pre1 = _cv_sample(6.0, -1.0)
    kink0, kink1a, kink1b, kink1c = f0.copy(), f1.copy(), f1.copy(), f1.copy()
    kink0[8:] += [0.0, 1.5]  # a 1.5 m sideways jump: infeasible after any state
    kink1a[5:] += [1.0, 0.0]
    kink1b[12:] += [-0.8, 0.8]
    kink1c[3:] += [0.0, -1.2]
    # sample 0: a mode, its copy and a feasible one; sample 1: three distinct infeasible modes
    pred = np.stack([np.stack([kink0, kink0, f0]), np.stack([kink1a, kink1b, kink1c])])  # (2, 3, T, 2)
    pre = np.stack([pre0, pre1])
    out = verdict_metrics(pred, ["vehicle", "vehicle"], 0.1, pre)
    assert out["strict_infeasible_rate_after_state"] == pytest.approx(5 / 6)
    # kink0 once (its copy not again), and each of kink1a, kink1b, kink1c
    assert out["projection_distance_n"] + out["projection_distance_failed"] == 4
    assert out["projection_distance_median_m"] > 0.1
    clean = verdict_metrics(np.stack([np.stack([f0, f0, f0]), np.stack([f1, f1, f1])]), ["vehicle"] * 2, 0.1, pre)
    assert clean["strict_infeasible_rate_after_state"] == 0.0
    assert clean["projection_distance_n"] == 0 and clean["projection_distance_failed"] == 0
    assert clean["projection_distance_median_m"] == 0.0 and clean["projection_distance_p90_m"] == 0.0


def test_feasibility_metrics_count_small_excesses():
    """A speed 0.5 m/s over the pedestrian's limit at every step: that mode exceeds the speed
    limit (share 1/2 of the modes) with a mean excess of 0.5 m/s; the other mode is feasible."""
    from kinprior.constraints import FEASIBLE_SET
    from kinprior.core.limits import default_limits

    vmax = FEASIBLE_SET["speed"].upper_limit(default_limits("pedestrian"))
    t = 0.1 * np.arange(1, 21)[:, None]
    fast = np.concatenate([t * (vmax + 0.5), np.zeros_like(t)], -1)
    slow = np.concatenate([t * 1.0, np.zeros_like(t)], -1)
    out = feasibility_metrics(np.stack([fast, slow])[None], ["pedestrian"], 0.1)
    assert out["infeasible_rate"] == 0.5 and out["infeasible_rate_speed"] == 0.5
    assert out["mean_excess_speed"] == pytest.approx(0.5, rel=1e-9)
    assert out["mean_excess_jerk"] == 0.0


def test_the_nuscenes_miss_rate_ignores_missing_steps():
    """A mode within 1 m of the valid ground truth at every step is no miss, whatever the
    prediction does at a step the mask says is missing (its ground truth NaN here); a mode 3 m off
    at one valid step is a miss."""
    T = 6
    gt = np.zeros((2, T, 2))
    gt[:, 3] = np.nan
    mask = np.ones((2, T), bool)
    mask[:, 3] = False
    pred = np.zeros((2, 1, T, 2))
    pred[:, 0, :, 1] = 1.0
    pred[:, 0, 3] = 50.0  # wild, but at the missing step
    pred[1, 0, 5, 1] = 3.0  # a miss at a valid step
    n = nuscenes_metrics(pred, np.ones((2, 1)), gt, mask, ks=(1,))
    np.testing.assert_array_equal(n["MissRateTopK_2_1"], [0.0, 1.0])
    np.testing.assert_allclose(n["MinADE_1"], [1.0, 1.4])
