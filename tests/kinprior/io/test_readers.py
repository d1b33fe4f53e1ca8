from pathlib import Path

import numpy as np
import pytest

from kinprior.core.errors import KinpriorInputError
from kinprior.io import read_av2_scenario, read_av2_sensor_log, read_kitti_tracking, read_tracks, read_tracks_table
from kinprior.io.kitti import oxts_poses

HEADER = "track_id,timestamp_s,x_m,y_m,object_class\n"
FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"  # written by tests/fixtures/make_fixtures.py


def write(tmp_path, text, name="tracks.csv"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_table_csv_round_trip(tmp_path):
    rows = "".join(f"a,{k * 0.1:.1f},{k * 1.0},{0.0},car\n" for k in range(5))
    rows += "".join(f"b,{k * 0.1:.1f},{k * 0.5},{1.0},PEDESTRIAN\n" for k in range(3))
    tracks = read_tracks_table(write(tmp_path, HEADER + rows))
    assert [t.track_id for t in tracks] == ["a", "b"]
    assert tracks[0].object_class == "vehicle" and tracks[1].object_class == "pedestrian"
    np.testing.assert_allclose(tracks[0].positions_m[:, 0], np.arange(5.0))


def test_table_parquet_with_nanoseconds(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    t_ns = 1_700_000_000_000_000_000 + np.arange(6) * 100_000_000
    table = pa.table(
        {
            "track_id": [7] * 6,
            "timestamp_ns": t_ns,
            "x_m": np.arange(6.0),
            "y_m": np.zeros(6),
            "yaw_rad": np.zeros(6),
            "length_m": np.full(6, 4.5),
            "width_m": np.full(6, 1.9),
        }
    )
    pq.write_table(table, tmp_path / "t.parquet")
    (tr,) = read_tracks_table(tmp_path / "t.parquet")
    assert tr.track_id == "7" and tr.length_m == 4.5
    np.testing.assert_allclose(np.diff(tr.timestamps_s), 0.1, atol=1e-6)


def test_nan_rows_are_missed_observations(tmp_path):
    text = HEADER + "a,0.0,0,0,car\na,0.1,,,car\na,0.2,2,0,car\n"
    (tr,) = read_tracks_table(write(tmp_path, text))
    assert tr.observed.tolist() == [True, False, True]
    assert "missed_observations:1" in tr.flags


def test_rows_in_any_track_order(tmp_path):
    text = HEADER + "a,0.0,0,0,car\nb,0.0,5,5,car\na,0.1,1,0,car\nb,0.1,6,5,car\n"
    a, b = read_tracks_table(write(tmp_path, text))
    assert a.timestamps_s.tolist() == [0.0, 0.1] and b.positions_m[1].tolist() == [6.0, 5.0]


@pytest.mark.parametrize(
    "text,match",
    [
        ("track_id,timestamp_s,x_m\na,0,1\n", "missing column.*y_m"),
        ("track_id,x_m,y_m\na,0,1\n", "missing column.*timestamp_ns or timestamp_us or timestamp_ms or timestamp_s"),
        (HEADER + "a,0.0,0,0,car\na,0.0,1,0,car\n", "duplicated timestamp"),
        (HEADER + "a,0.2,0,0,car\na,0.1,1,0,car\n", "timestamp decreases"),
        (HEADER + "a,0.0,zero,0,car\n", "column x_m, row 1: 'zero' is not a number"),
        (HEADER + "a,0.0,0,0,spaceship\n", "unknown object_class 'spaceship'"),
        (HEADER + "a,,0,0,car\n", "column timestamp_s, row 1"),
        (HEADER + "a,0.0,1,,car\n", "x_m and y_m must both"),
        (HEADER, "no rows"),
        ("", "file is empty"),
        (HEADER + "a,0.0,0,0,car\na,0.1,1,0,PEDESTRIAN\n", "changes object_class"),
    ],
)
def test_table_errors(tmp_path, text, match):
    with pytest.raises(KinpriorInputError, match=match):
        read_tracks_table(write(tmp_path, text))


def test_sort_option_reorders(tmp_path):
    (tr,) = read_tracks_table(write(tmp_path, HEADER + "a,0.2,2,0,car\na,0.1,1,0,car\n"), sort=True)
    assert tr.timestamps_s.tolist() == [0.1, 0.2]


def test_unknown_extension_and_missing_file(tmp_path):
    with pytest.raises(KinpriorInputError, match="unknown table format"):
        read_tracks_table(write(tmp_path, "x", "tracks.xlsx"))
    with pytest.raises(KinpriorInputError, match="does not exist"):
        read_tracks(tmp_path / "nope.csv")


def test_corrupt_parquet(tmp_path):
    with pytest.raises(KinpriorInputError, match="cannot be read"):
        read_tracks_table(write(tmp_path, "not parquet at all", "t.parquet"))


# --- real data in ../shared (skipped when absent) ------------------------------------------


def test_av2_scenario(shared_data):
    (path,) = (shared_data / "av2" / "motion_forecasting").glob("*/scenario_*.parquet")
    tracks = read_av2_scenario(path)
    assert len(tracks) == 58
    assert {t.object_class for t in tracks} <= {"vehicle", "pedestrian", "cyclist", "other", "large_vehicle"}
    for t in tracks:
        assert np.allclose(np.diff(t.timestamps_s), 0.1, atol=1e-6)
        assert t.extras["reported_velocity_mps"].shape == t.positions_m.shape


@pytest.mark.parametrize("log", ["7fab2350-7eaf-3b7e-a39d-6937a4c1bede", "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"])
def test_av2_sensor_log_city_frame(shared_data, log):
    tracks = read_av2_sensor_log(shared_data / "av2" / "sensor" / log)
    ego = [t for t in tracks if t.track_id == "ego"][0]
    assert ego.timestamps_s.size == 156
    # parked objects (bollards) must stay put in the city frame while the ego moves
    bollards = [t for t in tracks if t.extras.get("category", ["?"])[0] == "BOLLARD" and t.timestamps_s.size > 50]
    assert bollards
    ego_travel = np.linalg.norm(ego.positions_m[-1] - ego.positions_m[0])
    spread = np.median([np.linalg.norm(t.positions_m.std(axis=0)) for t in bollards])
    assert ego_travel > 30.0  # both logs drive 38-70 m
    assert spread < 0.1  # a wrong ego->city transform smears them over metres


def test_kitti_world_frame(shared_data):
    root = shared_data / "kitti_tracking"
    poses = oxts_poses(root / "oxts" / "0000.txt")
    # frames are 0.1 s apart: the imu moves less than 5 m per frame, and is not parked throughout
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=-1)
    assert steps.max() < 5.0 and steps.sum() > 10.0
    tracks = read_kitti_tracking(root / "label_02" / "0000.txt")
    assert tracks and all(
        t.object_class in {"vehicle", "large_vehicle", "pedestrian", "cyclist", "other"} for t in tracks
    )


# --- small synthetic fixtures (tests/fixtures, no ../shared needed) ---------------------------


def test_kitti_frame_chain_hand_computed():
    """Box at rect (1, 1.5, 5), h = 1: centre rect (1, 1, 5) -> velo (5, -1, -1) -> imu
    (4.5, -1, -1) (Tr_imu_velo a +0.5 m x shift). Frame 0: world = imu. Frame 1: imu 10 m east,
    yawed 90 deg: world = Rz(90) (4.5, -1) + (10, 0) = (11, 4.5). Heading: rect x axis -> velo
    -y -> yaw -90 deg, then 0 after the 90 deg turn."""
    root = FIXTURES / "kitti"
    poses = oxts_poses(root / "oxts" / "0000.txt")
    np.testing.assert_allclose(poses[1][:3, 3], [10.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(poses[1][:2, :2], [[0.0, -1.0], [1.0, 0.0]], atol=1e-12)
    (tr,) = read_kitti_tracking(root / "label_02" / "0000.txt")  # the DontCare row is dropped
    assert tr.track_id == "7" and tr.object_class == "vehicle" and tr.length_m == 4.2 and tr.width_m == 1.8
    np.testing.assert_allclose(tr.timestamps_s, [0.0, 0.1])
    np.testing.assert_allclose(tr.positions_m, [[4.5, -1.0], [11.0, 4.5]], atol=1e-6)
    np.testing.assert_allclose(tr.yaw_rad, [-np.pi / 2, 0.0], atol=1e-9)
    assert read_tracks(root / "label_02" / "0000.txt")[0].positions_m.shape == (2, 2)  # detected as kitti


def test_av2_sensor_log_hand_computed():
    """Ego at (100, 200) yaw 0, then (101, 200) yaw 90 deg; box at ego (2, 0): city (102, 200)
    then (101, 202), yaw 0 then 90 deg."""
    log = FIXTURES / "av2_sensor" / "log"
    tracks = {t.track_id: t for t in read_tracks(log)}
    box, ego = tracks["box-1"], tracks["ego"]
    np.testing.assert_allclose(box.positions_m, [[102.0, 200.0], [101.0, 202.0]], atol=1e-9)
    np.testing.assert_allclose(box.yaw_rad, [0.0, np.pi / 2], atol=1e-9)
    np.testing.assert_allclose(box.timestamps_s - box.timestamps_s[0], [0.0, 0.1], atol=1e-6)
    assert box.object_class == "vehicle" and box.length_m == 4.0
    np.testing.assert_allclose(ego.positions_m, [[100.0, 200.0], [101.0, 200.0]])
    assert read_av2_sensor_log(log, include_ego=False)[0].track_id == "box-1"


def test_av2_scenario_fixture():
    path = FIXTURES / "av2_scenario" / "scenario_fixture.parquet"
    car, ped = read_tracks(path)
    assert (car.track_id, car.object_class, ped.object_class) == ("car", "vehicle", "pedestrian")
    np.testing.assert_allclose(car.timestamps_s, 1e9 + np.arange(5) * 0.1)
    np.testing.assert_allclose(car.positions_m[:, 0], np.arange(5) * 1.0)
    np.testing.assert_allclose(car.extras["reported_velocity_mps"][:, 0], 10.0)
    np.testing.assert_allclose(ped.positions_m, [[-3.0, 1.0]] * 3)


def test_detect_formats(shared_data):
    from kinprior.io.detect import detect_format

    assert detect_format(shared_data / "av2" / "sensor" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede") == "av2-sensor"
    assert detect_format(shared_data / "kitti_tracking" / "label_02" / "0001.txt") == "kitti"
