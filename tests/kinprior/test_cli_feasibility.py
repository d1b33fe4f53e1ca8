import json
from pathlib import Path

import numpy as np
import pytest

from kinprior.cli import main
from kinprior.core.errors import KinpriorInputError
from kinprior.io.predictions import read_av2_submission, read_nuscenes_predictions, read_predictions

DT = 0.1


def write_predictions(tmp_path, jump=True):
    rows = ["track_id,mode,step,x_m,y_m,probability"]
    t = np.arange(30) * DT
    for tid in ("a", "b"):
        for m in range(2):
            p = np.stack([12 * t, 0.3 * m * t**2], -1)
            if jump and tid == "b" and m == 1:
                p[15:, 1] += 3.0
            rows += [f"{tid},{m},{k},{p[k, 0]:.4f},{p[k, 1]:.4f},0.5" for k in range(30)]
    f = tmp_path / "pred.csv"
    f.write_text("\n".join(rows) + "\n")
    return f


def write_history(tmp_path, offset=0.0):
    rows = ["track_id,timestamp_s,x_m,y_m,object_class"]
    for tid in ("a", "b"):
        rows += [f"{tid},{k * DT:.1f},{-12 * (10 - k) * DT + offset:.3f},0,car" for k in range(10)]
    f = tmp_path / "hist.csv"
    f.write_text("\n".join(rows) + "\n")
    return f


def test_audit_json_finds_the_teleport(tmp_path, capsys):
    code = main(["audit", str(write_predictions(tmp_path)), "--dt", "0.1", "--format", "json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1  # some trajectory is infeasible
    bad = [(r["track_id"], r["mode"]) for r in out["trajectories"] if not r["feasible"]]
    assert bad == [("b", 1)]
    r = out["trajectories"][3]
    assert set(r["worst"]) == {"quantity", "step", "value", "limit"}
    assert out["summary"]["infeasible"] == 1


def test_audit_history_catches_a_start_jump(tmp_path, capsys):
    preds = write_predictions(tmp_path, jump=False)
    main(["audit", str(preds), "--dt", "0.1", "--format", "json", "--history", str(write_history(tmp_path))])
    assert all(r["feasible"] for r in json.loads(capsys.readouterr().out)["trajectories"])
    main(
        ["audit", str(preds), "--dt", "0.1", "--format", "json", "--history", str(write_history(tmp_path, offset=-4.0))]
    )
    assert not any(r["feasible"] for r in json.loads(capsys.readouterr().out)["trajectories"])


def test_audit_plot_and_csv(tmp_path, capsys):
    png = tmp_path / "a.png"
    code = main(["audit", str(write_predictions(tmp_path)), "--dt", "0.1", "--format", "csv", "--plot", str(png)])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 1 and png.stat().st_size > 10_000
    assert out[0].startswith("track_id,mode") and len(out) == 5


def test_project_then_audit_is_feasible(tmp_path, capsys):
    out = tmp_path / "proj.parquet"
    code = main(["project", str(write_predictions(tmp_path)), "--dt", "0.1", "--out", str(out), "--no-progress"])
    assert code == 0
    capsys.readouterr()
    main(["audit", str(out), "--dt", "0.1", "--format", "json"])
    assert all(r["feasible"] for r in json.loads(capsys.readouterr().out)["trajectories"])


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["--dt", "0"], "needs --dt"),
        ([], "needs --dt"),
    ],
)
def test_audit_bad_dt(tmp_path, capsys, args, fragment):
    code = main(["audit", str(write_predictions(tmp_path))] + args)
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1


def test_malformed_prediction_files(tmp_path, capsys):
    f = tmp_path / "p.json"
    f.write_text("{not json")
    assert main(["audit", str(f)]) == 2
    f.write_text(json.dumps([{"instance": "i", "sample": "s", "prediction": [[1, 2, 3]]}]))
    assert main(["audit", str(f)]) == 2
    f2 = tmp_path / "p.csv"
    f2.write_text("track_id,mode,step,x_m,y_m\na,0,0,0,0\na,0,2,1,0\n")
    assert main(["audit", str(f2), "--dt", "0.1"]) == 2
    assert "lacks steps" in capsys.readouterr().err


