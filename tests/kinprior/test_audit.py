import numpy as np
import pytest

from kinprior.feasibility.audit import QUANTITIES, audit, is_feasible
from kinprior.errors import KinpriorInputError
from kinprior.limits import default_limits
from tests.helpers import circle

DT = 0.1


def straight(speed=10.0, n=60, accel=0.0):
    t = np.arange(n) * DT
    return np.stack([speed * t + 0.5 * accel * t**2, np.zeros(n)], -1)


def test_gentle_motion_is_feasible():
    batch = np.stack([straight(), circle(25.0, 12.0, DT, 60), straight(5.0, accel=2.0)])
    rep = audit(batch, DT, "vehicle")
    assert rep.feasible.all() and rep.strictly_feasible.all()
    assert is_feasible(batch, DT).all()


@pytest.mark.parametrize("fault,quantity", [
    ("teleport", "total_acceleration"),
    ("hard_brake", "longitudinal_acceleration"),
    ("tight_turn", "lateral_acceleration"),
    ("too_fast", "speed"),
    ("kink", "lateral_acceleration"),
])
def test_faults_are_found_by_the_right_quantity(fault, quantity):
    p = straight(15.0)
    if fault == "teleport":
        p[30:] += [0.0, 3.0]
    elif fault == "hard_brake":
        t = np.arange(60) * DT
        v = np.where(t < 2, 20.0, np.maximum(20.0 - 15.0 * (t - 2), 5.0))
        p = np.stack([np.concatenate([[0], np.cumsum(v[:-1] * DT)]), np.zeros(60)], -1)
    elif fault == "tight_turn":
        p = circle(10.0, 15.0, DT, 60)  # 22.5 m/s^2 lateral
    elif fault == "too_fast":
        p = straight(60.0)
    elif fault == "kink":
        p[30:] = p[30] + (p[30:] - p[30]) @ np.array([[0.0, 1.0], [-1.0, 0.0]])
    rep = audit(p, DT, "vehicle")
    assert not rep.feasible
    assert rep.violated(quantity)
    assert not is_feasible(p, DT)


def test_worst_violation_and_summary():
    p = np.stack([straight(), straight(60.0)])
    rep = audit(p, DT)
    assert QUANTITIES[rep.worst_quantity[1]] == "speed"
    assert rep.worst_value[1] == pytest.approx(60.0) and rep.worst_limit[1] == default_limits("vehicle").max_speed_mps
    s = rep.summary()
    assert s["speed"]["trajectories_violating"] == 0.5
    assert s["all"]["infeasible_rate"] == 0.5
    assert "speed" in rep.summary_table()


def test_history_catches_a_jump_at_the_start():
    hist = straight(10.0, 5)
    pred = straight(10.0, 30) + hist[-1] + [1.0 + 3.0, 0.0]  # continues, but 3 m too far
    assert audit(pred, DT, history_m=hist).strictly_feasible == np.False_
    assert audit(pred, DT).strictly_feasible == np.True_


def test_curvature_not_judged_when_slow():
    t = np.arange(40) * DT
    p = np.stack([0.3 * np.cos(t * 3), 0.3 * np.sin(t * 3)], -1) * 0.5  # spinning in place, 0.45 m/s
    rep = audit(p, DT, "vehicle")
    assert not rep.violated("curvature")


def test_pedestrian_limits_differ():
    p = circle(2.0, 2.0, DT, 40)  # 2 m/s^2 lateral, curvature 0.5
    assert audit(p, DT, "pedestrian").feasible
    assert not audit(p, DT, "vehicle").feasible  # curvature 0.5 > 0.3


def test_batch_shapes_and_float32_agree():
    rng = np.random.default_rng(0)
    p = rng.normal(scale=0.5, size=(3, 4, 30, 2)).cumsum(axis=-2) + 1e5
    full = audit(p, DT)
    assert full.feasible.shape == (3, 4)
    np.testing.assert_array_equal(is_feasible(p, DT, dtype=np.float64), full.strictly_feasible)
    np.testing.assert_array_equal(is_feasible(p, DT), full.strictly_feasible)


@pytest.mark.parametrize("kwargs,match", [
    ({"trajectories_m": np.full((10, 2), np.nan)}, "NaN"),
    ({"trajectories_m": np.zeros((10, 3))}, r"shape \(\.\.\., T, 2\)"),
    ({"dt_s": 0.0}, "dt_s must be"),
    ({"dt_s": -1}, "dt_s must be"),
    ({"trajectories_m": np.zeros((3, 2))}, "at least 4 points"),
    ({"limits": "submarine"}, "unknown object_class"),
    ({"trajectories_m": np.array([["a", "b"]] * 5)}, "numeric"),
])
def test_bad_input(kwargs, match):
    args = {"trajectories_m": straight(), "dt_s": DT, "limits": "vehicle"} | kwargs
    with pytest.raises(KinpriorInputError, match=match):
        audit(**args)
