"""The projection solvers' rows (``solver_rows``) against the audit's quantities: a row's
expression times its scale is the constraint's quantity in its own unit (squared for a norm), and
its bounds times the scale are the class's limits, in both scalings."""

from __future__ import annotations

import math

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from kinprior import kinematics as K  # noqa: E402
from kinprior.constraints import FEASIBLE_SET, ConstraintKind  # noqa: E402
from kinprior.constraints.rows import solver_rows  # noqa: E402
from kinprior.core.limits import default_limits  # noqa: E402
from kinprior.feasibility.audit import audit_quantities  # noqa: E402

T, DT = 12, 0.1


def _limits(cls: str):
    """A class's limits; ``"under_one"``: a custom class whose speeding-up and lateral limits are
    below 1 m/s^2 (0.5 and 0.4) and whose braking limit equals its total (so that side is dropped);
    ``"braking_under_one"``: braking at most 0.6 m/s^2, speeding up at the total (dropped)."""
    import dataclasses

    car = default_limits("vehicle")
    if cls == "under_one":
        return dataclasses.replace(
            car,
            max_longitudinal_acceleration_mps2=0.5,
            max_lateral_acceleration_mps2=0.4,
            max_longitudinal_deceleration_mps2=car.max_total_acceleration_mps2,
        )
    if cls == "braking_under_one":  # the other way round: speeding up is dropped, braking kept
        return dataclasses.replace(
            car,
            max_longitudinal_acceleration_mps2=car.max_total_acceleration_mps2,
            max_longitudinal_deceleration_mps2=0.6,
        )
    return default_limits(cls)


def _rows(style: str, cls: str, margin: float):
    P = ca.SX.sym("p", T, 2)
    xp = K.backend_of(P)
    px, py = xp.components(P)
    d = K.differences(px, py, DT, T, xp)
    R = ca.SX.sym("R", int(d.cx.shape[0]))
    return P, solver_rows(d, R, _limits(cls), margin, style)


def _side(bound: float, c, lim, style: str) -> float:
    """A signed row's bound: the limit, or none (inf) where the interior point drops a side that
    the norm the constraint is implied by already keeps (``|x| <= |e|``: a bound at least the
    norm's never binds; documented in ``signed_row``)."""
    if style == "ipm" and c.implied_by and bound >= FEASIBLE_SET[c.implied_by].upper_limit(lim):
        return math.inf
    return bound


@pytest.mark.parametrize("style", ["ipm", "ipopt"])
@pytest.mark.parametrize("cls", ["vehicle", "cyclist", "pedestrian"])
def test_rows_scale_back_to_the_audits_quantities_and_limits(style, cls):
    rng = np.random.default_rng(7)
    p = np.cumsum(rng.normal(0, 0.4, size=(T, 2)) + [1.0, 0.3], axis=0)
    q = audit_quantities(p, DT)
    lim = default_limits(cls)
    P, rows = _rows(style, cls, margin=0.0)
    seen = set()
    for r in rows:
        c = FEASIBLE_SET[r.constraint]
        if c.kind == ConstraintKind.TURNING:
            continue
        seen.add(c.name)
        value = np.asarray(ca.Function("f", [P], [r.expr])(p)).ravel() * r.scale
        want = q[c.name] ** 2 if c.kind == ConstraintKind.NORM else q[c.name]
        np.testing.assert_allclose(value, want, rtol=1e-12, atol=1e-9)
        if c.kind == ConstraintKind.NORM:
            assert r.upper * r.scale == pytest.approx(c.upper_limit(lim) ** 2, rel=1e-12)
        else:
            assert r.upper * r.scale == pytest.approx(_side(c.upper_limit(lim), c, lim, style), rel=1e-12)
            assert -r.lower * r.scale == pytest.approx(_side(c.lower_limit(lim), c, lim, style), rel=1e-12)
    assert {"speed", "total_acceleration", "jerk"} <= seen