def test_nuscenes_json_reader(tmp_path):
    pred = np.cumsum(np.ones((3, 12, 2)), axis=1).tolist()
    f = tmp_path / "nu.json"
    f.write_text(
        json.dumps([{"instance": "inst", "sample": "smp", "prediction": pred, "probabilities": [0.5, 0.3, 0.2]}])
    )
    ps = read_nuscenes_predictions(f)
    assert ps.dt_s == 0.5 and ps.trajectories_m.shape == (3, 12, 2) and list(ps.mode) == [0, 1, 2]


def test_av2_submission_reader(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    xs = [list(np.arange(60) * 1.0)] * 2
    table = pa.table(
        {
            "scenario_id": ["s", "s"],
            "track_id": ["t", "t"],
            "probability": [0.6, 0.4],
            "predicted_trajectory_x": xs,
            "predicted_trajectory_y": [[0.0] * 60] * 2,
        }
    )
    pq.write_table(table, tmp_path / "sub.parquet")
    ps = read_predictions(tmp_path / "sub.parquet")
    assert ps.dt_s == 0.1 and ps.trajectories_m.shape == (2, 60, 2) and list(ps.mode) == [0, 1]
    pq.write_table(pa.table({"scenario_id": ["s"]}), tmp_path / "bad.parquet")
    with pytest.raises(KinpriorInputError, match="missing column"):
        read_av2_submission(tmp_path / "bad.parquet")


# --- bad prediction files: exit 2 and one line from both commands ---------------------------


def _av2(path, x, y, **overrides):
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = len(x)
    cols = {
        "scenario_id": ["s"] * n,
        "track_id": ["t"] * n,
        "probability": [0.5] * n,
        "predicted_trajectory_x": pa.array(x, pa.list_(pa.float64())),
        "predicted_trajectory_y": pa.array(y, pa.list_(pa.float64())),
    } | overrides
    pq.write_table(pa.table(cols), path)


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


LINE = [float(k) for k in range(60)]
ZERO = [0.0] * 60
TABLE = "track_id,mode,step,x_m,y_m,probability\n"
ROWS = "".join(f"a,0,{k},{k},0,1\n" for k in range(8))
NU = {"instance": "i", "sample": "s", "prediction": [[[k, 0] for k in range(12)]]}
BAD_FILES = {
    # name: (file name, writer(path), fragment of the message)
    "av2_null_trajectory": ("s.parquet", lambda p: _av2(p, [LINE, None], [ZERO, ZERO]), "row 2: null trajectory"),
    "av2_null_coordinate": ("s.parquet", lambda p: _av2(p, [[0.0, None] + LINE[2:]], [ZERO]), "step 1: x is missing"),
    "av2_ragged": ("s.parquet", lambda p: _av2(p, [LINE, LINE[:59]], [ZERO, ZERO]), "row 2: 59 steps"),
    "av2_x_y_lengths": (
        "s.parquet",
        lambda p: _av2(p, [LINE], [ZERO[:30]]),
        "row 1: 60 steps, other trajectories have 30",
    ),
    "av2_empty": ("s.parquet", lambda p: _av2(p, [], []), "no rows"),
    "av2_nan": ("s.parquet", lambda p: _av2(p, [[float("nan")] + LINE[1:]], [ZERO]), "step 0: x is missing"),
    "av2_inf": ("s.parquet", lambda p: _av2(p, [LINE], [[float("inf")] + ZERO[1:]]), "step 0: y is infinite"),
    "av2_huge": ("s.parquet", lambda p: _av2(p, [[1e300] + LINE[1:]], [ZERO]), "beyond"),
    "av2_null_track_id": ("s.parquet", lambda p: _av2(p, [LINE], [ZERO], track_id=[None]), "column track_id, row 1"),
    "av2_truncated": ("s.parquet", lambda p: (_av2(p, [LINE], [ZERO]), _truncate(p)), "cannot be read as parquet"),
    "nu_null_prediction": (
        "p.json",
        lambda p: p.write_text(json.dumps([NU | {"prediction": None}])),
        "prediction is missing or null",
    ),
    "nu_null_coordinate": (
        "p.json",
        lambda p: p.write_text(
            json.dumps([NU | {"prediction": [[[0, 0], [1, None]] + [[k, 0] for k in range(2, 12)]]}])
        ),
        "step 1: y is missing",
    ),
    "nu_ragged_modes": (
        "p.json",
        lambda p: p.write_text(json.dumps([NU | {"prediction": [[[0, 0]] * 12, [[0, 0]] * 11]}])),
        "(K, T, 2) array",
    ),
    "nu_ragged_entries": (
        "p.json",
        lambda p: p.write_text(json.dumps([NU, NU | {"prediction": [[[0, 0]] * 6]}])),
        "different lengths [6, 12]",
    ),
    "nu_empty_list": ("p.json", lambda p: p.write_text("[]"), "non-empty list"),
    "nu_empty_file": ("p.json", lambda p: p.write_text(""), "not valid JSON"),
    "nu_no_modes": ("p.json", lambda p: p.write_text(json.dumps([NU | {"prediction": []}])), "K >= 1"),
    "nu_nan": (
        "p.json",
        lambda p: p.write_text(json.dumps([NU]).replace("[0, 0]", "[NaN, 0]", 1)),
        "step 0: x is missing",
    ),
    "nu_truncated": ("p.json", lambda p: p.write_text(json.dumps([NU])[:40]), "not valid JSON"),
    "nu_not_utf8": ("p.json", lambda p: p.write_bytes(b"\xff\xfe\x00[{"), "not UTF-8"),
    "nu_bad_probabilities": (
        "p.json",
        lambda p: p.write_text(json.dumps([NU | {"probabilities": [0.5, 0.5]}])),
        "probabilities must have shape (1,)",
    ),
    "nu_entry_not_object": ("p.json", lambda p: p.write_text("[3]"), "expected an object"),
    "table_null_x": (
        "p.csv",
        lambda p: p.write_text(TABLE + "a,0,0,,0,1\n" + ROWS.split("\n", 1)[1]),
        "column x_m, row 1",
    ),
    "table_nan_y": (
        "p.csv",
        lambda p: p.write_text(TABLE + "a,0,0,0,nan,1\n" + ROWS.split("\n", 1)[1]),
        "column y_m, row 1",
    ),
    "table_ragged_row": ("p.csv", lambda p: p.write_text(TABLE + ROWS + "a,0,8,8\n"), "cannot be read as a table"),
    "table_truncated": ("p.csv", lambda p: p.write_text((TABLE + ROWS)[:-9]), "cannot be read as a table"),
    "table_lacks_steps": (
        "p.csv",
        lambda p: p.write_text(TABLE + ROWS + "b,0,0,0,0,1\n"),
        "track 'b' mode 0 lacks steps",
    ),
    "table_huge_step": ("p.csv", lambda p: p.write_text(TABLE + ROWS + "a,0,99999999999,0,0,1\n"), "lacks steps"),
    "table_fractional_step": (
        "p.csv",
        lambda p: p.write_text(TABLE + ROWS.replace("a,0,3,", "a,0,3.5,")),
        "row 4: 3.5 is not an integer",
    ),
    "table_null_track": (
        "p.csv",
        lambda p: p.write_text(TABLE + ROWS.replace("a,0,2,", ",0,2,")),
        "column track_id, row 3",
    ),
    "table_header_only": ("p.csv", lambda p: p.write_text(TABLE), "no rows"),
    "table_empty": ("p.csv", lambda p: p.write_text(""), "file is empty"),
    "table_truncated_parquet": ("p.parquet", lambda p: p.write_bytes(b"PAR1\x00\x01"), "cannot be read as parquet"),
}


@pytest.mark.parametrize("command", ["audit", "project"])
@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_prediction_files_exit_2_with_one_line(tmp_path, capsys, case, command):
    name, writer, fragment = BAD_FILES[case]
    path = tmp_path / name
    writer(path)
    extra = ["--out", str(tmp_path / "o.csv"), "--no-progress"] if command == "project" else []
    code = main([command, str(path), "--dt", "0.1"] + extra)
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("kinprior: error: ")
    assert fragment in err, err
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("dt", ["inf", "nan", "-0.1"])
def test_project_rejects_bad_dt(tmp_path, capsys, dt):
    code = main(["project", str(write_predictions(tmp_path)), "--dt", dt, "--out", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "finite and > 0" in err and len(err.strip().splitlines()) == 1


def test_fixture_prediction_files_flag_the_teleport(capsys):
    """The three formats from tests/fixtures/predictions: mode 1 has a 3 m lateral teleport."""
    folder = Path(__file__).resolve().parents[1] / "fixtures" / "predictions"
    for name, dt in (("av2_submission.parquet", 0.1), ("nuscenes.json", 0.5), ("table.csv", 0.1)):
        assert main(["audit", str(folder / name), "--dt", "0.1", "--format", "json"]) == 1
        captured = capsys.readouterr()
        out = json.loads(captured.out)
        assert [r["feasible"] for r in out["trajectories"]] == [True, False], name
        # a format with its own step: --dt is ignored, and said once
        assert ("--dt 0.1 ignored" in captured.err) == (dt != 0.1), (name, captured.err)
        assert out["summary"]["dt_s"] == dt


# --- --tolerance -------------------------------------------------------------------------


def write_jittery(tmp_path):
    """A slow (1.5 m/s) straight line with +-1 cm of alternating lateral jitter: strictly its
    curvature exceeds the vehicle limit, but moving no point by more than 2 cm fixes it."""
    t = np.arange(40) * DT
    y = 0.01 * (-1.0) ** np.arange(40)
    rows = ["track_id,mode,step,x_m,y_m"] + [f"j,0,{k},{1.5 * t[k]:.6f},{y[k]:.6f}" for k in range(40)]
    f = tmp_path / "jitter.csv"
    f.write_text("\n".join(rows) + "\n")
    return f


def test_tolerance_strict_is_the_default_and_measured_forgives_jitter(tmp_path, capsys):
    f = write_jittery(tmp_path)
    results = {}
    for extra in ([], ["--tolerance", "strict"], ["--tolerance", "measured"]):
        expected = 0 if "measured" in extra else 1  # strictly infeasible, feasible within the tolerance
        assert main(["audit", str(f), "--dt", "0.1", "--format", "json"] + extra) == expected
        results[tuple(extra)] = json.loads(capsys.readouterr().out)
    assert results[()]["trajectories"][0]["feasible"] is False
    assert results[()]["summary"]["tolerance"] == "strict"
    assert results[("--tolerance", "strict")]["trajectories"][0]["feasible"] is False
    measured = results[("--tolerance", "measured")]
    assert measured["trajectories"][0]["feasible"] is True and measured["summary"]["tolerance"] == "measured"
    assert measured["summary"]["strictly_infeasible"] == 1 and measured["summary"]["infeasible"] == 0
    # a real fault stays infeasible with the tolerance
    assert (
        main(["audit", str(write_predictions(tmp_path)), "--dt", "0.1", "--format", "json", "--tolerance", "measured"])
        == 1
    )
    bad = [(r["track_id"], r["mode"]) for r in json.loads(capsys.readouterr().out)["trajectories"] if not r["feasible"]]
    assert bad == [("b", 1)]


# --- --tracks ----------------------------------------------------------------------------


def write_tracks_with_id_switch(tmp_path):
    """Two cars 4 m apart side by side at 10 m/s; at t = 2.0 s the tracker swaps their IDs (the
    track "swap" jumps 4 m sideways), "steady" keeps its car; "short" has 3 points."""
    rows = ["track_id,timestamp_s,x_m,y_m,object_class"]
    for k in range(40):
        t = k * DT
        rows.append(f"steady,{t:.1f},{10 * t:.4f},0.0,car")
        rows.append(f"swap,{t:.1f},{10 * t:.4f},{0.0 if t < 2.0 - 1e-9 else 4.0},car")
    rows += [f"short,{k * DT:.1f},{k},0,car" for k in range(3)]
    f = tmp_path / "tracker.csv"
    f.write_text("\n".join(rows) + "\n")
    return f


@pytest.mark.parametrize("fmt", ["json", "csv", "table"])
def test_audit_tracks_finds_an_id_switch(tmp_path, capsys, fmt):
    code = main(["audit", "--tracks", str(write_tracks_with_id_switch(tmp_path)), "--format", fmt])
    out = capsys.readouterr().out
    assert code == 1  # the switched track is infeasible
    if fmt == "json":
        data = json.loads(out)
        r = {t["track_id"]: t for t in data["tracks"]}
        assert r["steady"]["feasible"] is True and r["steady"]["strictly_feasible"] is True
        assert r["swap"]["feasible"] is False
        w = r["swap"]["worst"]
        # smoothed, the 4 m jump stays within every kinematic limit; the residuals step at 2.0 s
        assert r["swap"]["strictly_feasible"] is False and r["swap"]["violated"] == ["position_jump"]
        assert w["quantity"] == "position_jump" and w["time_s"] == pytest.approx(2.0) and w["value"] > w["limit"]
        assert r["short"]["judged"] is False and r["short"]["feasible"] is None and "too_short" in r["short"]["flags"]
        assert data["summary"]["tolerance"] == "measured" and data["summary"]["infeasible"] == 1
    elif fmt == "csv":
        lines = out.strip().splitlines()
        assert lines[0].startswith("track_id,object_class,feasible,strictly_feasible,worst_quantity,worst_time_s")
        cells = {line.split(",")[0]: line.split(",") for line in lines[1:]}
        assert cells["swap"][2] == "0" and cells["steady"][2] == "1" and cells["short"][2] == ""
        assert abs(float(cells["swap"][5]) - 2.0) <= 0.3
    else:
        assert "1 infeasible with tolerance measured" in out and "too_short" in out


def test_audit_tracks_splits_at_gaps_and_rejects_mixed_arguments(tmp_path, capsys):
    rows = ["track_id,timestamp_s,x_m,y_m,object_class"]
    rows += [f"g,{t:.1f},{10 * t:.3f},0,car" for t in list(np.arange(10) * DT) + list(3.0 + np.arange(10) * DT)]
    f = tmp_path / "gap.csv"
    f.write_text("\n".join(rows) + "\n")
    assert main(["audit", "--tracks", str(f), "--format", "json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)["tracks"]
    assert r["feasible"] is True and "split_runs:2" in r["flags"]
    for extra in (["--dt", "0.1"], ["--plot", str(tmp_path / "x.png")], [str(f)]):
        assert main(["audit", "--tracks", str(f)] + extra) == 2
        assert "--tracks audits tracks alone" in capsys.readouterr().err
    assert main(["audit"]) == 2
    assert "needs PREDICTIONS" in capsys.readouterr().err


def test_audit_tracks_on_fixture_formats(capsys):
    root = Path(__file__).resolve().parents[1] / "fixtures"
    assert main(["audit", "--tracks", str(root / "av2_scenario" / "scenario_fixture.parquet"), "--format", "json"]) == 0
    r = {t["track_id"]: t for t in json.loads(capsys.readouterr().out)["tracks"]}
    assert r["car"]["feasible"] is True and r["ped"]["judged"] is False


# --- project: exit 1, status columns, --history ------------------------------------------


def test_project_status_columns_history_and_exit_1(tmp_path, capsys):
    import pyarrow.parquet as pq

    preds = write_predictions(tmp_path)  # a, b; mode 1 of b teleports; mode 1 curves gently
    rows = ["track_id,timestamp_s,x_m,y_m,object_class"]
    rows += [f"a,{k * DT:.1f},{-12 * (10 - k) * DT:.3f},0,car" for k in range(10)]  # continues into step 0
    rows += [
        f"b,{k * DT:.1f},{-100 * (10 - k) * DT:.3f},0,car" for k in range(10)
    ]  # 100 m/s: no continuation at 12 m/s
    hist = tmp_path / "h.csv"
    hist.write_text("\n".join(rows) + "\n")
    out = tmp_path / "proj.parquet"
    code = main(["project", str(preds), "--dt", "0.1", "--history", str(hist), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1 and "2 failed" in err
    table = pq.read_table(out).to_pydict()
    assert table["step"][:3] == [0, 1, 2] and len(table["step"]) == 4 * 30
    first = {
        (table["track_id"][i], table["mode"][i]): {
            c: table[c][i] for c in ("success", "status", "iterations", "max_change_m", "object_class")
        }
        for i in range(0, len(table["step"]), 30)
    }
    assert first[("a", 0)] == {
        "success": True,
        "status": "feasible_input",
        "iterations": 0,
        "max_change_m": 0.0,
        "object_class": "vehicle",
    }
    assert first[("a", 1)]["success"] and first[("a", 1)]["max_change_m"] == 0.0
    for m in (0, 1):
        assert first[("b", m)]["success"] is False and first[("b", m)]["status"] in ("infeasible", "failed")
    # without the impossible history everything projects (exit 0) and the result, behind track a's history, is feasible
    rows = [r for r in rows if not r.startswith("b,")]
    hist.write_text("\n".join(rows) + "\n")
    assert main(["project", str(preds), "--dt", "0.1", "--history", str(hist), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["audit", str(out), "--dt", "0.1", "--history", str(hist), "--format", "json"]) == 0
    assert all(r["feasible"] for r in json.loads(capsys.readouterr().out)["trajectories"])
    projected = pq.read_table(out).to_pydict()
    # the teleporting mode b/1 was changed, the rest not
    changed = {
        (projected["track_id"][i], projected["mode"][i]) for i in range(0, 120, 30) if projected["max_change_m"][i] > 0
    }
    assert changed == {("b", 1)}


# --- the --tracks building blocks --------------------------------------------------------


def test_resample_is_exact_for_polynomials_up_to_degree_5(rng):
    from kinprior.workflows.track_review import resample_smoothed

    t = np.cumsum(np.r_[0.0, 0.1 + rng.uniform(-0.006, 0.006, 49)])  # Argoverse 1's clock
    c = rng.normal(size=(6, 2)) / np.array([1, 1, 2, 6, 24, 120])[:, None]
    pos = lambda s: sum(c[i] * s[:, None] ** i for i in range(6))  # noqa: E731
    vel = lambda s: sum(i * c[i] * s[:, None] ** (i - 1) for i in range(1, 6))  # noqa: E731
    acc = lambda s: sum(i * (i - 1) * c[i] * s[:, None] ** (i - 2) for i in range(2, 6))  # noqa: E731
    grid, p = resample_smoothed(t, pos(t), vel(t), acc(t), 0.1)
    assert grid[0] == t[0] and grid[-1] <= t[-1] < grid[-1] + 0.1
    np.testing.assert_allclose(np.diff(grid), 0.1, atol=1e-12)
    np.testing.assert_allclose(p, pos(grid), atol=1e-9)


def test_sampling_runs_cut_gaps_and_mark_jitter(rng):
    from kinprior.workflows.track_review import sampling_runs

    uniform = np.arange(20) * 0.1
    assert sampling_runs(uniform) == [(0, 20, pytest.approx(0.1), True)]
    gap = np.r_[np.arange(10) * 0.1, 3.0 + np.arange(10) * 0.1]
    assert [(a, b, u) for a, b, _, u in sampling_runs(gap)] == [(0, 10, True), (10, 20, True)]
    jitter = np.cumsum(np.r_[0.0, 0.1 + rng.uniform(-0.006, 0.006, 30)])
    ((a, b, dt, u),) = sampling_runs(jitter)
    assert (a, b, u) == (0, 31, False) and abs(dt - 0.1) < 0.006
    assert sampling_runs(uniform[:3]) == []


def test_residual_jump_finds_the_step():
    from kinprior.workflows.track_review import JUMP_WINDOW, residual_jump

    obs = np.zeros((30, 2))
    obs[12:, 1] = 4.0
    smoothed = np.zeros((30, 2))
    value, k = residual_jump(obs, smoothed, np.ones(30, bool))
    assert value == pytest.approx(4.0) and k == 12
    missed = np.ones(30, bool)
    missed[10:14] = False  # no full window on either side of the step: it cannot be judged there
    value, k = residual_jump(obs, smoothed, missed)
    assert value < 4.0 and not (8 <= k <= 15 and value > 3.0)
    assert residual_jump(
        obs[: 2 * JUMP_WINDOW - 1], smoothed[: 2 * JUMP_WINDOW - 1], np.ones(2 * JUMP_WINDOW - 1, bool)
    ) == (0.0, -1)


def test_audit_tracks_resamples_a_jittering_clock(tmp_path, capsys, rng):
    t = np.cumsum(np.r_[0.0, 0.1 + rng.uniform(-0.006, 0.006, 49)])
    rows = ["track_id,timestamp_s,x_m,y_m,object_class"] + [f"j,{s:.6f},{12 * s:.6f},{0.5 * s * s:.6f},car" for s in t]
    f = tmp_path / "jitter.csv"
    f.write_text("\n".join(rows) + "\n")
    assert main(["audit", "--tracks", str(f), "--format", "json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)["tracks"]
    assert r["judged"] and r["feasible"] is True and "resampled" in r["flags"]


def test_audit_tracks_a_track_resampled_below_four_points_is_not_judged(tmp_path, capsys):
    """Found by the property campaign: four irregular rows (0.0018 .. 0.318 s) resample to three
    points on their grid, too few for jerk; the track was reported judged with an empty worst."""
    rows = ["track_id,timestamp_s,x_m,y_m,object_class"]
    irregular = [(0.001803, -0.0265, 0.1206), (0.108151, -1.5908, 1.8227), (0.214236, -3.1513, 3.5517)]
    irregular.append((0.31767, -4.6727, 5.3188))
    rows += [f"irregular,{t},{x},{y},large_vehicle" for t, x, y in irregular]
    rows += [f"steady,{k * DT:.1f},{10 * k * DT:.3f},0,car" for k in range(20)]
    path = tmp_path / "tracks.csv"
    path.write_text("\n".join(rows) + "\n")
    assert main(["audit", "--tracks", str(path), "--format", "json"]) == 0
    r = {t["track_id"]: t for t in json.loads(capsys.readouterr().out)["tracks"]}
    assert r["irregular"]["judged"] is False and r["irregular"]["feasible"] is None
    assert "too_short" in r["irregular"]["flags"] and r["irregular"]["worst"] == {}
    assert r["steady"]["judged"] is True and r["steady"]["worst"]["quantity"]


# --- exit codes and --violations ----------------------------------------------------------------


def write_brake_and_cruise(tmp_path):
    """Two vehicles at dt 0.1 s: ``brake`` stops from 20 m/s at 20 m/s^2 (x = 20 t - 10 t^2 until
    t = 1 s, then held), ``cruise`` holds 10 m/s. Points at t = 0.1 .. 3.0 s (steps 0 .. 29)."""
    t = np.arange(1, 31) * 0.1
    x_brake = np.where(t < 1.0, 20 * t - 10 * t**2, 10.0)
    rows = ["track_id,mode,step,x_m,y_m"]
    rows += [f"brake,0,{k},{x_brake[k]:.9f},0" for k in range(30)]
    rows += [f"cruise,0,{k},{10 * t[k]:.9f},0" for k in range(30)]
    f = tmp_path / "brake.csv"
    f.write_text("\n".join(rows) + "\n")
    return f


def test_audit_exit_codes_are_0_1_2_and_exit_zero_opts_out(tmp_path, capsys):
    f = write_brake_and_cruise(tmp_path)
    assert main(["audit", str(f), "--dt", "0.1"]) == 1
    assert main(["audit", str(f), "--dt", "0.1", "--exit-zero"]) == 0
    feasible_only = tmp_path / "cruise.csv"
    feasible_only.write_text("\n".join(line for line in f.read_text().splitlines() if not line.startswith("brake")))
    assert main(["audit", str(feasible_only), "--dt", "0.1"]) == 0
    assert main(["audit", str(tmp_path / "missing.csv"), "--dt", "0.1", "--exit-zero"]) == 2
    err = capsys.readouterr().err
    assert "missing.csv" in err
    # the class assumed without a history is said on stderr, once per call
    assert err.count("judged as class 'vehicle'") == 3 and err.count("without a history prefix") == 3


@pytest.mark.parametrize("fmt", ["json", "csv", "table"])
def test_violations_name_the_braking_limit_with_its_steps(tmp_path, capsys, fmt):
    """Hand-computed: positions x_k = 20 t - 10 t^2 at t = 0.1 (k + 1) until t = 1 s. The audit's
    acceleration entries (second differences) ending at points 2 .. 9 are exactly -20 m/s^2
    (the vehicle's braking limit is 11.5), the one ending at point 10 mixes the stop
    ((10 - 2 * 10 + 9.9) / 0.01 = -10, within), the next is 0; so the jerk entries ending at
    points 10 and 11 are (-10 + 20) / 0.1 = (0 + 10) / 0.1 = 100 m/s^3 (limit 50)."""
    code = main(["audit", str(write_brake_and_cruise(tmp_path)), "--dt", "0.1", "--violations", "--format", fmt])
    out = capsys.readouterr().out
    assert code == 1
    if fmt == "json":
        data = json.loads(out)
        rows = data["violations"]
        by_limit = data["violations_by_limit"]
    elif fmt == "csv":
        lines = out.strip().splitlines()
        header = lines[0].split(",")
        rows = [dict(zip(header, ln.split(","))) for ln in lines[1:]]
        for r in rows:
            for k in ("first_step", "last_step", "steps", "mode"):
                r[k] = int(r[k])
            for k in ("worst_value", "limit_value", "excess"):
                r[k] = float(r[k])
        by_limit = None
    else:
        assert "max_longitudinal_deceleration_mps2" in out and "3 violations" in out
        return
    assert {r["track_id"] for r in rows} == {"brake"}
    dec = [r for r in rows if r["limit"] == "max_longitudinal_deceleration_mps2"]
    assert len(dec) == 1
    d = dec[0]
    assert d["quantity"] == "longitudinal_acceleration"
    assert (d["first_step"], d["last_step"], d["steps"]) == (2, 9, 8)
    assert d["worst_value"] == pytest.approx(-20.0, abs=1e-5)
    assert d["limit_value"] == pytest.approx(11.5) and d["excess"] == pytest.approx(8.5, abs=1e-5)
    # never filed under the speeding-up limit
    assert not [r for r in rows if r["limit"] == "max_longitudinal_acceleration_mps2"]
    jerk = [r for r in rows if r["limit"] == "max_jerk_mps3"]
    assert len(jerk) == 1 and jerk[0]["worst_value"] == pytest.approx(100.0, abs=1e-3)
    if by_limit is not None:
        assert by_limit == {
            "max_longitudinal_deceleration_mps2": 1,
            "max_total_acceleration_mps2": 1,
            "max_jerk_mps3": 1,
        }


def test_violations_with_tracks_is_refused_with_a_reason(tmp_path, capsys):
    assert main(["audit", "--tracks", str(write_tracks_with_id_switch(tmp_path)), "--violations"]) == 2
    assert "--violations" in capsys.readouterr().err


def test_project_notes_trajectories_moved_beyond_the_threshold(tmp_path, capsys):
    """The teleporting mode (3 m sideways) is moved about 1.5 m by its projection: a note with
    a 1 m threshold, none with the default 2 m."""
    f = write_predictions(tmp_path)
    assert main(["project", str(f), "--dt", "0.1", "--out", str(tmp_path / "a.csv"), "--no-progress"]) == 0
    assert "moved more than" not in capsys.readouterr().err
    code = main(
        ["project", str(f), "--dt", "0.1", "--out", str(tmp_path / "b.csv"), "--no-progress", "--warn-change-m", "0.5"]
    )
    err = capsys.readouterr().err
    assert code == 0 and "1 trajectories moved more than 0.5 m" in err and "track 'b' mode 1" in err
