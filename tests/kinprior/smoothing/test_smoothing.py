import numpy as np
import pytest

from kinprior import kinematics as K
from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track
from kinprior.smoothing import (
    DEFAULT_NOISE,
    SmootherNoise,
    fit_noise,
    hold_heading,
    smooth_batch,
    smooth_tracks,
)
from kinprior.smoothing.batched import pack_tracks
from tests.helpers import circle

STATE_FIELDS = [
    "position_m",
    "velocity_mps",
    "acceleration_mps2",
    "jerk_mps3",
    "speed_mps",
    "heading_rad",
    "curvature_1pm",
    "yaw_rate_radps",
]


def random_tracks(rng, n_tracks=40, city_offset=1e5):
    tracks = []
    for i in range(n_tracks):
        n = int(rng.integers(2, 40))
        t = 1e9 + np.cumsum(rng.uniform(0.05, 0.3, n))  # irregular, large absolute times
        heading = rng.uniform(-np.pi, np.pi)
        speed = rng.uniform(0, 20)
        s = speed * (t - t[0]) + 0.5 * rng.normal() * (t - t[0]) ** 2
        p = s[:, None] * [np.cos(heading), np.sin(heading)] + city_offset + rng.normal(0, 0.1, (n, 2))
        missed = rng.random(n) < 0.15
        missed[rng.integers(n)] = False
        p[missed] = np.nan
        cls = ["vehicle", "pedestrian", "cyclist", "large_vehicle"][i % 4]
        tracks.append(Track(str(i), t, p, cls, yaw_rad=None if i % 3 else np.full(n, heading)))
    return tracks


def test_batched_agrees_with_filterpy_to_1e9(rng):
    tracks = random_tracks(rng)
    ref = smooth_tracks(tracks, method="filterpy")
    fast = smooth_tracks(tracks, method="batched")
    for a, b in zip(ref, fast):
        for f in STATE_FIELDS:
            np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=0, atol=1e-9, err_msg=f)
        # covariances: the RTS gain inverts the predicted covariance, ill-conditioned right after
        # the diffuse prior; LAPACK (filterpy) and the closed-form adjugate round differently there
        scale = np.abs(a.covariance).max()
        np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-7, atol=1e-9 * scale)
        np.testing.assert_allclose(b.speed_std_mps, a.speed_std_mps, rtol=1e-7)
        assert a.flags == b.flags


def test_padding_changes_nothing(rng):
    tracks = random_tracks(rng, 6)
    alone = [smooth_tracks([tr])[0] for tr in tracks]
    together = smooth_tracks(tracks)
    for a, b in zip(alone, together):
        np.testing.assert_allclose(a.velocity_mps, b.velocity_mps, atol=1e-12)
        np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-12, atol=1e-15)


def test_smoothing_beats_raw_differences_on_noisy_circle(rng):
    p_true = circle(25.0, 12.0, 0.1, 80)
    z = p_true + rng.normal(0, 0.1, p_true.shape)
    tr = Track("c", np.arange(80) * 0.1, z, "vehicle")
    (st,) = smooth_tracks([tr])
    raw = K.trajectory_kinematics(z, 0.1)
    inner = slice(5, -5)
    raw_err = np.sqrt(np.mean((raw.speed_mps[inner] - 12.0) ** 2))
    sm_err = np.sqrt(np.mean((st.speed_mps[inner] - 12.0) ** 2))
    assert sm_err * 5 < raw_err, (sm_err, raw_err)
    assert sm_err < 0.15
    lat_err = np.sqrt(np.mean((st.lateral_acceleration_mps2[inner] - 5.76) ** 2))
    assert lat_err < 0.5
    np.testing.assert_allclose(np.median(st.curvature_1pm[inner]), 0.04, rtol=0.05)


def test_missed_observations_are_skipped_not_interpolated():
    t = np.arange(30) * 0.1
    p = np.stack([10.0 * t, np.zeros_like(t)], -1)
    gappy = p.copy()
    gappy[10:15] = np.nan
    noise = SmootherNoise(0.1, 2.0)
    (full,) = smooth_tracks([Track("a", t, p)], noise=noise)
    (gap,) = smooth_tracks([Track("a", t, gappy)], noise=noise)
    assert np.all(np.isfinite(gap.position_m))
    assert not gap.observed[10:15].any()
    # uncertainty grows inside the gap: the filter has no measurement there
    assert gap.position_std_m[12, 0] > 1.4 * full.position_std_m[12, 0]
    np.testing.assert_allclose(gap.position_m[12], p[12], atol=0.05)


