import json
import subprocess
import sys

import numpy as np
import pytest

from kinprior.cli import main

HEADER = "track_id,timestamp_s,x_m,y_m,object_class\n"
JSON_KEYS = {
    "track_id",
    "object_class",
    "timestamps_s",
    "position_m",
    "velocity_mps",
    "acceleration_mps2",
    "speed_mps",
    "heading_rad",
    "curvature_1pm",
    "descriptor",
    "descriptor_raw",
}


def run(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def good_table(tmp_path):
    rows = "".join(f"a,{k * 0.1:.1f},{k * 1.2:.3f},{0.01 * k * k:.4f},car\n" for k in range(20))
    rows += "b,0.0,5,5,pedestrian\n"  # one point: proceed and flag
    rows += "c,0.0,0,0,car\nc,0.1,,,car\nc,0.2,0.2,0,car\nc,0.3,0.3,0,car\n"  # NaN row: flagged
    f = tmp_path / "tracks.csv"
    f.write_text(HEADER + rows)
    return f


@pytest.mark.parametrize("fmt", ["table", "json", "csv"])
def test_describe_formats(tmp_path, capsys, fmt):
    code, out, err = run(["describe", good_table(tmp_path), "--format", fmt], capsys)
    assert code == 0, err
    assert "nan" not in out.lower()
    if fmt == "json":
        tracks = {t["track_id"]: t for t in json.loads(out)["tracks"]}
        assert JSON_KEYS <= set(tracks["a"])
        assert len(tracks["a"]["speed_mps"]) == 20 and len(tracks["a"]["descriptor"]) == 6
        assert "single_observation" in tracks["b"]["flags"]
        assert "missed_observations:1" in tracks["c"]["flags"]
        assert tracks["c"]["observed"] == [True, False, True, True]
    elif fmt == "csv":
        lines = out.strip().splitlines()
        assert lines[0].startswith("track_id,object_class,timestamp_s")
        assert len(lines) == 1 + 20 + 1 + 4
    else:
        assert "single_observation" in out


def test_agent_frame_descriptor(tmp_path, capsys):
    code, out, _ = run(["describe", good_table(tmp_path), "--format", "json", "--frame", "agent"], capsys)
    assert code == 0
    d = {t["track_id"]: t for t in json.loads(out)["tracks"]}["a"]["descriptor_raw"]
    assert d[3] == pytest.approx(1.0) and d[4] == pytest.approx(0.0, abs=1e-12)


def test_out_file(tmp_path, capsys):
    target = tmp_path / "sub" / "d.json"
    code, out, _ = run(["describe", good_table(tmp_path), "--format", "json", "--out", target], capsys)
    assert code == 0 and out == "" and json.loads(target.read_text())["tracks"]


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("track_id,timestamp_s,x_m\na,0,1\n", "missing column(s) y_m"),
        (HEADER + "a,0.0,0,0,car\na,0.0,1,0,car\n", "duplicated timestamp"),
        (HEADER + "a,0.2,0,0,car\na,0.1,1,0,car\n", "timestamp decreases"),
        (HEADER + "a,0.0,abc,0,car\n", "'abc' is not a number"),
        (HEADER + "a,0.0,0,0,hovercraft\n", "unknown object_class 'hovercraft'"),
        ("", "file is empty"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, text, fragment):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    code, out, err = run(["describe", f], capsys)
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and fragment in err and "Traceback" not in err


def test_missing_path_exits_2(tmp_path, capsys):
    code, _, err = run(["describe", tmp_path / "none.csv"], capsys)
    assert code == 2 and "does not exist" in err


def test_track_with_only_nan_rows_is_reported_not_dropped(tmp_path, capsys):
    f = tmp_path / "t.csv"
    f.write_text(HEADER + "a,0.0,,,car\na,0.1,,,car\nb,0.0,0,0,car\nb,0.1,1,0,car\n")
    code, out, _ = run(["describe", f, "--format", "json"], capsys)
    assert code == 0
    tracks = {t["track_id"]: t for t in json.loads(out)["tracks"]}
    assert tracks["a"]["descriptor"] is None and "no_observed_position" in tracks["a"]["flags"]


def test_console_script_runs_as_module(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "kinprior", "describe", str(good_table(tmp_path)), "--format", "csv"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("nothing,here\n1,2\n")
    proc = subprocess.run([sys.executable, "-m", "kinprior", "describe", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "missing column" in proc.stderr


def _real_inputs(shared):
    yield from (shared / "av2" / "motion_forecasting").glob("*/scenario_*.parquet")
    yield from sorted((shared / "av2" / "sensor").iterdir())
    yield from sorted((shared / "kitti_tracking" / "label_02").glob("*.txt"))


def test_real_files_describe_without_nan(shared_data, tmp_path, capsys):
    inputs = list(_real_inputs(shared_data))
    assert len(inputs) == 1 + 2 + 11
    for path in inputs:
        out_file = tmp_path / "out.json"
        code, _, err = run(["describe", path, "--format", "json", "--out", out_file], capsys)
        assert code == 0, (path, err)
        tracks = json.loads(out_file.read_text())["tracks"]
        assert tracks, path
        for t in tracks:
            if sum(t["observed"]) >= 3:
                for key in JSON_KEYS - {"track_id", "object_class"}:
                    assert np.all(np.isfinite(np.asarray(t[key], dtype=float))), (path, t["track_id"], key)


def test_import_kinprior_does_not_import_torch_or_casadi():
    code = "import sys, kinprior, kinprior.io, kinprior.cli; print('torch' in sys.modules, 'casadi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]
