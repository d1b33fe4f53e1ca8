import numpy as np
import pytest

from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import default_limits
from kinprior.feasibility.audit import QUANTITIES, audit, is_feasible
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


LON, LAT, TOT = "longitudinal_acceleration", "lateral_acceleration", "total_acceleration"


@pytest.mark.parametrize(
    "fault,violated",
    [
        # 3 m sideways from point 30 at 15 m/s: v_29 = (15, 30) m/s (33.5 < 50: speed holds);
        # a_28 = +300, a_29 = -300 m/s^2 laterally, at 63 deg to c_28 = (15, 15) -> lon, lat, total,
        # curvature and yaw rate at 28 and 29; jerk +3000, -6000, +3000 at 27, 28, 29
        (
            "teleport",
            {
                "longitudinal_acceleration": [28, 29],
                "lateral_acceleration": [28, 29],
                "total_acceleration": [28, 29],
                "jerk": [27, 28, 29],
                "curvature": [28, 29],
                "yaw_rate": [28, 29],
            },
        ),
        # 20 m/s, then -15 m/s^2 for 1 s (entries 20..29), then 5 m/s: jerk at the onset (19) and the end (29)
        (
            "hard_brake",
            {
                "longitudinal_acceleration": list(range(20, 30)),
                "total_acceleration": list(range(20, 30)),
                "jerk": [19, 29],
            },
        ),
        # 15 m/s on a 10 m circle: 22.5 m/s^2 lateral everywhere, curvature 0.1 < 0.3, yaw rate 1.5 < 1.86
        ("tight_turn", {"lateral_acceleration": list(range(58)), "total_acceleration": list(range(58))}),
        ("too_fast", {"speed": list(range(59))}),
        # a 90 deg left turn at point 30: a_29 = (-150, 150) is perpendicular to c_29 = (7.5, 7.5),
        # so the longitudinal part is 0; jerk at 28 and 29
        (
            "kink",
            {
                "lateral_acceleration": [29],
                "total_acceleration": [29],
                "jerk": [28, 29],
                "curvature": [29],
                "yaw_rate": [29],
            },
        ),
    ],
)
def test_faults_break_exactly_the_limits_they_should(fault, violated):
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
    got = {q: np.flatnonzero(rep.excess[q]).tolist() for q in QUANTITIES if rep.violated(q)}
    assert got == violated
    assert not is_feasible(p, DT)
    assert QUANTITIES[int(rep.worst_quantity)] in violated


def test_worst_violation_and_summary():
    p = np.stack([straight(), straight(60.0)])
    rep = audit(p, DT)
    assert QUANTITIES[rep.worst_quantity[1]] == "speed"
    assert rep.worst_value[1] == pytest.approx(60.0) and rep.worst_limit[1] == default_limits("vehicle").max_speed_mps
    s = rep.summary()
    assert s["speed"]["trajectories_violating"] == 0.5
    assert s["all"]["infeasible_rate"] == 0.5
    assert "speed" in rep.summary_table()
    # the speed excess (60 - 50 m/s on every entry) and nothing on the quantities not exceeded
    assert s["speed"]["mean_excess"] == pytest.approx(10.0) and s["speed"]["max_excess"] == pytest.approx(10.0)
    clean = audit(straight(), DT).summary()
    for q in QUANTITIES:
        assert clean[q] == {"trajectories_violating": 0.0, "violating_steps": 0, "mean_excess": 0.0, "max_excess": 0.0}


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


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"trajectories_m": np.full((10, 2), np.nan)}, "NaN"),
        ({"trajectories_m": np.zeros((10, 3))}, r"shape \(\.\.\., T, 2\)"),
        ({"dt_s": 0.0}, "dt_s must be"),
        ({"dt_s": -1}, "dt_s must be"),
        ({"trajectories_m": np.zeros((3, 2))}, "at least 4 points"),
        ({"limits": "submarine"}, "unknown object_class"),
        ({"trajectories_m": np.array([["a", "b"]] * 5)}, "numeric"),
    ],
)
def test_bad_input(kwargs, match):
    args = {"trajectories_m": straight(), "dt_s": DT, "limits": "vehicle"} | kwargs
    with pytest.raises(KinpriorInputError, match=match):
        audit(**args)


# --- every limit, approached from both sides ----------------------------------------------

import dataclasses  # noqa: E402

from kinprior.feasibility.audit import audit_quantities  # noqa: E402

