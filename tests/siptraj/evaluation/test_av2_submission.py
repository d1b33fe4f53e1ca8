"""``siptraj predict --format av2``: the AV2 submission parquet, its six most probable modes, and
the round trip import av2 -> train -> predict -> ``kinprior audit`` / ``read_predictions``."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest

from kinprior.cli import main as kinprior_main
from kinprior.io.predictions import read_predictions
from siptraj.cli import main
from siptraj.data.dataset import DatasetError, load_split
from siptraj.evaluation.av2_submission import most_probable_modes, write_av2_submission
from tests.siptraj.av2_scenarios import write_folder
from tests.siptraj.helpers import TINY

#: TINY with AV2's data contract and K = 8 modes (the submission keeps 6)
TINY_AV2 = TINY.replace(dt_s=0.1, history_steps=50, future_steps=60, n_modes=8)
XY = ("predicted_trajectory_x", "predicted_trajectory_y")


def test_most_probable_modes_keeps_six_renormalised():
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(3, 8, 60, 2))
    prob = rng.dirichlet(np.ones(8), size=3)
    top, p = most_probable_modes(pred, prob)
    assert top.shape == (3, 6, 60, 2) and p.shape == (3, 6)
    np.testing.assert_allclose(p.sum(1), 1.0)
    for s in range(3):
        order = np.argsort(-prob[s])[:6]
        np.testing.assert_allclose(p[s], prob[s, order] / prob[s, order].sum())
        np.testing.assert_array_equal(top[s], pred[s, order])
    few, p_few = most_probable_modes(pred[:, :4], np.zeros((3, 4)))  # fewer than 6 modes; no mass
    assert few.shape == (3, 4, 60, 2) and np.allclose(p_few, 0.25)


def test_submission_needs_poses_and_the_av2_horizon(tmp_path):
    pred, prob = np.zeros((1, 6, 60, 2)), np.full((1, 6), 1 / 6)
    split = SimpleNamespace(path=tmp_path, info=[{"scenario_id": "s", "track_id": "t"}])
    with pytest.raises(DatasetError, match="info.json: sample 0 has no world_from_target"):
        write_av2_submission(tmp_path / "x.parquet", pred, prob, split, 0.1)
    with pytest.raises(ValueError, match="the model predicts 30 of 0.1 s"):
        write_av2_submission(tmp_path / "x.parquet", pred[:, :, :30], prob, split, 0.1)
    info = {"scenario_id": "s", "track_id": "t", "world_from_target": [0, 0, 0]}
    two = SimpleNamespace(path=tmp_path, info=[info, info])
    with pytest.raises(DatasetError, match="samples 0 and 1 are both scenario 's' track 't'"):
        write_av2_submission(tmp_path / "x.parquet", np.zeros((2, 6, 60, 2)), np.full((2, 6), 1 / 6), two, 0.1)


def test_import_train_predict_av2_audit_round_trip(tmp_path, capsys):
    truth = write_folder(tmp_path / "src", n=6, seed=20)
    config = tmp_path / "tiny_av2.toml"
    overrides = {k: v for k, v in TINY_AV2.to_dict().items() if k != "name"}
    config.write_text("\n".join(f"{k} = {json.dumps(v)}" for k, v in overrides.items()) + "\n")
    data, run = tmp_path / "data", tmp_path / "run"
    argv = ["import", "av2", str(tmp_path / "src"), "--out", str(data), "--config", str(config)]
    assert main(argv + ["--splits", "train=0.5,val=0.5", "--targets", "moving"]) == 0, capsys.readouterr().err
    train = ["train", "--data", str(data), "--out", str(run), "--config", str(config), "--epochs", "1"]
    assert main(train + ["--threads", "1", "--batch-size", "16"]) == 0, capsys.readouterr().err
    model = ["--model", str(run / "model"), "--data", str(data), "--split", "val"]
    sub, table = tmp_path / "submission.parquet", tmp_path / "pred.csv"
    assert main(["predict", *model, "--format", "av2", "--out", str(sub)]) == 0, capsys.readouterr().err
    assert "AV2 submission, 3 tracks x 6 modes, city frame" in capsys.readouterr().out
    assert main(["predict", *model, "--out", str(table)]) == 0  # the CSV stays the default
    capsys.readouterr()

    # the challenge's layout: one row per (scenario, track, mode), 60-step lists, 6 modes summing to 1
    t = pq.read_table(sub)
    assert t.column_names == ["scenario_id", "track_id", "probability", *XY]
    rows = t.to_pylist()
    val = load_split(data, "val", TINY_AV2.data)
    assert len(rows) == 6 * len(val) and {r["scenario_id"] for r in rows} == {i["scenario_id"] for i in val.info}
    assert all(r["track_id"] == truth[r["scenario_id"]]["_focal"] for r in rows)
    assert all(len(r[XY[0]]) == len(r[XY[1]]) == 60 for r in rows)
    with open(table) as f:
        csv_rows = list(csv.DictReader(f))
    for info in val.info:
        mine = [r for r in rows if r["scenario_id"] == info["scenario_id"]]
        p = np.array([r["probability"] for r in mine])
        assert np.isclose(p.sum(), 1.0) and np.all(np.diff(p) <= 0)
        # the same modes as the CSV's 8 (world frame), its 6 most probable, renormalised
        tid = f"{info['scenario_id']}/{info['track_id']}"
        modes = {}
        for r in (r for r in csv_rows if r["track_id"] == tid):
            entry = modes.setdefault(int(r["mode"]), (float(r["probability"]), []))
            entry[1].append((float(r["x_m"]), float(r["y_m"])))
        assert len(modes) == 8 and all(r["frame"] == "world" for r in csv_rows)
        best = sorted(modes.values(), key=lambda m: -m[0])[:6]
        np.testing.assert_allclose(p, np.array([m[0] for m in best]) / sum(m[0] for m in best), atol=1e-5)
        for r, (_, xy) in zip(mine, best):
            np.testing.assert_allclose(np.stack([r[XY[0]], r[XY[1]]], -1), xy, atol=2e-6)

    # kinprior reads it back: ids, coordinates and probabilities survive; audit exits 0 or 1 (it read everything)
    back = read_predictions(sub)
    assert back.dt_s == 0.1 and back.trajectories_m.shape == (len(rows), 60, 2)
    assert back.scenario_id == [r["scenario_id"] for r in rows] and back.track_id == [r["track_id"] for r in rows]
    for c in (0, 1):
        np.testing.assert_array_equal(back.trajectories_m[..., c], np.array([r[XY[c]] for r in rows]))
    np.testing.assert_array_equal(back.probability, [r["probability"] for r in rows])
    assert list(back.mode) == [0, 1, 2, 3, 4, 5] * len(val)
    code = kinprior_main(["audit", str(sub), "--format", "json"])
    captured = capsys.readouterr()
    assert code in (0, 1), captured.err
    assert json.loads(captured.out)["summary"]["trajectories"] == 6 * len(val)

    # what --format av2 refuses, before the model runs
    for extra, message in (
        (["--out", str(tmp_path / "s.csv")], "--out: --format av2 writes a parquet file"),
        (["--out", str(sub), "--history-out", str(tmp_path / "h.csv")], "--history-out: only with --format csv"),
    ):
        assert main(["predict", *model, "--format", "av2", *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
