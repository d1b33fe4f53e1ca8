import json

import numpy as np
import pytest

from kinprior.cli import main
from kinprior.errors import KinpriorInputError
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
    assert code == 0
    bad = [(r["track_id"], r["mode"]) for r in out["trajectories"] if not r["feasible"]]
    assert bad == [("b", 1)]
    r = out["trajectories"][3]
    assert set(r["worst"]) == {"quantity", "step", "value", "limit"}
    assert out["summary"]["infeasible"] == 1


def test_audit_history_catches_a_start_jump(tmp_path, capsys):
    preds = write_predictions(tmp_path, jump=False)
    main(["audit", str(preds), "--dt", "0.1", "--format", "json", "--history", str(write_history(tmp_path))])
    assert all(r["feasible"] for r in json.loads(capsys.readouterr().out)["trajectories"])
    main(["audit", str(preds), "--dt", "0.1", "--format", "json", "--history", str(write_history(tmp_path, offset=-4.0))])
    assert not any(r["feasible"] for r in json.loads(capsys.readouterr().out)["trajectories"])


def test_audit_plot_and_csv(tmp_path, capsys):
    png = tmp_path / "a.png"
    code = main(["audit", str(write_predictions(tmp_path)), "--dt", "0.1", "--format", "csv", "--plot", str(png)])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0 and png.stat().st_size > 10_000
    assert out[0].startswith("track_id,mode") and len(out) == 5


def test_project_then_audit_is_feasible(tmp_path, capsys):
    out = tmp_path / "proj.parquet"
    code = main(["project", str(write_predictions(tmp_path)), "--dt", "0.1", "--out", str(out), "--no-progress"])
    assert code == 0
    capsys.readouterr()
    main(["audit", str(out), "--dt", "0.1", "--format", "json"])
    assert all(r["feasible"] for r in json.loads(capsys.readouterr().out)["trajectories"])


@pytest.mark.parametrize("args,fragment", [
    (["--dt", "0"], "needs --dt"),
    ([], "needs --dt"),
])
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
    f.write_text(json.dumps([{"instance": "inst", "sample": "smp", "prediction": pred, "probabilities": [0.5, 0.3, 0.2]}]))
    ps = read_nuscenes_predictions(f)
    assert ps.dt_s == 0.5 and ps.trajectories_m.shape == (3, 12, 2) and list(ps.mode) == [0, 1, 2]


def test_av2_submission_reader(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    xs = [list(np.arange(60) * 1.0)] * 2
    table = pa.table({"scenario_id": ["s", "s"], "track_id": ["t", "t"], "probability": [0.6, 0.4],
                      "predicted_trajectory_x": xs, "predicted_trajectory_y": [[0.0] * 60] * 2})
    pq.write_table(table, tmp_path / "sub.parquet")
    ps = read_predictions(tmp_path / "sub.parquet")
    assert ps.dt_s == 0.1 and ps.trajectories_m.shape == (2, 60, 2) and list(ps.mode) == [0, 1]
    pq.write_table(pa.table({"scenario_id": ["s"]}), tmp_path / "bad.parquet")
    with pytest.raises(KinpriorInputError, match="missing column"):
        read_av2_submission(tmp_path / "bad.parquet")
