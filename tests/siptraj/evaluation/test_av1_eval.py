"""The baselines, ``siptraj eval --format json``, the Argoverse 1 report and ``siptraj predict`` on tiny
Argoverse 1 scenarios."""

import json

import numpy as np
import pytest

from kinprior.io.av1 import read_av1_scenarios
from siptraj.cli import main
from siptraj.data.av1 import import_av1
from siptraj.data.dataset import load_split
from siptraj.evaluation.baselines import (
    HEADLINE_KEYS,
    NearestNeighbour,
    constant_velocity_kinprior,
    constant_velocity_mean,
    headline_metrics,
)
from tests.siptraj.helpers import CFG, make_folder


def test_baselines_and_eval_json(tmp_path, capsys):
    from siptraj.model.folder import save_inference
    from siptraj.model.network import SIPTraj

    src = make_folder(tmp_path / "csv", 6)
    data = tmp_path / "data"
    import_av1(src, data, {"train": 0.5, "val": 0.5}, CFG.data, seed=1, workers=1, progress=False)
    va, tr = load_split(data, "val", CFG.data), load_split(data, "train", CFG.data)
    # constant velocity: the AGENT drives x = 10 t (+ noise), y = 0.3 t^2 (world); predictions move forward
    cv, p = constant_velocity_mean(va, 6, 30)
    assert cv.shape == (len(va), 6, 30, 2) and np.all(p[:, 0] == 1.0) and np.all(p[:, 1:] == 0.0)
    steps = np.diff(cv[:, 0, :, 0], axis=1)
    assert np.allclose(steps, steps[:, :1]) and np.all(steps > 0.8)
    cvk, _ = constant_velocity_kinprior(va, 6, 0.1, 30)
    np.testing.assert_allclose(cvk[:, 0, 9], 10 * 0.1 * np.asarray(va.arrays["agent_vel"])[:, 0], rtol=1e-6)
    # nearest neighbour: a bank sample queried with its own history comes back first
    nn = NearestNeighbour.from_split(tr)
    f, q = nn.predict(np.asarray(tr.arrays["agent_hist"])[:, 0, :, :2], k=6)
    np.testing.assert_allclose(f[:, 0], np.asarray(tr.arrays["fut"]), atol=1e-6)
    assert np.allclose(q.sum(1), 1) and np.all(q[:, 0] >= q[:, 1])
    # perfect predictions score 0
    gt = np.asarray(va.arrays["fut"])[:, None].repeat(6, 1)
    perfect = headline_metrics(gt, np.full((len(va), 6), 1 / 6), va, 0.1)
    assert perfect["minADE6"] == 0 and perfect["minFDE1"] == 0 and perfect["MR6"] == 0
    assert perfect["brier_minFDE6"] == pytest.approx((5 / 6) ** 2)
    # the CLI
    model_dir = tmp_path / "model"
    import torch

    torch.manual_seed(0)
    save_inference(SIPTraj(CFG), model_dir)  # the av1 preset: positions head, feasible_output "project"
    out = tmp_path / "m.json"
    code = main(
        [
            "eval",
            "--model",
            str(model_dir),
            "--data",
            str(data),
            "--split",
            "val",
            "--format",
            "json",
            "--out",
            str(out),
            "--project",
            "20",
        ]
    )
    assert code == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    assert set(res) == {
        "siptraj",
        "siptraj_projected",
        "ground_truth_smoothed",
        "constant_velocity",
        "constant_velocity_kinprior",
        "nearest_neighbour",
    }
    verdicts = (
        "infeasible_rate",
        "strict_infeasible_rate_after_state",
        "infeasible_rate_after_state",
        "infeasible_rate_after_history",
        "projection_distance_median_m",
        "projection_distance_p90_m",
    )
    for name, r in res.items():
        assert set(HEADLINE_KEYS) <= set(r) and all(np.isfinite(r[k]) for k in HEADLINE_KEYS), name
        assert all(np.isfinite(r[k]) for k in verdicts), name
        assert 0 <= r["infeasible_rate_after_state"] <= 1 and r["projection_distance_failed"] >= 0, name
        assert r["minADE6"] <= r["minADE1"] + 1e-9 and r["n"] == len(va)
        assert set(r["by_city"]) == {"PIT"}
    assert res["constant_velocity"]["minADE1"] == pytest.approx(res["constant_velocity"]["minADE6"])
    # the untrained model's modes, projected after the state: strictly feasible alone and after it
    fo = res["siptraj"]["feasible_output"]
    assert fo["mode"] == "project" and fo["modes"] == 6 * len(va) and fo["projected"] > 0
    assert fo["feasible_input"] + fo["projected"] + fo["tracked"] == fo["modes"] and fo["still_infeasible"] == 0
    # the Argoverse constant velocity starts from the raw position with another velocity: flagged
    assert res["constant_velocity"]["strict_infeasible_rate_after_state"] > 0.5
    assert res["siptraj"]["infeasible_rate"] == 0.0
    assert res["siptraj"]["strict_infeasible_rate_after_state"] == 0.0
    assert res["siptraj"]["projection_distance_n"] == 0
    assert res["siptraj_projected"]["projection"]["projected"] == 0  # nothing left to project
    # the smoothed ground truth stays close to the raw one (the fixture's noise is a few cm)
    assert 0 < res["ground_truth_smoothed"]["minADE1"] < 0.2
    # the report, with a variant whose name holds "=" (av1.sh's AV1_VARIANTS: "no_bev (use_bev=false)")
    rep = tmp_path / "report"
    args = ["av1-report", "--model", str(model_dir), "--data", str(data), "--split", "val", "--metrics", str(out)]
    code = main(args + ["--out", str(rep), "--extra", f"no_bev (use_bev=false)={out}"])
    assert code == 0, capsys.readouterr().err
    text = (rep / "report.md").read_text()
    assert "no_bev (use_bev=false)" in text


