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


def _rows(style: str, cls: str, margin: float):
    P = ca.SX.sym("p", T, 2)
    xp = K.backend_of(P)
    px, py = xp.components(P)
    d = K.differences(px, py, DT, T, xp)
    R = ca.SX.sym("R", int(d.cx.shape[0]))
    return P, solver_rows(d, R, default_limits(cls), margin, style)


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


@pytest.mark.parametrize("cls", ["vehicle", "cyclist", "pedestrian", "large_vehicle"])
def test_each_style_scales_its_rows_as_documented(cls):
    """``"ipm"``: every row O(1), a norm's bound ``m^2`` and a signed row's larger kept side ``m``;
    ``"ipopt"``: a norm scaled by ``2 u`` and signed rows in m/s^2 (scale 1)."""
    lim, m = default_limits(cls), 0.95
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


@pytest.mark.parametrize("turn", [1.0, -1.0], ids=["left", "right"])
def test_turning_rows_by_hand_on_a_circle(turn):
    """A vehicle on a circle of radius 2 m at 5 m/s (curvature 0.5 > 0.3, above the gate): the
    entries' cross product by hand, ``cross = |c| |a|`` with ``|c| = rho sin(theta) / dt`` and
    ``|a| = 2 rho (1 - cos(theta)) / dt^2`` (``theta = s dt / rho``), read back from the rows
    (``(r_+ - r_-) u R / 2``, R = 1); the side turned towards is violated, the other is not."""
    lim = default_limits("vehicle")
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
    u = FEASIBLE_SET["curvature"].upper_limit(lim)
    np.testing.assert_allclose((rp - rm) * u / 2, turn * cross, rtol=1e-9)
    violated, kept = (rp, rm) if turn > 0 else (rm, rp)
    assert np.all(violated > 0) and np.all(kept < 0)


def test_solver_rows_are_immutable():
    """A row is shared between the solvers' setups: its bounds cannot be changed in place."""
    import dataclasses

    _, rows = _rows("ipm", "vehicle", 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rows[0].upper = 0.0
