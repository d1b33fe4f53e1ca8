"""ETH / UCY and INTERACTION readers, KITTI labels in any folder, and their bad input."""

from __future__ import annotations

import numpy as np
import pytest

from kinprior.cli import main
from kinprior.core.errors import KinpriorInputError
from kinprior.io.detect import detect_format, read_tracks
from kinprior.io.pedestrians import read_eth_ucy, read_interaction


def write_eth(path, rows):
    path.write_text("\n".join("\t".join(f"{v:.6g}" for v in r) for r in rows) + "\n")
    return path


def eth_rows(n=12, step=10):
    """Two pedestrians walking 1.3 m/s in x (ped 1) and y (ped 2), annotated every 10th frame."""
    rows = []
    for k in range(n):
        f = 780 + step * k
        t = f / 25.0
        rows.append((f, 1, 1.3 * t, 2.0))
        rows.append((f, 2, 5.0, 1.3 * t))
    return rows


def test_eth_text_file_times_and_positions(tmp_path):
    f = write_eth(tmp_path / "biwi_eth.txt", eth_rows())
    assert detect_format(f) == "eth"
    tracks = read_tracks(f)
    assert [t.track_id for t in tracks] == ["1", "2"]
    a = tracks[0]
    assert a.object_class == "pedestrian"
    np.testing.assert_allclose(np.diff(a.timestamps_s), 0.4)
    speed = np.linalg.norm(np.diff(a.positions_m, axis=0), axis=1) / np.diff(a.timestamps_s)
    np.testing.assert_allclose(speed, 1.3, rtol=1e-5)
    # another frame rate: the same positions, steps of 10 / fps
    np.testing.assert_allclose(np.diff(read_eth_ucy(f, fps=10.0)[0].timestamps_s), 1.0)


def test_eth_obsmat_uses_the_ground_plane_columns(tmp_path):
    rows = [(f, p, x, 99.0, y, 0.0, 0.0, 0.0) for f, p, x, y in eth_rows()]  # pos_z = 99: not the plane
    f = write_eth(tmp_path / "obsmat.txt", rows)
    assert detect_format(f) == "eth-obsmat"
    (a, b) = read_tracks(f)
    assert np.all(a.positions_m[:, 1] == 2.0) and np.all(b.positions_m[:, 0] == 5.0)


def test_describe_and_audit_read_eth(tmp_path, capsys):
    f = write_eth(tmp_path / "crowds_zara01.txt", eth_rows())
    assert main(["describe", str(f), "--format", "csv"]) == 0
    assert main(["audit", "--tracks", str(f), "--format", "json"]) == 0
    capsys.readouterr()


