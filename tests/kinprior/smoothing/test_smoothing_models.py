"""The stationary model, the curvature gate, per-class noise fitting and ``describe --fit-noise``."""

import json

import numpy as np
import pytest

from kinprior.cli import main as cli_main
from kinprior.core.limits import default_limits
from kinprior.core.tracks import Track
from kinprior.smoothing import DEFAULT_NOISE, SmootherNoise, fit_noise_by_class, gate_curvature, smooth_tracks
from kinprior.smoothing.stationary import stationary_batch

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


def parked(rng, n=30, sigma=0.1, track_id="p", cls="vehicle"):
    t = np.arange(n) * 0.1
    return Track(track_id, t, np.array([3e5, -2e5]) + rng.normal(0, sigma, (n, 2)), cls)


def moving(rng, n=30, speed=8.0, sigma=0.1, track_id="m"):
    t = np.arange(n) * 0.1
    return Track(track_id, t, np.c_[speed * t, 0.2 * t] + rng.normal(0, sigma, (n, 2)), "vehicle")


def test_stationary_position_is_the_precision_weighted_mean(rng):
    """Closed form of the constant-position model: p = (sum z / r^2) / (1 / P0 + n / r^2) with the
    prior mean 0 (the first observation is the origin), var = 1 / (1 / P0 + n / r^2)."""
    n, r, P0 = 25, 0.2, 0.3**2
    z = rng.normal(0, r, (1, n, 2))
    observed = np.ones((1, n), dtype=bool)
    observed[0, [3, 7]] = False
    res = stationary_batch(z, observed, r, P0)
    zo = z[0, observed[0]]
    prec = 1.0 / P0 + zo.shape[0] / r**2
    np.testing.assert_allclose(res.position_m[0], zo.sum(0) / r**2 / prec, rtol=1e-12)
    np.testing.assert_allclose(res.position_var_m2[0], 1.0 / prec, rtol=1e-12)
    # log-likelihood: the sequential innovations' density = the joint density of the observations
    # after the first given it (chain rule), computed here directly
    zs = zo.T  # (2, n_obs)
    m = zs.shape[1]
    cov = np.full((m, m), P0) + np.eye(m) * r**2
    joint = sum(-0.5 * (np.linalg.slogdet(2 * np.pi * cov)[1] + a @ np.linalg.solve(cov, a)) for a in zs)
    first = sum(-0.5 * (np.log(2 * np.pi * (P0 + r**2)) + a[0] ** 2 / (P0 + r**2)) for a in zs)
    assert res.log_likelihood[0] == pytest.approx(joint - first, rel=1e-10)


def test_parked_tracks_are_stationary_moving_ones_are_not(rng):
    tracks = [parked(rng, track_id=f"p{i}") for i in range(10)] + [moving(rng, track_id=f"m{i}") for i in range(10)]
    sm = smooth_tracks(tracks)
    for st in sm[:10]:
        assert "stationary" in st.flags
        assert np.all(st.velocity_mps == 0) and np.all(st.acceleration_mps2 == 0) and np.all(st.curvature_1pm == 0)
        np.testing.assert_allclose(st.position_m[0], [3e5, -2e5], atol=0.1)
    for st in sm[10:]:
        assert "stationary" not in st.flags
        assert st.speed_mps[-1] == pytest.approx(8.0, abs=1.0)
    off = smooth_tracks(tracks[:1], detect_stationary=False)[0]
    assert "stationary" not in off.flags and np.abs(off.velocity_mps).max() > 0


def test_a_car_starting_to_move_keeps_the_moving_model(rng):
    """Parked for 1 s, then 2 m/s^2 (0.8 m in the last 0.9 s): the CA speed passes the gate, so
    the moving model stays."""
    t = np.arange(20) * 0.1
    s = np.where(t > 1.0, (t - 1.0) ** 2, 0.0)
    tr = Track("start", t, np.c_[s, 0 * t] + rng.normal(0, 0.05, (20, 2)))
    (st,) = smooth_tracks([tr])
    assert "stationary" not in st.flags
    assert st.speed_mps[-1] > 0.4