def test_a_margin_tightens_every_bound_by_its_share():
    _, loose = _rows("ipm", "cyclist", 0.0)
    _, tight = _rows("ipm", "cyclist", 0.1)
    for a, b in zip(loose, tight):
        if FEASIBLE_SET[a.constraint].kind == ConstraintKind.NORM:
            assert b.upper == pytest.approx(0.81 * a.upper, rel=1e-12)  # (u m)^2, m = 0.9
        elif math.isfinite(a.upper) and FEASIBLE_SET[a.constraint].kind != ConstraintKind.TURNING:
            assert b.upper == pytest.approx(0.9 * a.upper, rel=1e-12)


@pytest.mark.parametrize("cls", ["vehicle", "cyclist", "pedestrian", "large_vehicle", "under_one", "braking_under_one"])
def test_each_style_scales_its_rows_as_documented(cls):
    """``"ipm"``: every row O(1), a norm's bound ``m^2`` and a signed row's larger kept side ``m``
    (also for limits under 1 m/s^2, with the other side dropped); ``"ipopt"``: a norm scaled by
    ``2 u`` and signed rows in m/s^2 (scale 1)."""
    lim, m = _limits(cls), 0.95
    _, ipm = _rows("ipm", cls, 1 - m)
    _, ipopt = _rows("ipopt", cls, 1 - m)
    for r in ipm:
        kind = FEASIBLE_SET[r.constraint].kind
        if kind == ConstraintKind.NORM and math.isfinite(r.upper):
            assert r.upper == pytest.approx(m * m, rel=1e-12)
        elif kind in (ConstraintKind.ABS, ConstraintKind.INTERVAL):
            sides = [x for x in (r.upper, -r.lower) if math.isfinite(x)]  # a side the norm keeps is dropped
            assert max(sides) == pytest.approx(m, rel=1e-12)
    for r in ipopt:
        c = FEASIBLE_SET[r.constraint]
        if c.kind == ConstraintKind.NORM and math.isfinite(c.upper_limit(lim)):
            assert r.scale == pytest.approx(2 * c.upper_limit(lim), rel=1e-12)
        elif c.kind in (ConstraintKind.ABS, ConstraintKind.INTERVAL):
            assert r.scale == 1.0


def test_gate_floor_is_the_documented_smooth_maximum():
    """``max(D, f) - delta / 2 <= D_f <= max(D, f)``, equal to ``f`` at ``D = f`` exactly."""
    from kinprior.constraints.rows import GATE_FLOOR_SMOOTHING, gate_floor

    f = 0.36
    delta = GATE_FLOOR_SMOOTHING * f
    den = np.array([0.0, 0.2, f, 0.5, 4.0, 400.0])
    out = gate_floor(den, f, np.sqrt)
    hi = np.maximum(den, f)
    assert np.all(out <= hi + 1e-15) and np.all(out >= hi - delta / 2 - 1e-15)
    assert out[2] == pytest.approx(f, rel=1e-14)
    assert out[-1] == pytest.approx(400.0 - delta / 2, abs=1e-6)  # far above the floor: D - delta / 2
    assert gate_floor(den, 0.0, np.sqrt) is den  # no floor: untouched


