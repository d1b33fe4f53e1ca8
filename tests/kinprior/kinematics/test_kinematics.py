import numpy as np
import pytest

from kinprior import kinematics as K
from tests.helpers import circle

FIELDS = list(K.TrajectoryKinematics.__dataclass_fields__)


def test_circle_closed_form():
    k = K.trajectory_kinematics(circle(25.0, 12.0, 0.1), 0.1)
    np.testing.assert_allclose(k.curvature_1pm, 0.04, rtol=0.02)
    np.testing.assert_allclose(k.lateral_acceleration_mps2, 5.76, rtol=0.02)
    np.testing.assert_allclose(k.yaw_rate_radps, 0.48, rtol=0.02)
    np.testing.assert_allclose(k.speed_mps, 12.0, rtol=0.01)
    np.testing.assert_allclose(k.longitudinal_acceleration_mps2, 0.0, atol=1e-9)


def test_clockwise_circle_has_negative_curvature():
    p = circle(25.0, 12.0)
    p[:, 1] *= -1
    k = K.trajectory_kinematics(p, 0.1)
    assert np.all(k.curvature_1pm < -0.039) and np.all(k.lateral_acceleration_mps2 < -5.6)


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5], ids=["east", "northeast", "southwest"])
def test_straight_line_constant_acceleration(heading):
    t = np.arange(40) * 0.1
    s = 3.0 * t + 0.5 * 2.0 * t**2
    p = s[:, None] * np.array([np.cos(heading), np.sin(heading)]) + 5e4
    k = K.trajectory_kinematics(p, 0.1)
    np.testing.assert_allclose(k.longitudinal_acceleration_mps2, 2.0, atol=1e-6)
    np.testing.assert_allclose(k.lateral_acceleration_mps2, 0.0, atol=1e-6)
    np.testing.assert_allclose(k.curvature_1pm, 0.0, atol=1e-8)
    np.testing.assert_allclose(k.jerk_mps3, 0.0, atol=1e-4)
    np.testing.assert_allclose(k.heading_rad, heading, atol=1e-9)


def test_stationary_point_is_all_zero_and_finite():
    k = K.trajectory_kinematics(np.zeros((10, 2)), 0.1)
    for f in FIELDS:
        value = np.asarray(getattr(k, f))
        assert np.all(np.isfinite(value)), f
    assert np.all(k.speed_mps == 0) and np.all(k.curvature_1pm == 0)


def test_shapes_without_and_with_history(rng):
    p = rng.normal(size=(3, 5, 12, 2))
    k = K.trajectory_kinematics(p, 0.1)
    assert k.velocity_mps.shape == (3, 5, 11, 2)
    assert k.acceleration_mps2.shape == (3, 5, 10, 2)
    assert k.jerk_mps3.shape == (3, 5, 9, 2)
    assert k.curvature_1pm.shape == (3, 5, 10)
    kh = K.trajectory_kinematics(p, 0.1, history_m=rng.normal(size=(4, 2)))
    assert kh.velocity_mps.shape == kh.acceleration_mps2.shape == kh.jerk_mps3.shape == (3, 5, 12, 2)


def test_history_catches_a_jump_at_step_zero():
    hist = np.stack([np.arange(-3, 1) * 1.0, np.zeros(4)], -1)  # 10 m/s along x up to p = 0
    pred = np.stack([np.arange(1, 11) * 1.0 + 2.0, np.zeros(10)], -1)  # starts with a 3 m jump
    k = K.trajectory_kinematics(pred, 0.1, history_m=hist)
    assert k.speed_mps[0] == pytest.approx(30.0)
    assert abs(k.acceleration_mps2[0, 0]) == pytest.approx(200.0)
    no_hist = K.trajectory_kinematics(pred, 0.1)
    assert np.allclose(no_hist.acceleration_mps2, 0.0)