@pytest.mark.parametrize(
    "content,fragment",
    [
        ("780 1 1.0 2.0\n790 1 1.5\n", "line 2 has 3 fields"),
        ("780 1 1.0 2.0\n790 1 x 2.0\n", "line 2: a non-numeric value"),
        ("780 1 1.0 2.0\n780 1 1.5 2.0\n", "appears twice in frame 780"),
        ("780 1 nan 2.0\n", "line 1: NaN or inf"),
    ],
)
def test_bad_eth_files_exit_2_naming_the_line(tmp_path, capsys, content, fragment):
    f = tmp_path / "eth.txt"
    f.write_text(content)
    assert main(["describe", str(f), "--input-format", "eth"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0] and str(f) in err[0]


INTERACTION_HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


def interaction_csv(path, extra_rows=()):
    rows = [INTERACTION_HEADER]
    for k in range(15):
        t = 100 * (k + 1)
        rows.append(f"1,{k + 1},{t},car,{1000.0 + 10.0 * t / 1000:.3f},{950.0:.3f},10,0,0.0,4.5,1.8")
        rows.append(f"2,{k + 1},{t},truck,{1000.0:.3f},{900.0 + 5.0 * t / 1000:.3f},0,5,1.5708,9.0,2.5")
    rows += list(extra_rows)
    path.write_text("\n".join(rows) + "\n")
    return path


def test_interaction_tracks_classes_and_sizes(tmp_path):
    f = interaction_csv(tmp_path / "vehicle_tracks_000.csv")
    assert detect_format(f) == "interaction"
    car, truck = read_interaction(f)
    assert (car.object_class, truck.object_class) == ("vehicle", "large_vehicle")
    np.testing.assert_allclose(np.diff(car.timestamps_s), 0.1)
    np.testing.assert_allclose(np.diff(car.positions_m[:, 0]) / 0.1, 10.0, rtol=1e-6)
    assert truck.length_m == 9.0 and truck.width_m == 2.5
    np.testing.assert_allclose(truck.yaw_rad, 1.5708)


def test_interaction_pedestrian_file(tmp_path):
    rows = ["track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy"]
    rows += [f"P1,{k},{100 * k},pedestrian/bicycle,{1.2 * 0.1 * k:.4f},3.0,1.2,0" for k in range(1, 12)]
    f = tmp_path / "pedestrian_tracks_000.csv"
    f.write_text("\n".join(rows) + "\n")
    (p,) = read_tracks(f)
    assert p.track_id == "P1" and p.object_class == "pedestrian"


@pytest.mark.parametrize(
    "extra,fragment",
    [
        (["3,1,100,spaceship,0,0,0,0,0,1,1"], "column agent_type, row 31: unknown type 'spaceship'"),
        (["1,16,1500,car,1150,950,10,0,0,4.5,1.8"], "duplicated timestamp_ms"),
        (["1,16,1600,truck,1160,950,10,0,0,4.5,1.8"], "changes agent_type"),
        (["3,1,100,car,abc,0,0,0,0,1,1"], "column x, row 31"),
    ],
)
def test_bad_interaction_files_exit_2_with_one_line(tmp_path, capsys, extra, fragment):
    f = interaction_csv(tmp_path / "vehicle_tracks_001.csv", extra)
    assert main(["describe", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err


def test_kitti_labels_in_a_folder_not_named_label_02_are_recognised(tmp_path):
    folder = tmp_path / "label"
    folder.mkdir()
    f = folder / "0007.txt"
    f.write_text("0 1 Car 0 0 0 0 0 10 10 1.5 1.6 4.0 1.0 1.5 10.0 0.0\n")
    assert detect_format(f) == "kitti"
    other = tmp_path / "mine" / "seq.txt"
    other.parent.mkdir()
    other.write_text(f.read_text())
    assert detect_format(other) == "kitti"
    with pytest.raises(KinpriorInputError, match="calib"):  # then it asks for the calibration beside it
        read_tracks(other)


def test_audit_tracks_finds_a_pedestrian_identity_swap(tmp_path, capsys):
    """Two ETH walkers 3.2 m apart exchange ids for good at frame 880 (0.4 s steps): no smoothed
    limit catches it (the pedestrian's smoother follows), the raw jump test does; the same walkers
    without the swap pass. Found by the raw points' second differences: +3.2 m then -3.2 m, each
    beyond 9 m/s^2 * 0.16 s^2 + 1 m."""
    rng = np.random.default_rng(0)
    rows, swapped = [], []
    for k in range(20):
        f = 780 + 10 * k
        t = f / 25.0
        a = (1.3 * t + rng.normal(0, 0.03), rng.normal(0, 0.03))
        b = (1.3 * t + rng.normal(0, 0.03), 3.2 + rng.normal(0, 0.03))
        rows += [(f, 1, *a), (f, 2, *b)]
        swapped += [(f, 1, *(b if k >= 10 else a)), (f, 2, *(a if k >= 10 else b))]
    clean = write_eth(tmp_path / "clean.txt", rows)
    assert main(["audit", "--tracks", str(clean), "--format", "json"]) == 0
    capsys.readouterr()
    bad = write_eth(tmp_path / "swap.txt", swapped)
    assert main(["audit", "--tracks", str(bad), "--format", "json"]) == 1
    import json

    data = json.loads(capsys.readouterr().out)
    for r in data["tracks"]:
        assert r["feasible"] is False and r["violated"][0] == "position_jump", r
        assert r["worst"]["value"] == pytest.approx(3.2, abs=0.3)
        assert r["worst"]["time_s"] == pytest.approx(880 / 25.0)


def test_audit_tracks_table_keeps_full_ids_and_relative_time(tmp_path, capsys):
    long_id = "pedestrian-0123456789-abcdefghij-0123456789"
    rows = ["track_id,timestamp_s,x_m,y_m,object_class"]
    rows += [f"{long_id},{1_700_000_000 + 0.1 * k:.3f},{1.2 * 0.1 * k:.4f},0,pedestrian" for k in range(30)]
    f = tmp_path / "t.csv"
    f.write_text("\n".join(rows) + "\n")
    assert main(["audit", "--tracks", str(f)]) == 0
    out = capsys.readouterr().out
    assert long_id in out and "t_rel_s" in out
    assert "1700000000" not in out.splitlines()[1]  # the row's time is relative


def test_av2_log_with_the_ego_in_its_annotations(tmp_path, shared_data):
    """An AV2 log whose annotations are ``annotations_with_ego.feather`` with an EGO_VEHICLE
    category (made here from a shared log: its ego poses as one more annotated box at the ego
    frame's origin) reads whole: the ego is a vehicle track, not an unknown class, and not twice."""
    pa = pytest.importorskip("pyarrow")
    import shutil

    import pyarrow.feather as feather

    logs = sorted((shared_data / "av2" / "sensor").iterdir()) if (shared_data / "av2" / "sensor").is_dir() else []
    if not logs:
        pytest.skip("no AV2 sensor log under ../shared/data")
    log = tmp_path / "log"
    log.mkdir()
    shutil.copy(logs[0] / "city_SE3_egovehicle.feather", log)
    ann = feather.read_table(logs[0] / "annotations.feather")
    stamps = sorted(set(ann.column("timestamp_ns").to_pylist()))
    ego = {name: [] for name in ann.column_names}
    for t in stamps:
        row = {
            "timestamp_ns": t,
            "track_uuid": "ego-uuid",
            "category": "EGO_VEHICLE",
            "length_m": 4.9,
            "width_m": 1.9,
            "height_m": 1.6,
            "qw": 1.0,
            "qx": 0.0,
            "qy": 0.0,
            "qz": 0.0,
            "tx_m": 0.0,
            "ty_m": 0.0,
            "tz_m": 0.0,
            "num_interior_pts": 0,
        }
        for name in ann.column_names:
            ego[name].append(row.get(name, ann.column(name)[0].as_py()))
    both = pa.concat_tables([ann, pa.table(ego, schema=ann.schema)])
    feather.write_feather(both, log / "annotations_with_ego.feather")
    assert detect_format(log) == "av2-sensor"
    tracks = read_tracks(log)
    ids = [t.track_id for t in tracks]
    assert "ego-uuid" in ids and "ego" not in ids
    (ego_track,) = [t for t in tracks if t.track_id == "ego-uuid"]
    assert ego_track.object_class == "vehicle" and len(ego_track.timestamps_s) == len(stamps)
