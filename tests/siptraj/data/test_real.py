"""Samples from real tracks and a real lidar sweep."""

from __future__ import annotations

import numpy as np
import pytest

from kinprior.core.tracks import Track
from siptraj.config import SIPTrajConfig
from siptraj.data.batch import collate
from siptraj.data.real import ego_pose_se2, lidar_bev, read_av2_sweep, samples_at, scene_at
from siptraj.data.sample import se2

CPU = SIPTrajConfig.preset("cpu").data  # the data contract the functions take


def _tracks(shift_future: float = 0.0):
    t = np.arange(0, 8.0, 0.1)
    out = []
    for i in range(3):
        x = 8.0 * t + 10 * i
        y = 0.2 * t**2 * (i - 1)
        pos = np.stack([x, y], -1)
        pos[t > 4.0] += shift_future
        out.append(
            Track(str(i), t, pos, "vehicle", yaw_rad=np.arctan2(0.4 * t * (i - 1), 8.0), length_m=4.5, width_m=1.9)
        )
    return out


def test_history_features_never_see_the_future():
    a, _ = scene_at(_tracks(), 3.8, CPU)
    b, _ = scene_at(_tracks(shift_future=5.0), 3.8, CPU)
    assert np.array_equal(a.velocity_mps, b.velocity_mps) and np.array_equal(a.position_m, b.position_m)
    assert not np.allclose(a.future_m, b.future_m)
    assert a.valid.all() and a.future_valid.all()  # 3.8 s + 20 x 0.2 s = 7.8 s, the last observation 7.9 s
    c, _ = scene_at(_tracks(), 4.0, CPU)
    assert c.future_valid[:, :-1].all() and not c.future_valid[:, -1].any()  # past the end: masked, not invented


def test_samples_from_plain_tracks_validate():
    tracks = _tracks()
    pose = se2(32.0, 0.0, 0.0)
    bev = lidar_bev(CPU, None, tracks, 4.0, pose)
    assert bev[3].sum() > 0 and bev[:3].sum() == 0
    samples, ids = samples_at(tracks, 4.0, CPU, bev, pose)
    assert ids == ["0", "1", "2"]
    collate(samples).validate(CPU)
    with pytest.raises(ValueError, match="no track is observed"):
        scene_at(tracks, 100.0, CPU)


def test_av2_lidar_sweep_to_samples(shared_data):
    from kinprior.io.av2 import read_av2_sensor_log

    log = shared_data / "av2" / "sensor" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
    tracks = read_av2_sensor_log(log)
    sweep = sorted((log / "sensors" / "lidar").glob("*.feather"))[0]
    t_now = int(sweep.stem) * 1e-9
    pts = read_av2_sweep(sweep)
    assert pts.shape[1] == 4 and len(pts) > 50_000
    pose = ego_pose_se2(tracks, "ego", t_now)
    bev = lidar_bev(CPU, pts, tracks, t_now, pose)
    assert 0.05 < (bev[0] > 0).mean() < 0.9  # ground returns, with gaps
    samples, ids = samples_at(tracks, t_now, CPU, bev, pose, ego_id="ego")
    assert len(samples) >= 5
    collate(samples).validate(CPU)
