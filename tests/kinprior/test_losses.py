import numpy as np
import pytest

from kinprior.feasibility.audit import audit
from tests.helpers import circle

torch = pytest.importorskip("torch")

from kinprior.losses import acceleration_loss, curvature_loss, jerk_loss, physics_losses  # noqa: E402  (needs torch)

DT = 0.1


def t64(x):
    return torch.tensor(np.asarray(x), dtype=torch.float64)


def straight(speed=10.0, n=30):
    t = np.arange(n) * DT
    return np.stack([speed * t, np.zeros(n)], -1)


def test_identical_prediction_has_zero_consistency_and_feasible_zero_hinge():
    p = t64(circle(25.0, 12.0, DT, 30))
    losses = physics_losses(p, p, DT, "vehicle")
    for name in (
        "acceleration_consistency",
        "jerk_consistency",
        "curvature_consistency",
        "acceleration_feasibility",
        "jerk_feasibility",
        "curvature_feasibility",
    ):
        assert getattr(losses, name).item() == pytest.approx(0.0, abs=1e-12), name


def test_hand_made_acceleration_consistency():
    gt = straight(10.0, 5)
    pred = gt.copy()
    pred[2, 0] += 0.001  # a = (+0.1, -0.2, +0.1) m/s^2 at entries 0, 1, 2 (0.001 / 0.01)
    cons, feas = acceleration_loss(t64(pred), t64(gt), DT, reduction="none")
    # Huber(delta=1) of small errors is e^2 / 2
    np.testing.assert_allclose(cons.numpy(), [0.5 * 0.1**2, 0.5 * 0.2**2, 0.5 * 0.1**2], rtol=1e-9)
    assert feas.abs().max().item() == 0.0


def test_feasibility_equals_the_audit_excess():
    p = circle(10.0, 15.0, DT, 20)  # lateral 22.5 m/s^2, curvature 0.1
    rep = audit(p, DT, "vehicle")
    _, feas = acceleration_loss(t64(p), None, DT, "vehicle", reduction="none")
    expected = (
        rep.excess["total_acceleration"] + rep.excess["longitudinal_acceleration"] + rep.excess["lateral_acceleration"]
    )
    np.testing.assert_allclose(feas.numpy(), expected, rtol=1e-12, atol=1e-12)
    fast = straight(10.0, 20)
    fast[10:, 1] += np.cumsum(np.full(10, 0.3))  # jerk spike
    rep = audit(fast, DT, "vehicle")
    _, jf = jerk_loss(t64(fast), None, DT, "vehicle", reduction="none")
    np.testing.assert_allclose(jf.numpy(), rep.excess["jerk"], rtol=1e-12, atol=1e-12)


def circle_curvature(radius_m, speed_mps, eps_mps):
    """Closed form of the discrete curvature on a uniformly sampled circle: step angle
    phi = v dt / R, chord speed |v_k| = 2 R sin(phi / 2) / dt, |c_k| = |v_k| cos(phi / 2),
    |a_k| = 2 |v_k| sin(phi / 2) / dt with a_k perpendicular to c_k, so
    kappa = |c| |a| / (|c|^2 + eps^2)^(3/2)."""
    phi = speed_mps * DT / radius_m
    chord = 2 * radius_m * np.sin(phi / 2) / DT
    c, a = chord * np.cos(phi / 2), 2 * chord * np.sin(phi / 2) / DT
    return c * a / (c**2 + eps_mps**2) ** 1.5


def test_curvature_terms_against_the_closed_form():
    """Consistency: Huber of the difference of two circles' curvatures (loss eps, 0.5 m/s);
    feasibility: the excess of a 2.5 m circle over the vehicle's 0.3 1/m (audit eps, 1e-3 m/s),
    which is the only limit it breaks (lateral 3.6 m/s^2, yaw rate 1.2 rad/s)."""
    from kinprior.feasibility.audit import AUDIT_CURVATURE_EPS_MPS
    from kinprior.kinematics import CURVATURE_EPS_MPS

    pred, gt = circle(2.5, 3.0, DT, 20), circle(4.0, 3.0, DT, 20)
    cons, feas = curvature_loss(t64(pred), t64(gt), DT, "vehicle", reduction="none")
    d = circle_curvature(2.5, 3.0, CURVATURE_EPS_MPS) - circle_curvature(4.0, 3.0, CURVATURE_EPS_MPS)
    assert abs(d) < 1.0  # Huber(delta = 1) is d^2 / 2 here
    np.testing.assert_allclose(cons.numpy(), np.full(18, 0.5 * d**2), rtol=1e-9)
    excess = circle_curvature(2.5, 3.0, AUDIT_CURVATURE_EPS_MPS) - 0.3
    assert excess > 0.09
    np.testing.assert_allclose(feas.numpy(), np.full(18, excess), rtol=1e-9)
    rep = audit(pred, DT, "vehicle")
    assert [q for q in rep.excess if rep.violated(q)] == ["curvature"]