def test_batched_agrees_with_filterpy_with_stationary_tracks(rng):
    """Both branches of the model choice occur and both paths choose and estimate alike."""
    tracks = []
    for i in range(12):
        tr = (
            parked(
                rng,
                n=int(rng.integers(8, 40)),
                sigma=float(rng.uniform(0.02, 0.08)),
                track_id=f"p{i}",
                cls=["vehicle", "pedestrian", "cyclist"][i % 3],
            )
            if i % 2
            else moving(rng, n=int(rng.integers(3, 40)), track_id=f"m{i}")
        )
        p = tr.positions_m.copy()
        p[rng.random(p.shape[0]) < 0.1] = np.nan
        p[0] = tr.positions_m[0]
        tracks.append(
            Track(tr.track_id, tr.timestamps_s + np.cumsum(rng.uniform(0, 0.05, p.shape[0])), p, tr.object_class)
        )
    ref = smooth_tracks(tracks, method="filterpy")
    fast = smooth_tracks(tracks)
    assert sum("stationary" in st.flags for st in fast) >= 3
    assert sum("stationary" not in st.flags for st in fast) >= 3
    for a, b in zip(ref, fast):
        assert a.flags == b.flags
        for f in STATE_FIELDS:
            np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=0, atol=1e-9, err_msg=f)
        np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-7, atol=1e-9 * np.abs(a.covariance).max())


def test_gate_curvature_closed_form():
    kappa = np.array([0.6, 0.6, 0.05])
    speed = np.array([0.3, 5.0, 0.3])
    sv, sa = np.array([0.2, 0.2, 0.2]), np.array([0.5, 0.5, 0.5])
    out = gate_curvature(kappa, speed, sv, sa, 0.6, eps_mps=0.0)
    v2 = speed[0] ** 2
    var = 0.5**2 * v2 / v2**3 + 4 * 0.6**2 * 0.2**2 * v2 / v2**2
    assert out[0] == pytest.approx(0.6 * 0.36 / (0.36 + var), rel=1e-12)
    assert out[1] == 0.6  # above the gate: unchanged
    assert abs(out[2]) < abs(out[0]) * 0.05 / 0.6  # smaller curvature, relatively more shrinkage
    assert gate_curvature(np.zeros(1), np.zeros(1), np.ones(1), np.ones(1), 0.6)[0] == 0.0


def test_slow_noisy_track_curvature_is_shrunk_not_clipped(rng):
    """A crawling car (0.3 m/s) with box jitter, stationary model off: curvature below the gate is
    shrunk by its uncertainty; the descriptor no longer sits at the clip."""
    t = np.arange(30) * 0.1
    tr = Track("crawl", t, np.c_[0.3 * t, 0 * t] + rng.normal(0, 0.1, (30, 2)))
    (st,) = smooth_tracks([tr], detect_stationary=False)
    (ungated,) = smooth_tracks([tr], noise=SmootherNoise(0.3, 2.0, 15.0, 2.0), detect_stationary=False)
    lim = default_limits("vehicle")
    slow = st.speed_mps < lim.min_speed_for_curvature_mps
    assert slow.any()
    assert np.all(np.abs(st.curvature_1pm[slow]) <= np.abs(ungated.curvature_1pm[slow]) + 1e-15)
    from kinprior import kinematics as K

    raw = K.curvature(st.velocity_mps, st.acceleration_mps2)
    assert np.median(np.abs(st.curvature_1pm[slow])) < 0.2 * np.median(np.abs(raw[slow]))
    np.testing.assert_allclose(st.yaw_rate_radps, st.curvature_1pm * st.speed_mps, rtol=1e-12)