def test_predict_writes_world_coordinates_ids_and_history_that_kinprior_reads(tmp_path, capsys):
    """siptraj predict -> kinprior audit --history -> kinprior project, no conversion: the modes
    come back in the source's world frame with scenario / track ids, timestamps and dt; the
    ground truth written as "predictions" lands on the world-frame future the CSVs hold."""
    import csv

    import torch

    from kinprior.cli import main as kinprior_main
    from kinprior.io.predictions import read_predictions
    from siptraj.evaluation.evaluate import write_predictions
    from siptraj.model.folder import save_inference
    from siptraj.model.network import SIPTraj

    src = make_folder(tmp_path / "csv", 4)
    data = tmp_path / "data"
    import_av1(src, data, {"val": 1.0}, CFG.data, seed=1, workers=1, progress=False)
    va = load_split(data, "val", CFG.data)
    # the ground truth as one mode: back in the world frame it equals the CSV's AGENT future
    gt = np.asarray(va.arrays["fut"], np.float64)[:, None]
    written = write_predictions(tmp_path / "gt.csv", gt, np.ones((len(va), 1)), va, 0.1, tmp_path / "hist.csv")
    assert written["frame"] == ["world"]
    ps = read_predictions(tmp_path / "gt.csv")  # no --dt: the file's dt_s column
    assert ps.dt_s == 0.1 and ps.scenario_id[0] == va.info[0]["scenario_id"]
    assert ps.track_id[0] == f"{va.info[0]['scenario_id']}/{va.info[0]['track_id']}"
    scen = read_av1_scenarios(src / f"{va.info[0]['scenario_id']}.csv")[0]
    world_future = scen.positions_m[scen.agent_index, 20:50]
    np.testing.assert_allclose(ps.trajectories_m[0], world_future, atol=1e-3)
    with open(tmp_path / "hist.csv") as f:
        hist = list(csv.DictReader(f))
    assert {h["track_id"] for h in hist} == set(ps.track_id) and len(hist) == 20 * len(va)
    # the model's modes through the CLI, then both kinprior commands, with nothing converted
    torch.manual_seed(0)
    save_inference(SIPTraj(CFG), tmp_path / "model")
    pred, hist_path = tmp_path / "pred.csv", tmp_path / "pred_hist.csv"
    argv = ["predict", "--model", str(tmp_path / "model"), "--data", str(data), "--split", "val"]
    assert main(argv + ["--out", str(pred), "--history-out", str(hist_path)]) == 0
    capsys.readouterr()
    code = kinprior_main(["audit", str(pred), "--history", str(hist_path), "--format", "json"])
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert code in (0, 1) and out["summary"]["trajectories"] == 6 * len(va)
    assert out["summary"]["dt_s"] == 0.1
    # every mode was judged after its own history: no class assumed, no --dt needed, no note
    assert "note:" not in captured.err, captured.err
    assert (code == 1) == (out["summary"]["infeasible"] > 0)
    assert kinprior_main(
        ["project", str(pred), "--history", str(hist_path), "--out", str(tmp_path / "p.csv"), "--no-progress"]
    ) in (0, 1)
    assert (tmp_path / "p.csv").stat().st_size > 0
