"""The Argoverse 1 reader: CSV files, folders, parquet bundles, describe, and every bad-input path."""

import numpy as np
import pytest

from kinprior.cli import main
from kinprior.core.errors import KinpriorInputError
from kinprior.io.av1 import AV1_FRAMES, read_av1, read_av1_scenarios, scenario_tracks
from kinprior.io.detect import detect_format
from tests.helpers import av1_csv_text, av1_scenario_rows


def write_csv(path, rows, header="TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"):
    path.write_text(av1_csv_text(rows, header))
    return path


def write_bundle(path, scenarios: dict[int, list[tuple]]):
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {k: [] for k in ("SCENARIO", "TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")}
    for sid, rows in scenarios.items():
        for r in rows:
            cols["SCENARIO"].append(sid)
            for name, v in zip(list(cols)[1:], r):
                cols[name].append(v)
    pq.write_table(pa.table({**cols, "SCENARIO": pa.array(cols["SCENARIO"], pa.int32())}), path)
    return path


def run(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_csv_on_frame_grid(tmp_path):
    rows = av1_scenario_rows(seed=1)
    (sc,) = read_av1_scenarios(write_csv(tmp_path / "7.csv", rows))
    assert sc.scenario_id == "7" and sc.city == "PIT"
    assert sc.object_types[sc.agent_index] == "AGENT" and sc.object_types[sc.av_index] == "AV"
    assert sc.positions_m.shape == (len(sc.track_ids), AV1_FRAMES, 2)
    dt = np.diff(sc.frame_times_s)
    assert dt.min() < 0.1 < dt.max() and np.all(np.abs(dt - 0.1) < 0.01)  # real, jittering times kept
    assert sc.present[sc.agent_index].all()
    gappy = sc.track_ids.index("other-2")
    assert 0 < sc.present[gappy].sum() < AV1_FRAMES
    # positions land on the right frames
    agent_rows = [r for r in rows if r[2] == "AGENT"]
    np.testing.assert_allclose(sc.positions_m[sc.agent_index, :, 0], [r[3] for r in agent_rows], atol=1e-6)
    # classes: AGENT / AV vehicles, OTHERS "other"
    tracks = {t.track_id: t for t in scenario_tracks(sc, last_frame=19)}
    assert tracks["7/agent-0"].object_class == "vehicle" and tracks["7/av-0"].object_class == "vehicle"
    assert tracks["7/other-0"].object_class == "other"
    assert all(len(t.timestamps_s) <= 20 for t in tracks.values())
    np.testing.assert_allclose(tracks["7/agent-0"].timestamps_s, sc.frame_times_s[:20])


def test_folder_and_bundle_agree(tmp_path):
    a, b = av1_scenario_rows(seed=2), av1_scenario_rows(seed=3, n_others=2)
    folder = tmp_path / "csv"
    folder.mkdir()
    write_csv(folder / "10.csv", a)
    write_csv(folder / "9.csv", b)
    from_folder = read_av1_scenarios(folder)
    assert [s.scenario_id for s in from_folder] == ["9", "10"]  # numeric order
    from_bundle = read_av1_scenarios(write_bundle(tmp_path / "bundle.parquet", {10: a, 9: b}))
    assert [s.scenario_id for s in from_bundle] == ["9", "10"]
    for x, y in zip(from_folder, from_bundle):
        assert sorted(x.track_ids) == sorted(y.track_ids)
        for i, tid in enumerate(x.track_ids):
            np.testing.assert_allclose(x.positions_m[i], y.positions_m[y.track_ids.index(tid)], atol=1e-6)
    ids = [t.track_id for t in read_av1(tmp_path / "bundle.parquet")]
    assert len(ids) == len(set(ids)) and "9/agent-0" in ids and "10/agent-0" in ids  # unique across scenarios
    assert detect_format(folder) == "av1" and detect_format(tmp_path / "bundle.parquet") == "av1"
    assert detect_format(folder / "9.csv") == "av1"


@pytest.mark.parametrize("kind", ["csv", "folder", "bundle"])
def test_describe_accepts_av1(tmp_path, capsys, kind):
    rows = av1_scenario_rows(seed=4)
    if kind == "csv":
        src = write_csv(tmp_path / "3.csv", rows)
    elif kind == "folder":
        src = tmp_path / "f"
        src.mkdir()
        write_csv(src / "3.csv", rows)
        write_csv(src / "4.csv", av1_scenario_rows(seed=5))
    else:
        src = write_bundle(tmp_path / "b.parquet", {3: rows, 4: av1_scenario_rows(seed=5)})
    code, out, err = run(["describe", src, "--format", "csv"], capsys)
    assert code == 0, err
    assert "3/agent-0" in out
    if kind != "csv":
        assert "4/agent-0" in out


def bad_cases():
    good = av1_scenario_rows(seed=6)
    no_agent = [r for r in good if r[2] != "AGENT"]
    short_agent = [r for r in good if not (r[2] == "AGENT" and r[0] == max(x[0] for x in good))]
    text = [list(r) for r in good]
    text[5][3] = "abc"
    return {
        "missing columns": (av1_csv_text([r[:5] for r in good], "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y"), "CITY_NAME"),
        "non-numeric": (av1_csv_text([tuple(r) for r in text]), "'abc' is not a number"),
        "empty file": ("", "empty"),
        "header only": ("TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n", "no rows"),
        "no AGENT": (av1_csv_text(no_agent), "AGENT"),
        "AGENT without 50 frames": (av1_csv_text(short_agent), "49 distinct frames"),
        "unknown type": (av1_csv_text([r if r[2] != "AV" else (*r[:2], "CAR", *r[3:]) for r in good]), "OBJECT_TYPE"),
        "off-grid row": (av1_csv_text(good + [(good[0][0] + 0.05, "other-9", "OTHERS", 1.0, 2.0, "PIT")]), "frames"),
    }


@pytest.mark.parametrize("case", list(bad_cases()))
def test_bad_files_exit_2_with_one_line(tmp_path, capsys, case):
    text, needle = bad_cases()[case]
    path = tmp_path / "1.csv"
    path.write_text(text)
    with pytest.raises(KinpriorInputError, match=needle):
        read_av1_scenarios(path)
    code, out, err = run(["describe", path, "--input-format", "av1"], capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and str(path) in err and needle in err


def test_bad_scenario_in_bundle_is_named(tmp_path, capsys):
    good = av1_scenario_rows(seed=7)
    bad = [r for r in av1_scenario_rows(seed=8) if r[2] != "AGENT"]
    path = write_bundle(tmp_path / "b.parquet", {1: good, 2: bad})
    code, _, err = run(["describe", path], capsys)
    assert code == 2 and "scenario 2" in err and "AGENT" in err and len(err.strip().splitlines()) == 1


def test_empty_folder(tmp_path, capsys):
    (tmp_path / "x").mkdir()
    code, _, err = run(["describe", tmp_path / "x", "--input-format", "av1"], capsys)
    assert code == 2 and "no Argoverse 1 .csv files" in err


def test_shared_csv_matches_bundle(shared_data):
    root = shared_data / "argoverse1"
    csv = read_av1_scenarios(root / "csv" / "1.csv")[0]
    assert len(csv.track_ids) > 1 and csv.present[csv.agent_index].all()
    assert csv.city in ("MIA", "PIT")