def test_default_vehicle_velocity_on_noisy_truth_drone_like(rng):
    """Drone-like accuracy: 10 Hz, 0.05 m white noise, smooth manoeuvres; the default's velocity
    MAE over all rows <= 0.10 m/s (validation/smoothing_real.py prints the full table)."""
    t = np.arange(150) * 0.1
    w = 12.0 / 25.0
    motions = [
        (np.c_[25 * np.sin(w * t), 25 * (1 - np.cos(w * t))], np.c_[12 * np.cos(w * t), 12 * np.sin(w * t)]),
        (np.c_[5 * t + 0.75 * t**2, 0 * t], np.c_[5 + 1.5 * t, 0 * t]),
        (
            np.c_[15 * t, 1.75 * (1 - np.cos(2 * np.pi * t / 6))],
            np.c_[15 + 0 * t, 1.75 * 2 * np.pi / 6 * np.sin(2 * np.pi * t / 6)],
        ),
    ]
    for p, v in motions:
        sm = smooth_tracks([Track(str(k), t, p + rng.normal(0, 0.05, p.shape)) for k in range(10)])
        mae = np.mean([np.linalg.norm(s.velocity_mps - v, axis=1).mean() for s in sm])
        assert mae <= 0.10, mae


def test_fit_noise_by_class_recovers_per_class_noise(rng):
    tracks = []
    for cls, sigma in (("vehicle", 0.25), ("pedestrian", 0.05)):
        for k in range(40):
            t = np.arange(40) * 0.1
            tracks.append(Track(f"{cls}{k}", t, np.c_[3 * t, np.sin(t)] + rng.normal(0, sigma, (40, 2)), cls))
    tracks.append(Track("c", np.arange(5) * 0.1, np.zeros((5, 2)), "cyclist"))  # too few: keeps the default
    fitted = fit_noise_by_class(tracks)
    assert set(fitted) == {"vehicle", "pedestrian"}
    assert fitted["vehicle"][0].sigma_position_m == pytest.approx(0.25, rel=0.15)
    assert fitted["pedestrian"][0].sigma_position_m == pytest.approx(0.05, rel=0.15)
    assert fitted["vehicle"][1] == 40
    assert fitted["vehicle"][0].initial_speed_std_mps == DEFAULT_NOISE["vehicle"].initial_speed_std_mps


def test_describe_fit_noise_flag(tmp_path, rng, capsys):
    rows = ["track_id,timestamp_s,x_m,y_m"]
    for k in range(20):
        for i in range(30):
            x, y = 5 * 0.1 * i + rng.normal(0, 0.2), rng.normal(0, 0.2)
            rows.append(f"{k},{0.1 * i:.1f},{x:.4f},{y:.4f}")
    table = tmp_path / "tracks.csv"
    table.write_text("\n".join(rows) + "\n")
    out_default, out_fit = tmp_path / "d.json", tmp_path / "f.json"
    assert cli_main(["describe", str(table), "--format", "json", "--out", str(out_default)]) == 0
    assert cli_main(["describe", str(table), "--format", "json", "--out", str(out_fit), "--fit-noise"]) == 0
    err = capsys.readouterr().err
    assert "fitted noise vehicle: sigma_position" in err and "(20 tracks)" in err
    sigma = float(err.split("sigma_position ")[1].split(" m")[0])
    assert sigma == pytest.approx(0.2, rel=0.15)
    d, f = (json.loads(p.read_text())["tracks"] for p in (out_default, out_fit))
    assert d[0]["velocity_mps"] != f[0]["velocity_mps"]  # the fitted noise was used


