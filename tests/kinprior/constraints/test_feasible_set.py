"""The feasible set is declared once: the audit, the strict check, both projection solvers and
the torch losses follow a constraint added to it or removed from it; and the losses' hinges are
positive exactly where the audit reports an excess."""

import numpy as np
import pytest
import torch

from kinprior.constraints import FEASIBLE_SET, KINDS, Constraint, ConstraintKind, FeasibleSet
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import default_limits
from kinprior.feasibility.audit import audit
from kinprior.feasibility.strict import is_feasible
from kinprior.losses import physics_losses
from kinprior.projection.project import project
from tests.helpers import circle

DT = 0.1


def velocity_y(d):
    """A test constraint's value: the y component of the velocity (module level: picklable)."""
    return d.vy


def _jerky(n: int = 30) -> np.ndarray:
    """(n, 2) a straight run at 10 m/s whose acceleration flips +-4 m/s^2 every step: jerk 80 m/s^3
    (> 50), every other vehicle limit met."""
    a = 4.0 * (-1.0) ** np.arange(n - 2)
    v = 10.0 + np.concatenate([[0.0], np.cumsum(a) * DT])
    x = np.concatenate([[0.0], np.cumsum(v) * DT])
    return np.stack([x, np.zeros(n)], -1)


def test_removing_a_constraint_is_followed_everywhere():
    y = _jerky()
    full, no_jerk = FEASIBLE_SET, FEASIBLE_SET.without("jerk")
    assert "jerk" not in no_jerk.names and len(no_jerk) == len(full) - 1

    rep = audit(y, DT, "vehicle")
    assert not rep.strictly_feasible and rep.violated("jerk") and not rep.violated("total_acceleration")
    rep2 = audit(y, DT, "vehicle", feasible_set=no_jerk)
    assert rep2.strictly_feasible and "jerk" not in rep2.values
    assert not is_feasible(y, DT, "vehicle", dtype=np.float64)
    assert is_feasible(y, DT, "vehicle", dtype=np.float64, feasible_set=no_jerk)

    for solver in ("ipm", "ipopt"):
        moved = project(y[None], DT, "vehicle", solver=solver)
        assert moved.success[0] and moved.max_change_m[0] > 1e-3
        kept = project(y[None], DT, "vehicle", solver=solver, feasible_set=no_jerk)
        assert kept.status[0] == "feasible_input" and np.array_equal(kept.trajectories_m[0], y)

    t = torch.tensor(y)[None]
    assert physics_losses(t, None, DT, "vehicle").jerk_feasibility > 0
    assert physics_losses(t, None, DT, "vehicle", feasible_set=no_jerk).jerk_feasibility == 0


def test_adding_a_constraint_is_followed_everywhere():
    # |v_y| <= 6 m/s, borrowing the lateral-acceleration field for its bound (11.5 for a vehicle
    # would not bind; the cyclist's 8 m/s^2 field -> 8 m/s)
    extra = FEASIBLE_SET.with_constraint(
        Constraint(
            "velocity_y",
            ConstraintKind.ABS,
            1,
            "max_lateral_acceleration_mps2",
            scalar=velocity_y,
            loss_group="velocity",
        )
    )
    n = 30
    y = np.stack([np.arange(n) * 0.7, np.arange(n) * 0.9], -1)  # 7 m/s along x, 9 m/s along y
    assert audit(y, DT, "cyclist").strictly_feasible
    rep = audit(y, DT, "cyclist", feasible_set=extra)
    assert not rep.strictly_feasible and rep.violated("velocity_y")
    assert rep.quantities[-1] == "velocity_y" and rep.quantities[rep.worst_quantity] == "velocity_y"
    assert not is_feasible(y, DT, "cyclist", dtype=np.float64, feasible_set=extra)

    for solver in ("ipm", "ipopt"):
        res = project(y[None], DT, "cyclist", solver=solver, feasible_set=extra)
        assert res.success[0], res.status
        vy = np.diff(res.trajectories_m[0, :, 1]) / DT
        assert np.abs(vy).max() <= 8.0 + 1e-9 and np.abs(vy).max() > 7.9  # onto the bound, not far inside
        assert audit(res.trajectories_m[0], DT, "cyclist", feasible_set=extra).strictly_feasible
    # the default set leaves the input alone
    assert project(y[None], DT, "cyclist").status[0] == "feasible_input"

    t = torch.tensor(y)[None]
    assert physics_losses(t, None, DT, "cyclist").velocity_feasibility == 0
    v = physics_losses(t, None, DT, "cyclist", feasible_set=extra).velocity_feasibility
    assert v == pytest.approx(1.0, rel=1e-9)  # |9 - 8| on every step