def test_masks_drop_entries_that_touch_invalid_points():
    gt = straight(10.0, 10)
    pred = gt.copy()
    pred[5] += [0.0, 2.0]  # a huge kink at point 5 ...
    mask = torch.ones(10, dtype=torch.bool)
    mask[5] = False  # ... on a step marked invalid
    cons, feas = acceleration_loss(t64(pred), t64(gt), DT, mask=mask)
    assert cons.item() == 0.0 and feas.item() == 0.0
    cons_all, _ = acceleration_loss(t64(pred), t64(gt), DT)
    assert cons_all.item() > 1.0


def test_history_prefix_penalises_a_jump_at_step_zero():
    hist = straight(10.0, 4)
    pred = hist[-1] + straight(10.0, 10) + [1.0 + 2.0, 0.0]
    _, with_hist = acceleration_loss(t64(pred), None, DT, history=t64(hist))
    _, without = acceleration_loss(t64(pred), None, DT)
    assert with_hist.item() > 1.0 and without.item() == 0.0


def test_gradients_match_finite_differences_float64():
    rng = np.random.default_rng(0)
    base = circle(8.0, 9.0, DT, 12) + rng.normal(0, 0.05, (12, 2))
    gt = t64(circle(8.0, 9.0, DT, 12))
    hist = t64(circle(8.0, 9.0, DT, 3) - [9.0 * 0.3, 0.0])
    limits = "vehicle"

    def f(x):
        L = physics_losses(x, gt, DT, limits, history=hist)
        return L.total()

    x = t64(base).requires_grad_(True)
    assert torch.autograd.gradcheck(f, (x,), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_batched_shapes_and_finite_gradients_at_standstill():
    p = torch.zeros(2, 3, 15, 2, dtype=torch.float64, requires_grad=True)
    L = physics_losses(p, torch.zeros(2, 3, 15, 2, dtype=torch.float64), DT)
    L.total().backward()
    assert torch.isfinite(p.grad).all()


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"dt_s": 0.0}, "dt_s"),
        ({"pred": torch.zeros(2, 2, dtype=torch.float64)}, "at least"),
        ({"pred": torch.full((5, 2), float("nan"), dtype=torch.float64)}, "NaN"),
        ({"mask": torch.ones(3, dtype=torch.bool)}, "mask must have shape"),
        ({"reduction": "median"}, "reduction"),
    ],
)
def test_bad_arguments(kwargs, match):
    args = {"pred": t64(straight(10.0, 6)), "target": None, "dt_s": DT} | kwargs
    with pytest.raises(ValueError, match=match):
        jerk_loss(**args)


@pytest.mark.parametrize("with_history", [True, False])
@pytest.mark.parametrize("cls", ["vehicle", "cyclist", "pedestrian"])
def test_physics_losses_equal_the_standalone_losses(cls, with_history):
    """physics_losses takes the kinematics once for all its terms; each standalone loss takes its
    own. Values bit-equal, gradients equal within float64 rounding (the shared differences add
    the terms' gradients in another order), on noisy fast trajectories with masked steps."""
    from kinprior.core.limits import resolve_limits
    from kinprior.losses import feasibility_hinge

    rng = np.random.default_rng(7)
    base = np.stack([circle(r, v, DT, 14) for r, v in ((6.0, 15.0), (30.0, 4.0), (3.0, 1.0))])
    pred0 = base + rng.normal(0.0, 0.4, base.shape)
    gt = t64(base + rng.normal(0.0, 0.05, base.shape))
    mask = torch.ones(3, 14, dtype=torch.bool)
    mask[1, 9:] = False
    hist = t64(np.concatenate([base[:, :1] - [1.0, 0.2], base[:, :1] - [0.5, 0.1]], axis=1)) if with_history else None

    def grads(fn):
        x = t64(pred0).requires_grad_(True)
        values = fn(x)
        torch.stack([v.sum() for v in values]).sum().backward()
        return [v.detach() for v in values], x.grad

    def together(x):
        return physics_losses(x, gt, DT, cls, mask=mask, history=hist).terms()

    def apart(x):
        a = acceleration_loss(x, gt, DT, cls, mask=mask, history=hist)
        j = jerk_loss(x, gt, DT, cls, mask=mask, history=hist)
        c = curvature_loss(x, gt, DT, cls, mask=mask, history=hist)
        m = torch.cat([torch.ones(3, 0 if hist is None else 2, dtype=torch.bool), mask], -1)
        valid_v = (m[:, 1:] & m[:, :-1])[:, -14:]
        v = feasibility_hinge("velocity", x, DT, resolve_limits(cls), valid_v, hist)
        return [a[0], a[1], j[0], j[1], c[0], c[1], v.sum() / valid_v.sum()]

    (va, ga), (vb, gb) = grads(together), grads(apart)
    for x, y in zip(va, vb):
        assert torch.equal(x, y)
    assert sum(float(v) for v in va[1::2]) > 0  # the acceleration, jerk and curvature hinges
    if cls == "pedestrian":  # 15 m/s: over a pedestrian's speed limit, so the velocity hinge too
        assert float(va[6]) > 0
    torch.testing.assert_close(ga, gb, rtol=1e-12, atol=1e-12)