def test_ctrv_ukf_recovers_a_circle_and_follows_a_noisy_one(rng):
    """Closed form: on a noise-free 25 m / 12 m/s circle the CTRV UKF + RTS state is the truth;
    with 0.1 m noise the speed at the last row and the yaw rate inside the track stay close."""
    from kinprior.smoothing.ukf import CTRVNoise, smooth_track_ctrv

    t = np.arange(60) * 0.1
    w = 12.0 / 25.0
    p = np.c_[25 * np.sin(w * t), 25 * (1 - np.cos(w * t))]
    st = smooth_track_ctrv(Track("c", t, p), CTRVNoise(0.01, 0.5, 0.1))
    np.testing.assert_allclose(st.state[10:, 2], 12.0, rtol=1e-3)
    np.testing.assert_allclose(st.yaw_rate_radps[10:], w, rtol=1e-3)
    np.testing.assert_allclose(st.state[:, :2], p, atol=0.01)
    noisy = smooth_track_ctrv(Track("n", t, p + rng.normal(0, 0.1, p.shape)), CTRVNoise(0.1, 2.0, 0.5))
    assert noisy.state[-1, 2] == pytest.approx(12.0, abs=0.6)
    assert np.median(noisy.yaw_rate_radps[10:-10]) == pytest.approx(w, abs=0.05)


def test_ctrv_needs_two_observations():
    from kinprior.core.errors import KinpriorInputError
    from kinprior.smoothing.ukf import smooth_track_ctrv

    with pytest.raises(KinpriorInputError, match="needs >= 2 observed positions"):
        smooth_track_ctrv(Track("one", [0.0, 0.1], [[0.0, 0.0], [np.nan, np.nan]]))


# --- CTRA (filterpy UKF) -------------------------------------------------------------------------


@pytest.mark.parametrize("w", [0.0, 3e-5, 0.2, -0.7])
def test_ctra_transition_is_the_integral_of_its_ode(w):
    """Closed form against a fine numerical integration of x' = v cos psi, y' = v sin psi,
    v' = a, psi' = omega (both branches: omega = 0, below the switch, and turning)."""
    from kinprior.smoothing.ukf import ctra_transition

    s = np.array([1.0, -2.0, 6.0, 0.4, w, -1.5])
    dt, n = 0.7, 20000
    x, y, v, psi = s[:4]
    h = dt / n
    for _ in range(n):  # midpoint rule
        vm, pm = v + 0.5 * h * s[5], psi + 0.5 * h * w
        x, y, v, psi = x + h * vm * np.cos(pm), y + h * vm * np.sin(pm), v + h * s[5], psi + h * w
    np.testing.assert_allclose(ctra_transition(s, dt), [x, y, v, psi, w, s[5]], atol=1e-7)


def test_ctra_ukf_recovers_an_accelerating_arc(rng):
    """Noise-free: speed 5 + 1.5 t on a turn of 0.15 rad/s; the CTRA state is the truth (the
    speed, acceleration and yaw rate inside the track); with 0.1 m noise it stays close."""
    from kinprior.smoothing.ukf import CTRANoise, ctra_transition, smooth_track_ctra

    t = np.arange(60) * 0.1
    s = np.array([0.0, 0.0, 5.0, 0.3, 0.15, 1.5])
    states = [s]
    for _ in range(59):
        states.append(ctra_transition(states[-1], 0.1))
    truth = np.array(states)
    st = smooth_track_ctra(Track("a", t, truth[:, :2]), CTRANoise(0.01, 0.5, 0.1))
    assert st.state.shape == (60, 6)
    np.testing.assert_allclose(st.state[10:-5, 2], truth[10:-5, 2], rtol=2e-3)
    np.testing.assert_allclose(st.state[10:-5, 5], 1.5, atol=0.05)
    np.testing.assert_allclose(st.yaw_rate_radps[10:-5], 0.15, atol=0.01)
    noisy = smooth_track_ctra(Track("n", t, truth[:, :2] + rng.normal(0, 0.1, (60, 2))))
    assert noisy.state[-1, 2] == pytest.approx(truth[-1, 2], abs=0.8)
    assert np.median(noisy.state[10:-10, 5]) == pytest.approx(1.5, abs=0.6)


def test_ctra_noise_is_validated():
    from kinprior.core.errors import KinpriorInputError
    from kinprior.smoothing.ukf import CTRANoise

    with pytest.raises(KinpriorInputError, match="sigma_jerk_mps3"):
        CTRANoise(sigma_jerk_mps3=0.0)


# --- IMM (filterpy IMMEstimator) -----------------------------------------------------------------