def test_the_set_refuses_duplicates_and_bad_declarations():
    with pytest.raises(KinpriorInputError, match="duplicate"):
        FeasibleSet(FEASIBLE_SET.constraints + (FEASIBLE_SET["speed"],))
    with pytest.raises(KinpriorInputError, match="not a field"):
        Constraint("x", ConstraintKind.ABS, 1, "max_nonsense", scalar=velocity_y)
    with pytest.raises(KinpriorInputError, match="order 2"):
        Constraint("x", ConstraintKind.TURNING, 1, "max_curvature_1pm")
    with pytest.raises(KinpriorInputError, match="no constraint"):
        FEASIBLE_SET.without("nonsense")
    with pytest.raises(KinpriorInputError, match="kind must be one of"):
        Constraint("x", "nonsense", 1, "max_speed_mps")


def test_the_kind_is_an_enum_and_its_value_is_taken():
    """Every constraint's kind is a :class:`ConstraintKind` (a ``str``, equal to its value); a
    declaration by value is converted, and equals the one by member."""
    assert all(isinstance(c.kind, ConstraintKind) for c in FEASIBLE_SET)
    assert KINDS == tuple(k.value for k in ConstraintKind)
    speed = FEASIBLE_SET["speed"]
    by_value = Constraint(
        speed.name, speed.kind.value, speed.order, speed.upper, vector=speed.vector, loss_group=speed.loss_group
    )
    assert by_value.kind is ConstraintKind.NORM and by_value == speed and hash(by_value) == hash(speed)


def _family(rng: np.random.Generator, n: int, lim, T: int = 20) -> np.ndarray:
    """(n, T, 2) smooth-ish random trajectories whose quantities straddle the class limits:
    speeds up to 1.2 v_max, accelerations and turns up to about twice the limits, some noise."""
    out = np.empty((n, T, 2))
    k_max = lim.max_curvature_1pm if np.isfinite(lim.max_curvature_1pm) else 1.0
    for i in range(n):
        v0 = rng.uniform(0, 1.2 * lim.max_speed_mps) * rng.uniform(0, 1)
        a_lon = rng.uniform(-2, 2) * lim.max_total_acceleration_mps2 * rng.uniform(0, 1) ** 2
        kappa = rng.uniform(-2, 2) * k_max * rng.uniform(0, 1) ** 2
        noise = rng.choice([0.0, 0.0, 0.0, 0.001, 0.005])
        v = np.maximum(v0 + a_lon * np.arange(T) * DT, 0.0)
        yaw = np.cumsum(kappa * v * DT)
        steps = np.stack([v * np.cos(yaw), v * np.sin(yaw)], -1) * DT
        out[i] = np.cumsum(steps, 0) + rng.normal(0, noise, (T, 2))
    return out


@pytest.mark.parametrize("cls", ["vehicle", "cyclist", "pedestrian"])
def test_loss_hinges_are_positive_exactly_where_the_audit_reports_an_excess(cls):
    rng = np.random.default_rng(7)
    lim = default_limits(cls)
    y = np.concatenate([_family(rng, 1500, lim), circle(3.2, 2.0, DT, 20)[None]])
    rep = audit(y, DT, cls)
    # the stated tolerance: trajectories whose worst |value| / limit is within 1e-9 of 1 are
    # left out (float rounding decides them either way)
    ratio = np.abs(rep.worst_value) / rep.worst_limit
    clear = np.abs(ratio - 1.0) > 1e-9
    t = torch.tensor(y, requires_grad=True)
    pl = physics_losses(t, None, DT, lim, reduction="none")
    per_traj = (
        pl.velocity_feasibility.sum(-1)
        + pl.acceleration_feasibility.sum(-1)
        + pl.jerk_feasibility.sum(-1)
        + pl.curvature_feasibility.sum(-1)
    )
    hinge_on = (per_traj > 0).detach().numpy()
    assert (~rep.strictly_feasible).sum() > 200 and rep.strictly_feasible.sum() > 200  # both sides sampled
    np.testing.assert_array_equal(hinge_on[clear], ~rep.strictly_feasible[clear])
    per_traj.sum().backward()
    assert torch.isfinite(t.grad).all()