VEHICLE = default_limits("vehicle")
#: yaw rate is implied by curvature and lateral acceleration for the default vehicle
#: (sqrt(0.3 * 11.5) = 1.857); a lower bound makes it the binding one
LOW_YAW = dataclasses.replace(VEHICLE, max_yaw_rate_radps=1.0)


def from_accelerations(acc, v0=(10.0, 0.0)):
    """(T-2, 2) accelerations -> (T, 2) positions whose second differences are exactly them."""
    acc = np.asarray(acc, dtype=np.float64)
    v = np.concatenate([[v0], np.asarray(v0) + np.cumsum(acc * DT, axis=0)])
    return np.concatenate([[[0.0, 0.0]], np.cumsum(v * DT, axis=0)])


def arc(speed, radius, n=40):
    return circle(radius, speed, DT, n)


# name: (limits, make(parameter) -> positions, measured(quantities) -> the value, the limit, the quantity
NEAR_LIMIT_CASES = {
    "speed": (VEHICLE, lambda s: straight(s), lambda q: q["speed"].max(), VEHICLE.max_speed_mps, "speed"),
    "acceleration": (
        VEHICLE,
        lambda a: from_accelerations(np.tile([a, 0.0], (28, 1))),
        lambda q: q["longitudinal_acceleration"].max(),
        VEHICLE.max_longitudinal_acceleration_mps2,
        "longitudinal_acceleration",
    ),
    "deceleration": (
        VEHICLE,
        lambda a: from_accelerations(np.tile([-a, 0.0], (28, 1)), v0=(40.0, 0.0)),
        lambda q: -q["longitudinal_acceleration"].min(),
        VEHICLE.max_longitudinal_deceleration_mps2,
        "longitudinal_acceleration",
    ),
    "lateral": (
        VEHICLE,
        lambda r: arc(15.0, r),
        lambda q: -np.abs(q["lateral_acceleration"]).max(),
        -VEHICLE.max_lateral_acceleration_mps2,
        "lateral_acceleration",
    ),
    # |a| constant at 45 deg to the start velocity: lon and lat stay below 11.5 over 1 s
    "total": (
        VEHICLE,
        lambda a: from_accelerations(np.tile([a / np.sqrt(2), a / np.sqrt(2)], (8, 1))),
        lambda q: q["total_acceleration"].max(),
        VEHICLE.max_total_acceleration_mps2,
        "total_acceleration",
    ),
    # one step of acceleration from 0 to j dt
    "jerk": (
        VEHICLE,
        lambda j: from_accelerations(np.r_[np.zeros((10, 2)), np.tile([j * DT, 0.0], (10, 1))]),
        lambda q: q["jerk"].max(),
        VEHICLE.max_jerk_mps3,
        "jerk",
    ),
    "curvature": (
        VEHICLE,
        lambda r: arc(1.0, r),
        lambda q: -np.abs(q["curvature"]).max(),
        -VEHICLE.max_curvature_1pm,
        "curvature",
    ),
    "yaw_rate": (
        LOW_YAW,
        lambda r: arc(5.0, r),
        lambda q: -np.abs(q["yaw_rate"]).max(),
        -LOW_YAW.max_yaw_rate_radps,
        "yaw_rate",
    ),
}


def tune(make, measured, target, lo, hi):
    """Bisect the parameter in [lo, hi] until measured(make(p)) == target (measured monotone)."""
    f = lambda p: measured(audit_quantities(make(p), DT)) - target  # noqa: E731
    flo = f(lo)
    assert np.sign(flo) != np.sign(f(hi))
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if np.sign(fm) == np.sign(flo):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


BRACKETS = {
    "speed": (40.0, 60.0),
    "acceleration": (8.0, 14.0),
    "deceleration": (8.0, 14.0),
    "lateral": (12.0, 30.0),
    "total": (8.0, 14.0),
    "jerk": (30.0, 70.0),
    "curvature": (2.0, 5.0),
    "yaw_rate": (3.0, 8.0),
}


