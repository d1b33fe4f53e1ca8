import math

import numpy as np
import pytest

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track
from kinprior.smoothing import SmootherNoise, smooth_tracks
from kinprior.smoothing.descriptor import DESCRIPTOR_CLIP, describe_smoothed, descriptor_scales, physics_descriptor
from tests.helpers import circle

#: lidar-grade noise (the vehicle default before it was tuned on Argoverse 1's box-centre tracker)
LIDAR = SmootherNoise(0.1, 2.0, 15.0, 4.0)


def test_circle_descriptor_values_world_and_agent_frame():
    p = circle(25.0, 12.0, 0.1, 60)
    (st,) = smooth_tracks([Track("c", np.arange(60) * 0.1, p, "vehicle")], noise=LIDAR)
    world = describe_smoothed([st], frame="world")
    agent = describe_smoothed([st], frame="agent")
    v, ax, ay, hx, hy, kappa = agent.raw[0]
    # The descriptor is the causal estimate at the last point. On a circle the acceleration
    # vector turns (jerk v w^2 = 2.8 m/s^3), which the constant-acceleration model follows with
    # a lag of about j / w_n^2 (w_n = (q / r)^(1/6) = 2.7 rad/s): a few per cent on speed and a
    # spurious ~1.2 m/s^2 along the heading. Mid-track the smoothed values are exact to 0.1 %.
    assert v == pytest.approx(12.0, rel=0.03)
    assert ax == pytest.approx(0.0, abs=1.5)
    assert ay == pytest.approx(5.76, rel=0.05)  # centripetal, to the left
    assert (hx, hy) == pytest.approx((1.0, 0.0), abs=1e-9)
    assert kappa == pytest.approx(0.04, rel=0.1)
    assert st.speed_mps[30] == pytest.approx(12.0, rel=1e-3)
    assert st.curvature_1pm[30] == pytest.approx(0.04, rel=0.01)
    # frame changes rotate vectors only: |a|, speed and curvature are the same
    assert np.hypot(*world.raw[0, 1:3]) == pytest.approx(np.hypot(ax, ay), rel=1e-12)
    assert world.raw[0, 5] == pytest.approx(kappa, rel=1e-12)
    heading_end = 12.0 / 25.0 * 5.9
    assert math.atan2(world.raw[0, 4], world.raw[0, 3]) == pytest.approx(heading_end, abs=0.01)


def test_default_vehicle_noise_lags_more_on_a_clean_circle_within_bounds():
    """The vehicle default (0.3 m / 2 m/s^3, tuned on Argoverse 1) has a lower bandwidth
    (w_n = (q / r)^(1/6) = 1.9 rad/s): on the noise-free 25 m / 12 m/s circle the causal lag
    j / w_n^2 roughly doubles against lidar-grade noise; still within 6 % on speed at the end."""
    p = circle(25.0, 12.0, 0.1, 60)
    (st,) = smooth_tracks([Track("c", np.arange(60) * 0.1, p, "vehicle")])
    (lidar,) = smooth_tracks([Track("c", np.arange(60) * 0.1, p, "vehicle")], noise=LIDAR)
    assert st.speed_mps[-1] == pytest.approx(12.0, rel=0.06)
    assert abs(st.speed_mps[-1] - 12.0) > abs(lidar.speed_mps[-1] - 12.0)
    assert st.speed_mps[30] == pytest.approx(12.0, rel=1e-3)  # mid-track the RTS pass removes the lag


def test_descriptor_curvature_is_gated_at_standstill():
    """A parked car's jitter: curvature is noise over v^2; below the gate it shrinks to ~0."""
    rng = np.random.default_rng(3)
    t = np.arange(20) * 0.1
    p = np.c_[0.03 * t, np.zeros(20)] + rng.normal(0, 0.1, (20, 2))
    (st,) = smooth_tracks([Track("parked", t, p, "vehicle")])
    d = describe_smoothed([st])
    assert st.speed_mps[-1] < descriptor_scales("vehicle").gate_speed_mps
    assert abs(d.normalised[0, 5]) < 0.05
    assert d.raw[0, 5] == st.curvature_1pm[-1]
    # without a curvature, physics_descriptor gates like the audit: kappa = 0 below the gate
    slow = physics_descriptor(np.array([[0.3, 0.0]]), np.array([[0.0, 1.0]]), np.zeros(1), descriptor_scales("vehicle"))
    assert slow.raw[0, 5] == 0.0
    fast = physics_descriptor(
        np.array([[10.0, 0.0]]), np.array([[0.0, 1.0]]), np.zeros(1), descriptor_scales("vehicle")
    )
    assert fast.raw[0, 5] == pytest.approx(0.01, rel=1e-2)  # eps regulariser


def test_normalisation_uses_class_limits_and_clips():
    scales = descriptor_scales("vehicle")
    d = physics_descriptor(
        np.array([[25.0, 0.0], [200.0, 0.0]]), np.array([[0.0, 1.15], [0.0, 0.0]]), np.zeros(2), scales
    )
    assert d.normalised[0, 0] == pytest.approx(25.0 / scales.speed_mps)
    assert d.normalised[0, 2] == pytest.approx(1.15 / scales.acceleration_mps2)
    assert d.normalised[1, 0] == DESCRIPTOR_CLIP
    assert d.raw[1, 0] == 200.0


def test_pedestrian_curvature_scale_is_finite():
    assert math.isfinite(descriptor_scales("pedestrian").curvature_1pm)


def test_target_frame_heading_override():
    v = np.array([[0.0, 10.0]])
    a = np.array([[0.0, 2.0]])
    d = physics_descriptor(v, a, np.array([math.pi / 2]), descriptor_scales("vehicle"), frame_heading_rad=math.pi / 2)
    np.testing.assert_allclose(d.raw[0, :5], [10.0, 2.0, 0.0, 1.0, 0.0], atol=1e-12)


def test_bad_shapes_rejected():
    with pytest.raises(KinpriorInputError, match="velocity"):
        physics_descriptor(np.zeros((2, 3)), np.zeros((2, 2)), np.zeros(2), descriptor_scales("vehicle"))


def test_bad_frame_rejected():
    with pytest.raises(KinpriorInputError, match="frame"):
        describe_smoothed([], frame="ego")