@pytest.mark.parametrize("zero_bound", [False, True], ids=["vehicle", "no_turning_class"])
@pytest.mark.parametrize("turn", [1.0, -1.0], ids=["left", "right"])
def test_turning_rows_by_hand_on_a_circle(turn, zero_bound):
    """A vehicle on a circle of radius 2 m at 5 m/s (curvature 0.5 > 0.3, above the gate): the
    entries' cross product by hand, ``cross = |c| |a|`` with ``|c| = rho sin(theta) / dt`` and
    ``|a| = 2 rho (1 - cos(theta)) / dt^2`` (``theta = s dt / rho``), read back from the rows
    (``(r_+ - r_-) u R / 2``, R = 1; a class allowed no curvature at all, u = 0, is scaled by R
    alone); the side turned towards is violated, the other is not."""
    import dataclasses

    lim = default_limits("vehicle")
    if zero_bound:
        lim = dataclasses.replace(lim, max_curvature_1pm=0.0)
    rho, speed = 2.0, 5.0
    theta = speed * DT / rho
    ang = theta * np.arange(T)
    p = rho * np.stack([np.sin(ang), turn * (1 - np.cos(ang))], -1)
    P = ca.SX.sym("p", T, 2)
    xp = K.backend_of(P)
    px, py = xp.components(P)
    d = K.differences(px, py, DT, T, xp)
    n = int(d.cx.shape[0])
    R = ca.SX.sym("R", n)
    rows = [r for r in solver_rows(d, R, lim, 0.0, "ipm") if r.constraint == "curvature"]
    assert sorted(r.side for r in rows) == [-1, 1]
    (plus,) = [r for r in rows if r.side == 1]
    (minus,) = [r for r in rows if r.side == -1]
    f = ca.Function("f", [P, R], [plus.expr, minus.expr])
    rp, rm = (np.asarray(x).ravel() for x in f(p, np.ones(n)))
    cross = rho * np.sin(theta) / DT * 2 * rho * (1 - np.cos(theta)) / DT**2
    unit = 1.0 if zero_bound else 0.3  # a car's 0.3 1/m; no bound to scale by: 1
    np.testing.assert_allclose((rp - rm) * unit / 2, turn * cross, rtol=1e-9)
    violated, kept = (rp, rm) if turn > 0 else (rm, rp)
    assert np.all(violated > 0) and np.all(kept < 0)


def test_solver_rows_are_immutable():
    """A row is shared between the solvers' setups: its bounds cannot be changed in place."""
    import dataclasses

    _, rows = _rows("ipm", "vehicle", 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rows[0].upper = 0.0


#: The interior point's rows per class, read off the limits table by hand (core/limits.py):
#: the sides (upper, lower) it keeps of the two accelerations the total bounds, None for no
#: row. A side is dropped where its limit is at least the total's: a car's 11.5 are all equal to
#: its total, a large vehicle speeds up at 6 and turns at 7 under its total 9 (braking 9 is not
#: under it), a cyclist speeds up at 5 under 8 (braking and turning 8 are not), a pedestrian's
#: are all 9 = 9. Norms and turning rows: every class has speed, total and jerk rows (a
#: pedestrian's jerk unbounded) and curvature / yaw-rate pairs except the pedestrian (inf).
KEPT_SIDES = {
    "vehicle": {"longitudinal_acceleration": None, "lateral_acceleration": None},
    "large_vehicle": {"longitudinal_acceleration": (True, False), "lateral_acceleration": (True, True)},
    "cyclist": {"longitudinal_acceleration": (True, False), "lateral_acceleration": None},
    "pedestrian": {"longitudinal_acceleration": None, "lateral_acceleration": None},
}


@pytest.mark.parametrize("cls", list(KEPT_SIDES))
def test_the_interior_point_keeps_every_side_that_can_bind(cls):
    """``"ipm"`` rows against :data:`KEPT_SIDES`, written from the limits table by hand: which
    signed rows exist and which of their sides are bounded; the norms' rows (unbounded where the
    limit is inf) and the turning pairs where the class has a finite bound."""
    _, rows = _rows("ipm", cls, 0.0)
    by_name: dict[str, list] = {}
    for r in rows:
        by_name.setdefault(r.constraint, []).append(r)
    for name, sides in KEPT_SIDES[cls].items():
        if sides is None:
            assert name not in by_name, name
        else:
            (r,) = by_name[name]
            assert (math.isfinite(r.upper), math.isfinite(r.lower)) == sides, name
    for name in ("speed", "total_acceleration", "jerk"):
        (r,) = by_name[name]
        assert math.isfinite(r.upper) == (cls != "pedestrian" or name != "jerk"), name
    turning = {"curvature", "yaw_rate"}
    if cls == "pedestrian":
        assert not turning & set(by_name)
    else:
        for name in turning:
            assert sorted(r.side for r in by_name[name]) == [-1, 1], name
    signed = {n for n, s in KEPT_SIDES[cls].items() if s is not None}
    expected = {"speed", "total_acceleration", "jerk"} | signed | (set() if cls == "pedestrian" else turning)
    assert set(by_name) == expected