@pytest.mark.parametrize("case", sorted(NEAR_LIMIT_CASES))
@pytest.mark.parametrize("rel", [1e-6, 1e-2])
def test_audit_and_is_feasible_agree_on_both_sides_of_every_limit(case, rel):
    lim, make, measured, limit, quantity = NEAR_LIMIT_CASES[case]
    lo, hi = BRACKETS[case]
    for side in (+1, -1):
        # the value the trajectory reaches: limit (1 +- rel); negated measures are radii (larger = smaller value)
        p = make(tune(make, measured, limit * (1 + side * rel), lo, hi))
        rep = audit(p, DT, lim)
        reached = measured(audit_quantities(p, DT))
        assert reached == pytest.approx(limit * (1 + side * rel), rel=1e-9)
        above = side > 0  # |value| = |limit| (1 + side rel)
        if above:  # over the limit: this quantity is violated, by both checks
            assert rep.violated(quantity) and not rep.strictly_feasible
            assert not is_feasible(p, DT, lim, dtype=np.float64)
            if rel >= 1e-2:  # float32 resolves 1 % (not 1e-6) of a limit
                assert not is_feasible(p, DT, lim)
            # ... and only the quantities this construction is meant to reach
            others = {q for q in QUANTITIES if rep.violated(q)} - {quantity}
            assert others <= {
                "acceleration": {"total_acceleration"},
                "deceleration": {"total_acceleration"},
                "lateral": {"total_acceleration"},
            }.get(case, set()), others
        else:  # within: every check passes
            assert rep.strictly_feasible and rep.feasible
            assert is_feasible(p, DT, lim, dtype=np.float64)
            if rel >= 1e-2:
                assert is_feasible(p, DT, lim)


@pytest.mark.parametrize("side", [+1, -1])
def test_curvature_gate_on_both_sides_of_the_minimum_speed(side):
    """A tight circle (curvature 2, far over 0.3) is judged only when the central speed reaches
    min_speed_for_curvature_mps."""
    v_min = VEHICLE.min_speed_for_curvature_mps
    make = lambda v: arc(v, 0.5, 30)  # noqa: E731
    v = tune(make, lambda q: q["central_speed"].min(), v_min * (1 + side * 1e-6), 0.3, 1.0)
    p = make(v)
    q = audit_quantities(p, DT)
    assert (q["central_speed"].max() - q["central_speed"].min()) < 1e-9  # uniform speed on the circle
    rep = audit(p, DT)
    assert rep.violated("curvature") == (side > 0)
    assert is_feasible(p, DT, dtype=np.float64) == (side < 0) == rep.strictly_feasible


# --- the strict check's layout: trajectories end to end in one series -------------------------


@pytest.mark.parametrize("chunk", [1, 3, 512])
@pytest.mark.parametrize("where", ["first", "last"])
def test_strict_check_flags_exactly_the_row_whose_edge_breaks_a_limit(chunk, where):
    """A kink at a trajectory's first or last step sits next to the entries that straddle two
    trajectories in the strict check's series; only its own row may be flagged, at any chunk size."""
    n, T = 11, 20
    rng = np.random.default_rng(4)
    base = np.stack([np.arange(T) * 1.0, np.zeros(T)], -1)  # 10 m/s along x
    p = base + rng.uniform(-500, 500, (n, 1, 2))
    bad = [2, 3, 10]
    for k in bad:
        i = 0 if where == "first" else T - 1
        p[k, i, 1] += 0.5  # a 0.5 m lateral jump at the edge: 50 m/s^2 and far more jerk
    expected = np.ones(n, dtype=bool)
    expected[bad] = False
    np.testing.assert_array_equal(audit(p, DT).strictly_feasible, expected)
    for dtype in (np.float32, np.float64):
        np.testing.assert_array_equal(is_feasible(p, DT, dtype=dtype, chunk=chunk), expected)


@pytest.mark.parametrize("chunk", [1, 4, 512])
def test_strict_check_with_a_history_judges_the_junction(chunk):
    n, T, H = 9, 12, 3
    p = np.stack([np.arange(H, H + T) * 1.0, np.zeros(T)], -1) + np.zeros((n, 1, 2))
    h = np.stack([np.arange(H) * 1.0, np.zeros(H)], -1) + np.zeros((n, 1, 2))
    h[5, -1, 1] += 0.4  # a jump between the last observed and the first predicted point
    expected = np.arange(n) != 5
    np.testing.assert_array_equal(audit(p, DT, history_m=h).strictly_feasible, expected)
    np.testing.assert_array_equal(is_feasible(p, DT, history_m=h, chunk=chunk), expected)
    np.testing.assert_array_equal(is_feasible(p, DT, history_m=h[0], chunk=chunk), np.ones(n, dtype=bool))