def test_imm_with_equal_modes_is_the_ca_filter(rng):
    """With every mode the same CA model the mixing changes nothing: the IMM's state at the last
    row is the CA filter's (= the RTS smoother's last state), to rounding; irregular steps and a
    gap included."""
    from kinprior.smoothing.imm import IMMNoise, filter_track_imm

    t = np.cumsum(rng.uniform(0.08, 0.12, 40))
    p = np.c_[8 * t + 0.3 * t**2, 2 * np.sin(t)] + rng.normal(0, 0.2, (40, 2)) + [4e5, -3e5]
    p[17] = np.nan
    tr = Track("g", t, p, "vehicle")
    imm = filter_track_imm(tr, IMMNoise(0.3, (2.0, 2.0), 0.9, 15.0, 2.0))
    ca = smooth_tracks([tr], SmootherNoise(0.3, 2.0, 15.0, 2.0), detect_stationary=False)[0]
    np.testing.assert_allclose(imm.position_m[-1], ca.position_m[-1], atol=1e-8)
    np.testing.assert_allclose(imm.velocity_mps[-1], ca.velocity_mps[-1], atol=1e-8)
    np.testing.assert_allclose(imm.acceleration_mps2[-1], ca.acceleration_mps2[-1], atol=1e-8)
    np.testing.assert_allclose(imm.mode_probability.sum(axis=1), 1.0)


def test_imm_switches_to_the_manoeuvring_mode_when_braking(rng):
    """Noisy truth: 15 m/s cruise, then a 6 m/s^2 brake from t = 3 s. The manoeuvring mode's
    probability rises at the brake; the IMM follows the brake's onset better than the calm mode
    alone and the cruise better than the manoeuvring mode alone (the point of mixing)."""
    from kinprior.smoothing.imm import IMMNoise, filter_track_imm

    t = np.arange(60) * 0.1
    tb = np.clip(t - 3.0, 0, None)
    x = 15 * t - 3.0 * tb**2
    v_true = 15 - 6.0 * tb
    onset, cruise = slice(31, 41), slice(15, 30)
    err = {"imm": [], "calm": [], "agile": []}
    p_brake, p_cruise = [], []
    for k in range(20):
        tr = Track(f"b{k}", t, np.c_[x, 0 * t] + rng.normal(0, 0.2, (60, 2)), "vehicle")
        imm = filter_track_imm(tr, IMMNoise(0.2, (0.5, 8.0)))
        for name, v in (
            ("imm", imm.velocity_mps[:, 0]),
            ("calm", filter_track_imm(tr, IMMNoise(0.2, (0.5, 0.5))).velocity_mps[:, 0]),
            ("agile", filter_track_imm(tr, IMMNoise(0.2, (8.0, 8.0))).velocity_mps[:, 0]),
        ):
            err[name].append((np.abs(v[onset] - v_true[onset]).mean(), np.abs(v[cruise] - v_true[cruise]).mean()))
        p_cruise.append(imm.mode_probability[cruise, 1].mean())
        p_brake.append(imm.mode_probability[onset, 1].mean())
    e = {k: np.mean(v, axis=0) for k, v in err.items()}  # (onset, cruise) mean abs errors
    assert np.mean(p_brake) > np.mean(p_cruise) + 0.1
    assert e["imm"][0] < e["calm"][0]
    assert e["imm"][1] < e["agile"][1]


def test_imm_bad_noise_and_empty_track():
    from kinprior.core.errors import KinpriorInputError
    from kinprior.smoothing.imm import IMMNoise, filter_track_imm

    with pytest.raises(KinpriorInputError, match="sigma_jerks_mps3"):
        IMMNoise(sigma_jerks_mps3=(1.0,))
    with pytest.raises(KinpriorInputError, match="p_stay"):
        IMMNoise(p_stay=1.0)
    with pytest.raises(KinpriorInputError, match="needs an observed position"):
        filter_track_imm(Track("e", [0.0, 0.1], [[np.nan, np.nan], [np.nan, np.nan]]))