def test_history_entries_match_the_concatenated_trajectory(rng):
    hist, pred = rng.normal(size=(5, 2)), rng.normal(size=(8, 2))
    full = K.trajectory_kinematics(np.concatenate([hist, pred]), 0.1)
    k = K.trajectory_kinematics(pred, 0.1, history_m=hist)
    np.testing.assert_array_equal(k.velocity_mps, full.velocity_mps[-8:])
    np.testing.assert_array_equal(k.curvature_1pm, full.curvature_1pm[-8:])
    np.testing.assert_array_equal(k.jerk_mps3, full.jerk_mps3[-8:])


def test_numpy_torch_casadi_agree(rng):
    torch = pytest.importorskip("torch")
    casadi = pytest.importorskip("casadi")
    p = rng.normal(scale=5.0, size=(4, 15, 2)).cumsum(axis=1)
    hist = rng.normal(size=(3, 2))
    kn = K.trajectory_kinematics(p, 0.1, history_m=hist)
    kt = K.trajectory_kinematics(torch.tensor(p, dtype=torch.float64), 0.1, history_m=torch.tensor(hist))
    for f in FIELDS:
        np.testing.assert_allclose(getattr(kt, f).numpy(), getattr(kn, f), rtol=1e-12, atol=1e-12, err_msg=f)
    sym = casadi.SX.sym("p", 15, 2)
    kc = K.trajectory_kinematics(sym, 0.1, history_m=hist)
    fn = casadi.Function("k", [sym], [getattr(kc, f) for f in FIELDS])
    for i in range(4):
        outs = fn(p[i])
        for f, value in zip(FIELDS, outs):
            expect = getattr(kn, f)[i]
            np.testing.assert_allclose(np.array(value).reshape(expect.shape), expect, rtol=1e-12, atol=1e-12, err_msg=f)