def test_strict_check_reports_nan_in_a_later_chunk():
    p = np.zeros((10, 8, 2)) + np.arange(8)[:, None] * 0.5
    p[9, 4, 0] = np.nan
    with pytest.raises(KinpriorInputError, match="NaN"):
        is_feasible(p, DT, chunk=2)
    p[9, 4, 0] = 2e9
    with pytest.raises(KinpriorInputError, match="beyond"):
        is_feasible(p, DT, chunk=2)


@pytest.mark.parametrize("with_history", [False, True])
def test_violation_steps_name_the_predicted_point_where_the_entry_ends(with_history):
    """A single 8 m step between points 9 and 10 (80 m/s, the vehicle's limit is 50): the speed
    violation is one entry, ending at predicted point 10, with or without a history before."""
    x = np.arange(20) * 1.0
    x[10:] += 7.0
    traj = np.stack([x, np.zeros(20)], -1)
    hist = np.stack([np.array([-3.0, -2.0, -1.0]), np.zeros(3)], -1) if with_history else None
    rep = audit(traj, 0.1, "vehicle", history_m=hist)
    (v,) = [v for v in rep.violations() if v["quantity"] == "speed"]
    assert (v["first_step"], v["last_step"], v["steps"]) == (10, 10, 1)
    assert v["worst_value"] == pytest.approx(80.0) and v["limit_value"] == pytest.approx(50.0)
    assert v["excess"] == pytest.approx(30.0)


def test_a_tiny_excess_is_feasible_within_the_measured_tolerance():
    """50.005 m/s on a straight line (the vehicle's limit is 50): strictly infeasible, but the
    nearest feasible trajectory moves no point by much more than a centimetre, inside MEASURED's 5 cm;
    the displacement bound (excess x dt / 2 = 0.25 mm) must not call it hopeless."""
    from kinprior.feasibility.tolerance import MEASURED

    traj = np.stack([np.arange(30) * 5.0005, np.zeros(30)], -1)
    rep = audit(traj, 0.1, "vehicle", tolerance=MEASURED)
    assert not rep.strictly_feasible and rep.feasible
    assert 0 < rep.projection_change_m < MEASURED.position_tolerance_m


def test_ties_in_the_worst_ratio_go_to_the_first_quantity_of_the_set():
    """A parked trajectory: every ratio is 0, the worst is the set's first quantity (speed)."""
    rep = audit(np.zeros((12, 2)) + [3.0, -4.0], 0.1, "cyclist")
    assert QUANTITIES[int(rep.worst_quantity)] == QUANTITIES[0] == "speed"
    assert rep.worst_value == 0.0


def test_summary_counts_by_hand():
    """Two of three trajectories infeasible, one by speed only (two entries over), one by jerk."""
    ok = np.stack([np.arange(10) * 1.0, np.zeros(10)], -1)
    fast = ok.copy()
    fast[6:, 0] += 7.0  # one 8 m step: speed over the limit in one entry
    fast[8:, 0] += 7.0  # and a second one
    jerky = ok.copy()
    jerky[5:, 1] += 0.05  # a 5 cm sideways jump: jerk, far over
    rep = audit(np.stack([ok, fast, jerky]), 0.1, "vehicle")
    s = rep.summary()
    assert s["all"]["trajectories"] == 3
    assert s["all"]["strictly_infeasible_rate"] == pytest.approx(2 / 3)
    assert s["all"]["infeasible_rate"] == pytest.approx(2 / 3)
    assert s["speed"]["trajectories_violating"] == pytest.approx(1 / 3)
    assert s["speed"]["violating_steps"] == 2
    assert s["speed"]["max_excess"] == pytest.approx(30.0)
    assert s["speed"]["mean_excess"] == pytest.approx(30.0)
    assert s["jerk"]["trajectories_violating"] == pytest.approx(2 / 3)
    assert rep.summary_table().splitlines()[-1].startswith("3 trajectories, infeasible 66.67% (strict 66.67%")
    small = audit(np.stack([np.arange(10) * 5.05, np.zeros(10)], -1), 0.1, "vehicle").summary()  # 50.5 m/s
    assert small["speed"]["trajectories_violating"] == 1.0 and small["speed"]["violating_steps"] == 9
    assert small["speed"]["mean_excess"] == pytest.approx(0.5)