def test_irregular_dt_equals_dropping_rows():
    t = np.arange(30) * 0.1
    p = np.stack([5.0 * t + 0.5 * t**2, 2.0 * t], -1)
    keep = np.ones(30, dtype=bool)
    keep[[4, 9, 10, 17]] = False
    nanned = p.copy()
    nanned[~keep] = np.nan
    (a,) = smooth_tracks([Track("a", t, nanned)])
    (b,) = smooth_tracks([Track("b", t[keep], p[keep])])
    np.testing.assert_allclose(a.velocity_mps[keep], b.velocity_mps, atol=1e-9)


def test_city_frame_coordinates_keep_precision():
    t = np.arange(40) * 0.1
    p = np.stack([8.0 * t, np.zeros_like(t)], -1)
    (near,) = smooth_tracks([Track("a", t, p)])
    (far,) = smooth_tracks([Track("b", t, p + [3e5, -4e6])])
    np.testing.assert_allclose(far.velocity_mps, near.velocity_mps, atol=1e-8)


def test_one_and_two_point_tracks_are_flagged_not_nan():
    one = Track("one", [0.0], [[1.0, 2.0]], "pedestrian")
    two = Track("two", [0.0, 0.1], [[0.0, 0.0], [1.0, 0.0]], "vehicle")
    s1, s2 = smooth_tracks([one, two])
    assert "single_observation" in s1.flags and "no_acceleration" in s1.flags
    assert "no_acceleration" in s2.flags and "single_observation" not in s2.flags
    for st in (s1, s2):
        for f in STATE_FIELDS:
            assert np.all(np.isfinite(getattr(st, f))), f


def test_track_without_observation_is_an_error():
    with pytest.raises(KinpriorInputError, match="no observed position"):
        smooth_tracks([Track("x", [0.0, 0.1], [[np.nan, np.nan]] * 2)])


def test_hold_heading_holds_and_backfills():
    heading = np.array([9.0, 9.0, 0.5, 0.6, 9.0, 9.0, 0.7])
    speed = np.array([0.0, 0.1, 2.0, 2.0, 0.1, 0.0, 3.0])
    held, defined = hold_heading(heading, speed, 0.6)
    np.testing.assert_array_equal(held, [0.5, 0.5, 0.5, 0.6, 0.6, 0.6, 0.7])
    assert defined
    held, defined = hold_heading(heading, np.zeros(7), 0.6)
    assert not defined and np.all(held == 0)
    held, _ = hold_heading(heading, speed, 0.6, yaw_rad=np.full(7, -1.0))
    np.testing.assert_array_equal(held, [-1, -1, 0.5, 0.6, -1, -1, 0.7])


def test_filterpy_q_matches_closed_form():
    from filterpy.common import Q_continuous_white_noise

    from kinprior.smoothing.model import process_noise

    for dt in (0.05, 0.1, 0.37):
        ref = Q_continuous_white_noise(dim=3, dt=dt, spectral_density=4.0)
        np.testing.assert_allclose(process_noise(np.asarray(dt), 4.0), ref, rtol=1e-14)


def test_fit_noise_recovers_the_simulation(rng):
    sigma_p, sigma_j, dt = 0.2, 1.5, 0.1
    tracks = []
    for i in range(60):
        n = 60
        # exact discretisation of white-noise jerk: sample w ~ N(0, Q) per step
        from kinprior.smoothing.model import process_noise, transition_matrix

        F, Q = transition_matrix(np.asarray(dt)), process_noise(np.asarray(dt), sigma_j**2)
        L = np.linalg.cholesky(Q)
        s = np.zeros((3, 2))
        s[1] = rng.normal(0, 5, 2)
        xs = []
        for _ in range(n):
            s = F @ s + L @ rng.normal(size=(3, 2))
            xs.append(s[0].copy())
        z = np.array(xs) + rng.normal(0, sigma_p, (n, 2))
        tracks.append(Track(str(i), np.arange(n) * dt, z))
    fitted = fit_noise(tracks)
    assert fitted.sigma_position_m == pytest.approx(sigma_p, rel=0.1)
    assert fitted.sigma_jerk_mps3 == pytest.approx(sigma_j, rel=0.25)


def test_descriptor_state_is_causal(rng):
    """At the last observed row the smoothed state equals the causal filter's: no future leaks."""
    tracks = random_tracks(rng, 10)
    packed = pack_tracks(tracks, [DEFAULT_NOISE["vehicle"]] * 10)
    packed.pop("origins")
    res = smooth_batch(**packed)
    for i, tr in enumerate(tracks):
        k = int(np.flatnonzero(tr.observed)[-1])
        np.testing.assert_allclose(res.states[i, k], res.filtered_states[i, k], atol=1e-12)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), "x"])
def test_bad_noise_rejected(bad):
    with pytest.raises(KinpriorInputError, match="sigma_position_m"):
        SmootherNoise(sigma_position_m=bad)


def test_unknown_method_rejected():
    with pytest.raises(KinpriorInputError, match="method"):
        smooth_tracks([Track("a", [0.0], [[0.0, 0.0]])], method="magic")
