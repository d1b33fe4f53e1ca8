"""Every class's own limits, against values computed by hand from the limits table.

The vehicle's four acceleration limits are equal, so a test on vehicles cannot tell the speeding-up
limit from the braking one, or either from the friction circle. Here each class is driven past
(and just inside) each of its own limits on a straight line, and the audit, the strict check,
the loss hinge, the bounded rollout and the projection must all name the excess the table
implies. The expected numbers are written out below, not read from the library.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kinprior.core.limits import resolve_limits
from kinprior.dynamics.rollout import bounded_rollout
from kinprior.feasibility.audit import audit
from kinprior.feasibility.strict import is_feasible
from kinprior.losses import feasibility_hinge
from kinprior.projection.project import project

DT = 0.1
#: class -> (speeding up, braking, lateral, total) in m/s^2, max speed m/s: docs/limits.md
TABLE = {
    "vehicle": (11.5, 11.5, 11.5, 11.5, 50.0),
    "large_vehicle": (6.0, 9.0, 7.0, 9.0, 36.0),
    "cyclist": (5.0, 8.0, 8.0, 8.0, 16.7),
    "pedestrian": (9.0, 9.0, 9.0, 9.0, 12.5),
}


def straight(v0: float, a: float, n: int = 10) -> np.ndarray:
    """(n, 2): x = v0 t + a t^2 / 2 at t = dt .. n dt, y = 0 (second differences exactly a)."""
    t = np.arange(1, n + 1) * DT
    return np.stack([v0 * t + 0.5 * a * t * t, np.zeros(n)], -1)


def test_the_table_here_is_the_librarys():
    for cls, (acc, dec, lat, tot, vmax) in TABLE.items():
        lim = resolve_limits(cls)
        got = (
            lim.max_longitudinal_acceleration_mps2,
            lim.max_longitudinal_deceleration_mps2,
            lim.max_lateral_acceleration_mps2,
            lim.max_total_acceleration_mps2,
            lim.max_speed_mps,
        )
        assert got == (acc, dec, lat, tot, vmax), cls


@pytest.mark.parametrize("cls", list(TABLE))
def test_speeding_up_one_past_the_limit_exceeds_it_by_one_everywhere(cls):
    acc, dec, lat, tot, _ = TABLE[cls]
    p = straight(2.0, acc + 1.0)
    rep = audit(p, DT, cls)
    lon = rep.excess["longitudinal_acceleration"]
    np.testing.assert_allclose(lon, 1.0, atol=1e-6)  # every entry, not only the worst
    np.testing.assert_allclose(rep.excess["lateral_acceleration"], 0.0, atol=1e-9)
    np.testing.assert_allclose(rep.excess["total_acceleration"], max(0.0, acc + 1.0 - tot), atol=1e-6)
    assert not rep.strictly_feasible and not is_feasible(p, DT, cls, dtype=np.float64)
    (v,) = [v for v in rep.violations() if v["quantity"] == "longitudinal_acceleration"]
    assert v["limit"] == "max_longitudinal_acceleration_mps2" and v["limit_value"] == acc
    # the loss hinge of the acceleration group: longitudinal + lateral + total excess per entry
    hinge = feasibility_hinge(
        "acceleration", torch.tensor(p), DT, resolve_limits(cls), torch.ones(len(p) - 2, dtype=torch.bool)
    )
    np.testing.assert_allclose(hinge.numpy(), 1.0 + max(0.0, acc + 1.0 - tot), atol=1e-6)


@pytest.mark.parametrize("cls", list(TABLE))
def test_braking_inside_the_limit_is_feasible_and_one_past_it_is_not(cls):
    acc, dec, lat, tot, _ = TABLE[cls]
    inside = straight(12.0, -(dec - 1.0))  # still moving after 1 s: 12 - (dec - 1) > 0
    assert audit(inside, DT, cls).strictly_feasible
    assert is_feasible(inside, DT, cls, dtype=np.float64)
    past = straight(12.0, -(dec + 1.0))
    rep = audit(past, DT, cls)
    np.testing.assert_allclose(rep.excess["longitudinal_acceleration"], 1.0, atol=1e-6)
    (v,) = [v for v in rep.violations() if v["quantity"] == "longitudinal_acceleration"]
    assert v["limit"] == "max_longitudinal_deceleration_mps2" and v["limit_value"] == dec
    assert v["worst_value"] == pytest.approx(-(dec + 1.0), abs=1e-6)
    hinge = feasibility_hinge(
        "acceleration", torch.tensor(past), DT, resolve_limits(cls), torch.ones(len(past) - 2, dtype=torch.bool)
    )
    np.testing.assert_allclose(hinge.numpy(), 1.0 + max(0.0, dec + 1.0 - tot), atol=1e-6)


def test_a_cyclist_speeding_up_at_6_is_infeasible_where_braking_at_7_is_not():
    """The issue's example: the cyclist's limits are 5 (speeding up) and 8 (braking)."""
    assert not audit(straight(2.0, 6.0), DT, "cyclist").strictly_feasible
    assert audit(straight(12.0, -7.0), DT, "cyclist").strictly_feasible
    # a vehicle may do both (11.5 either way)
    assert audit(straight(2.0, 6.0), DT, "vehicle").strictly_feasible


@pytest.mark.parametrize("cls", list(TABLE))
def test_full_throttle_and_full_brake_of_the_rollout_stay_inside_the_class(cls):
    """Large controls saturate the squash: the rollout's longitudinal acceleration approaches
    its bound, 0.98 (the safety factor) of the class's limit or of the jerk's one-step reach
    ``jerk dt`` (the rollout's invariant |a| <= r), and never passes it."""
    acc, dec, _, tot, vmax = TABLE[cls]
    reach = {"vehicle": 50.0, "large_vehicle": 40.0, "cyclist": 40.0, "pedestrian": float("inf")}[cls] * DT
    state = {
        "position_m": torch.zeros(2, dtype=torch.float64),
        "speed_mps": torch.tensor(5.0).double(),
        "heading_rad": torch.tensor(0.0).double(),
    }
    for sign, bound in ((1.0, min(acc, tot, reach)), (-1.0, min(dec, tot, reach))):
        u = torch.zeros(30, 2, dtype=torch.float64)
        u[:, 0] = 50.0 * sign
        p = bounded_rollout(u, state, DT, cls).numpy()
        rep = audit(p, DT, cls)
        assert rep.strictly_feasible, (cls, sign)
        a_lon = rep.values["longitudinal_acceleration"]
        moving = np.abs(a_lon) > 1e-9
        assert np.all(np.abs(a_lon[moving]) <= 0.98 * bound + 1e-9)
        assert np.max(np.abs(a_lon)) >= 0.97 * bound  # it does use the class's own bound


@pytest.mark.parametrize("cls", ["cyclist", "large_vehicle"])
def test_the_projection_brings_speeding_up_to_the_classs_own_limit(cls):
    acc = TABLE[cls][0]
    p = straight(2.0, acc + 1.0, n=20)
    res = project(p[None], DT, cls)
    assert res.success[0]
    out = res.trajectories_m[0]
    a_lon = audit(out, DT, cls).values["longitudinal_acceleration"]
    assert a_lon.max() <= acc + 1e-6  # within its own limit, not the vehicle's 11.5
    assert a_lon.max() >= acc - 0.2  # and no further than needed