def test_the_measured_tolerance_with_a_history_per_trajectory():
    """(N, H, 2) histories, one per trajectory: each trajectory is judged after its own history
    (a tiny speed excess after a matching history is within tolerance; a jump from a far history is not)."""
    from kinprior.feasibility.tolerance import MEASURED

    x = np.arange(30) * 5.0005  # 50.005 m/s: a tiny excess over the vehicle's 50
    traj = np.stack([np.stack([x, np.zeros(30)], -1)] * 3)
    near = np.stack([np.array([-3, -2, -1]) * 5.0005, np.zeros(3)], -1)
    far = near + [-40.0, 0.0]  # the history ends 45 m behind the first point: a jump
    rep = audit(traj, 0.1, "vehicle", history_m=np.stack([near, far, near]), tolerance=MEASURED)
    assert list(rep.feasible) == [True, False, True]


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["speeding_up", "braking"])
def test_violation_sides_for_limits_below_one(sign):
    """Limits under 1 m/s^2 (a custom class): speeding up at 0.8 m/s^2 exceeds the longitudinal
    acceleration limit 0.5, braking at 0.8 m/s^2 the deceleration limit 0.4; each excess is
    named on its own side at every acceleration entry, with the signed value."""
    import dataclasses

    lim = dataclasses.replace(
        default_limits("vehicle"), max_longitudinal_acceleration_mps2=0.5, max_longitudinal_deceleration_mps2=0.4
    )
    t = np.arange(30) * 0.1
    x = 15.0 * t + sign * 0.5 * 0.8 * t**2  # 15 m/s, stays well above standstill
    rep = audit(np.stack([x, np.zeros(30)], -1), 0.1, lim)
    rows = [v for v in rep.violations() if v["quantity"] == "longitudinal_acceleration"]
    side = "max_longitudinal_acceleration_mps2" if sign > 0 else "max_longitudinal_deceleration_mps2"
    assert [v["limit"] for v in rows] == [side]
    (v,) = rows
    assert v["steps"] == 28 and (v["first_step"], v["last_step"]) == (2, 29)
    assert v["worst_value"] == pytest.approx(sign * 0.8, abs=1e-6)
    assert v["limit_value"] == pytest.approx(0.5 if sign > 0 else 0.4)
    assert v["excess"] == pytest.approx(0.3 if sign > 0 else 0.4, abs=1e-6)


def test_a_value_exactly_at_its_limit_is_not_a_violation_step():
    """Steps of exactly 12.5 m every 0.25 s (50 m/s, a vehicle's limit, exact in binary) and one
    of 15 m (60 m/s): one violating speed entry, the at-limit ones not counted, and the
    trajectory without the long step strictly feasible."""
    steps = np.full(12, 12.5)
    at_limit = np.stack([np.r_[0.0, np.cumsum(steps)], np.zeros(13)], -1)
    assert audit(at_limit, 0.25, "vehicle").strictly_feasible
    steps[6] = 15.0
    p = np.stack([np.r_[0.0, np.cumsum(steps)], np.zeros(13)], -1)
    rep = audit(p, 0.25, "vehicle")
    (v,) = [v for v in rep.violations() if v["quantity"] == "speed"]
    assert (v["steps"], v["first_step"], v["last_step"]) == (1, 7, 7)
    assert rep.summary()["speed"]["violating_steps"] == 1


def test_curvature_is_judged_from_exactly_the_gate_speed():
    """A zigzag whose central speed is exactly the gate (0.5 m steps forward every 0.5 s, +-1 cm
    sideways: ``|p_{k+1} - p_{k-1}| / (2 dt)`` = 1.0 m/s, exact in binary) and whose curvature
    (0.16 1/m) exceeds a custom class's 0.1: both the audit and the strict check judge it at the
    gate itself; a gate a hair above forgives it in both."""
    import dataclasses

    from kinprior.feasibility.strict import is_feasible

    base = dataclasses.replace(
        default_limits("vehicle"), max_curvature_1pm=0.1, max_yaw_rate_radps=10.0, min_speed_for_curvature_mps=1.0
    )
    k = np.arange(16)
    p = np.stack([0.5 * k, np.where(k % 2 == 0, 0.01, -0.01)], -1)
    rep = audit(p, 0.5, base)
    assert rep.violated("curvature") and not rep.strictly_feasible
    assert not is_feasible(p, 0.5, base, dtype=np.float64)  # float64: a decision this close to a bound
    above = dataclasses.replace(base, min_speed_for_curvature_mps=1.0 + 1e-9)
    assert audit(p, 0.5, above).strictly_feasible
    assert is_feasible(p, 0.5, above, dtype=np.float64)