def test_torch_curvature_gradient_is_finite_and_bounded_at_standstill():
    torch = pytest.importorskip("torch")
    p = torch.zeros(8, 2, dtype=torch.float64)
    p = p + 1e-4 * torch.randn(8, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    p.requires_grad_(True)
    k = K.trajectory_kinematics(p, 0.1)
    k.curvature_1pm.abs().sum().backward()
    assert torch.isfinite(p.grad).all()
    assert p.grad.abs().max() < 1e3


@pytest.mark.parametrize("dt", [0.0, -0.1])
def test_bad_dt_raises(dt):
    with pytest.raises(ValueError, match="dt_s must be > 0"):
        K.trajectory_kinematics(np.zeros((5, 2)), dt)


def test_single_point_raises():
    with pytest.raises(ValueError, match="at least 2 points"):
        K.trajectory_kinematics(np.zeros((1, 2)), 0.1)


def test_curvature_terms_by_hand():
    """``cross(c, a) = c_x a_y - c_y a_x`` and ``D = |c|^2 + eps^2`` (kappa = cross / D^(3/2))."""
    cross, D = K.curvature_terms(
        np.array([3.0, 0.0]), np.array([4.0, 2.0]), np.array([1.0, -1.0]), np.array([2.0, 0.5])
    )
    np.testing.assert_allclose(cross, [3 * 2 - 4 * 1, 0 * 0.5 - 2 * -1], rtol=0, atol=0)
    np.testing.assert_allclose(D, [25 + 0.25, 4 + 0.25], rtol=0, atol=1e-15)  # eps = CURVATURE_EPS_MPS = 0.5
    _, D1 = K.curvature_terms(np.array([3.0]), np.array([4.0]), np.array([0.0]), np.array([0.0]), eps_mps=0.1)
    np.testing.assert_allclose(D1, [25.01], rtol=1e-15)


@pytest.mark.parametrize("name", ["numpy", "torch"])
def test_tconcat_joins_batched_series_along_time(name):
    """(2, 3, n) series joined along the last (time) axis, whatever the batch rank."""
    torch = pytest.importorskip("torch")
    a = np.arange(2 * 3 * 4, dtype=float).reshape(2, 3, 4)
    b = -np.arange(2 * 3 * 2, dtype=float).reshape(2, 3, 2)
    xp = K.Backend(name)
    conv = (lambda x: x) if name == "numpy" else torch.tensor
    out = np.asarray(xp.tconcat(conv(a), conv(b)))
    assert out.shape == (2, 3, 6)
    np.testing.assert_array_equal(out[..., :4], a)
    np.testing.assert_array_equal(out[..., 4:], b)


def test_state_prefix_points_by_hand_numpy_and_torch():
    """``[p - v dt - (v - a dt) dt, p - v dt, p]`` written out for one state with every component
    non-zero, and its differences giving the state back (the audit's conventions)."""
    import torch

    p, v, a, dt = np.array([3.0, -1.0]), np.array([12.0, 4.0]), np.array([-2.0, 1.5]), 0.1
    # p1 = p - v dt = (1.8, -1.4); p0 = p1 - (v - a dt) dt = (1.8 - 1.22, -1.4 - 0.385)
    expected = np.array([[0.58, -1.785], [1.8, -1.4], [3.0, -1.0]])
    pre = K.state_prefix(p, v, a, dt)
    np.testing.assert_allclose(pre, expected, atol=1e-12)
    v_diff = np.diff(pre, axis=0) / dt
    np.testing.assert_allclose(v_diff[-1], v, atol=1e-10)
    np.testing.assert_allclose(np.diff(v_diff, axis=0)[0] / dt, a, atol=1e-8)
    pt = K.state_prefix(torch.tensor(p), torch.tensor(v), torch.tensor(a), dt)
    np.testing.assert_allclose(pt.numpy(), expected, atol=1e-12)
    batch = K.state_prefix(np.stack([p, p]), np.stack([v, -v]), np.stack([a, a]), dt)
    assert batch.shape == (2, 3, 2)
    np.testing.assert_allclose(batch[0], expected, atol=1e-12)
    np.testing.assert_allclose(np.diff(batch[1], axis=0)[-1] / dt, -v, atol=1e-10)


@pytest.mark.parametrize("name", ["numpy", "torch", "casadi"])
def test_prepend_history_puts_the_history_first_on_every_backend(name):
    """(H,) history before a (T,) series (a column for CasADi), and broadcast over a batch."""
    from kinprior.kinematics.backend import Backend, prepend_history

    history, series = np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0, 7.0])
    if name == "casadi":
        ca = pytest.importorskip("casadi")
        s = ca.SX.sym("s", 4)
        out = prepend_history(Backend("casadi"), history, s)
        assert out.shape == (7, 1)
        got = np.asarray(ca.Function("f", [s], [out])(series)).ravel()
    elif name == "torch":
        import torch

        got = prepend_history(Backend("torch"), history, torch.tensor(np.stack([series, -series]))).numpy()
        np.testing.assert_array_equal(got[1], np.r_[history, -series])
        got = got[0]
    else:
        got = prepend_history(Backend("numpy"), history, np.stack([series, -series]))
        np.testing.assert_array_equal(got[1], np.r_[history, -series])
        got = got[0]
    np.testing.assert_array_equal(got, np.r_[history, series])


def test_the_direction_regulariser_at_its_own_speed():
    """``c / sqrt(|c|^2 + eps^2)`` with the documented eps = 1e-6 m/s: at |c| = 1e-6 m/s the
    longitudinal part of a unit acceleration along c is 1 / sqrt(2); at 1 m/s it is 1 within 1e-12."""
    ax, ay = np.array([1.0, 1.0]), np.array([0.0, 0.0])
    cx, cy = np.array([1e-6, 1.0]), np.array([0.0, 0.0])
    lon, lat = K.longitudinal_lateral_components(cx, cy, ax, ay)
    assert lon[0] == pytest.approx(2**-0.5, rel=1e-12)
    assert lon[1] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(lat, 0.0)


def test_differences_are_immutable():
    """A trajectory's differences are shared by every constraint judging it: none can replace a
    component in place."""
    import dataclasses

    p = np.cumsum(np.ones((8, 2)), axis=0)
    d = K.differences(p[:, 0], p[:, 1], 0.1, 8, K.backend_of(p))
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.vx = d.vx * 2