def test_tight_slow_circle_is_penalised_where_the_audit_flags_it():
    """The issue's case: a 3.2 m-radius circle at 2 m/s (curvature 0.31 > 0.3) was judged
    infeasible by the audit and free by the loss's 0.5 m/s-regularised curvature."""
    y = circle(3.2, 2.0, DT, 30)
    rep = audit(y, DT, "vehicle")
    assert rep.violated("curvature") and not rep.violated("lateral_acceleration")
    assert physics_losses(torch.tensor(y)[None], None, DT, "vehicle").curvature_feasibility > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_hinge_gradients_are_finite_and_bounded_at_standstill(dtype):
    T = 12
    still = torch.zeros(3, T, 2, dtype=dtype)
    still[1] += torch.linspace(0, 1e-4, T, dtype=dtype)[:, None]  # creeping
    still[2, 6:] += 1e-3  # a jitter at standstill
    still.requires_grad_(True)
    pl = physics_losses(still, None, DT, "vehicle")
    total = pl.total()
    total.backward()
    assert torch.isfinite(total) and torch.isfinite(still.grad).all()
    assert still.grad.abs().max() < 1e6


def test_entry_points_reject_coordinates_that_would_overflow():
    y = np.stack([np.arange(10) * 1.0, np.zeros(10)], -1) + 1e300
    for fn in (audit, is_feasible, project):
        with pytest.raises(KinpriorInputError, match="beyond"):
            fn(y, DT, "vehicle")


def test_displacement_scale_by_hand():
    """Moving every point by at most d changes an order-r difference's norm by at most 2^r d / dt^r,
    so the norm's excess times dt^r / 2^r bounds the displacement a fix needs (norms only)."""
    dt = 0.2
    assert FEASIBLE_SET["speed"].displacement_scale(dt) == pytest.approx(dt / 2, rel=1e-15)
    assert FEASIBLE_SET["total_acceleration"].displacement_scale(dt) == pytest.approx(dt**2 / 4, rel=1e-15)
    assert FEASIBLE_SET["jerk"].displacement_scale(dt) == pytest.approx(dt**3 / 8, rel=1e-15)
    assert FEASIBLE_SET["curvature"].displacement_scale(dt) is None
    assert FEASIBLE_SET["lateral_acceleration"].displacement_scale(dt) is None


@pytest.mark.parametrize("cls", ["vehicle", "large_vehicle", "cyclist", "pedestrian"])
def test_holds_is_inclusive_at_every_bound(cls):
    """A value exactly at its bound holds, one just beyond it does not, on each side of every
    constraint (a norm's value is its magnitude, so only its upper side exists); ``excess`` is 0
    at the bound and positive beyond it."""
    lim = default_limits(cls)
    for c in FEASIBLE_SET:
        u, lo = c.upper_limit(lim), c.lower_limit(lim)
        if not (np.isfinite(u) and np.isfinite(lo)):
            continue
        at = [u] if c.kind == ConstraintKind.NORM else [u, -lo]
        beyond = (
            [u * (1 + 1e-9) + 1e-12]
            if c.kind == ConstraintKind.NORM
            else [u * (1 + 1e-9) + 1e-12, -lo * (1 + 1e-9) - 1e-12]
        )
        assert c.holds(np.array(at), lim).all(), (c.name, at)
        assert not c.holds(np.array(beyond), lim).any(), (c.name, beyond)
        np.testing.assert_array_equal(c.excess(np.array(at), lim, lambda x: np.maximum(x, 0.0)), 0.0)
        assert (c.excess(np.array(beyond), lim, lambda x: np.maximum(x, 0.0)) > 0).all(), c.name


def test_an_interval_reports_the_side_of_each_value():
    """``limit_of`` for an interval: the upper bound for values >= 0 (0 included), the lower for
    negative ones (a cyclist speeds up at up to 5 m/s^2 and brakes at up to 8)."""
    lim = default_limits("cyclist")
    c = FEASIBLE_SET["longitudinal_acceleration"]
    assert c.kind == ConstraintKind.INTERVAL
    np.testing.assert_array_equal(c.limit_of(np.array([0.0, 2.0, -2.0, -0.0]), lim), [5.0, 5.0, 8.0, 5.0])
    np.testing.assert_array_equal(FEASIBLE_SET["speed"].limit_of(np.array([0.0, 3.0]), lim), [lim.max_speed_mps] * 2)
