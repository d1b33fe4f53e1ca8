"""Argoverse 1 import, its BEV, the baselines and ``siptraj eval --format json`` on tiny synthetic scenarios."""

import json

import numpy as np
import pytest

from kinprior.core.errors import KinpriorInputError
from kinprior.io.av1 import read_av1_scenarios
from siptraj.cli import main
from siptraj.config import SIPTrajConfig
from siptraj.data.av1 import AV1_BEV_CHANNELS, assign_splits, import_av1, parse_splits, scenario_samples
from siptraj.data.dataset import load_split
from siptraj.evaluation.baselines import (
    HEADLINE_KEYS,
    NearestNeighbour,
    constant_velocity_kinprior,
    constant_velocity_mean,
    headline_metrics,
)
from tests.helpers import av1_csv_text, av1_scenario_rows

CFG = SIPTrajConfig.preset("av1")


def make_folder(root, n=6, seed=0):
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        (root / f"{i + 1}.csv").write_text(av1_csv_text(av1_scenario_rows(seed=seed + i)))
    return root


def test_parse_and_assign_splits():
    assert parse_splits("train=0.9,val=0.1") == {"train": 0.9, "val": 0.1}
    assert parse_splits("test=1") == {"test": 1.0}
    for bad in ("train=0.5", "train=x,val=1", "foo=1", "train=0.5,train=0.5"):
        with pytest.raises(ValueError):
            parse_splits(bad)
    ids = [str(i) for i in range(100)]
    a = assign_splits(ids, {"train": 0.9, "val": 0.1}, seed=3)
    assert a == assign_splits(list(reversed(ids)), {"train": 0.9, "val": 0.1}, seed=3)  # order-free, reproducible
    assert sum(v == "val" for v in a.values()) == 10
    assert a != assign_splits(ids, {"train": 0.9, "val": 0.1}, seed=4)


def test_samples_do_not_see_the_future(tmp_path):
    rows = av1_scenario_rows(seed=11)
    (sc,) = read_av1_scenarios(_one(tmp_path / "x.csv", rows))
    changed = sc.positions_m.copy()
    changed[:, 20:] += 7.0  # move every future
    sc2 = type(sc)(**{**sc.__dict__, "positions_m": changed})
    # training targets: the AGENT, the AV and the OTHERS track present in all frames that moves
    assert [i["object_type"] for _, _, i, _ in scenario_samples(sc, CFG, "moving")] == ["AGENT", "AV", "OTHERS"]
    s1, s2 = scenario_samples(sc, CFG, "agent"), scenario_samples(sc2, CFG, "agent")
    assert len(s1) == len(s2) == 1
    # other-3 (frames 15-39 with gaps, moving) has 4 of 20 history frames and misses future frames;
    # lowering the history requirement does not take a track that misses future frames
    assert len(scenario_samples(sc, CFG, "moving", min_history_frames=1)) == 3
    for (a, bev_a, _, raw_a), (b, bev_b, _, raw_b) in zip(s1, s2):
        for name in ("agent_hist", "agent_mask", "phys", "bev_from_target"):
            np.testing.assert_array_equal(a[name], b[name])
        np.testing.assert_array_equal(bev_a, bev_b)
        np.testing.assert_array_equal(raw_a, raw_b)
        assert not np.allclose(a["fut"], b["fut"])
    smp, bev, info, raw = s1[0]
    assert info["object_type"] == "AGENT" and info["agent_class"] == "vehicle" and info["city"] == "PIT"
    assert bev.shape == (len(AV1_BEV_CHANNELS), CFG.bev_height, CFG.bev_width) and bev.dtype == np.uint8
    assert bev[0].max() > 0 and bev[3].max() > 0  # sweep and occupancy of the others
    # the AGENT drives along +x at 10 m/s: the target frame's x is its heading
    assert smp["agent_hist"][0, -1, 2] == pytest.approx(10.0, abs=1.0)
    assert np.all(np.diff(smp["fut"][:, 0]) > 0.5)
    assert smp["agent_mask"][0].all() and smp["agent_mask"].any(1).sum() >= 3
    assert smp["agent_hist"][1:, :, 16].max() == 1.0  # the AV is flagged as ego
    np.testing.assert_allclose(raw[-1], 0.0, atol=0.3)  # raw last position near the smoothed origin


def _one(path, rows):
    path.write_text(av1_csv_text(rows))
    return path


def test_import_splits_targets_and_reproducibility(tmp_path):
    src = make_folder(tmp_path / "csv", 8)
    import_av1(src, tmp_path / "d1", {"train": 0.75, "val": 0.25}, CFG, seed=0, workers=1, progress=False)
    import_av1(src, tmp_path / "d2", {"train": 0.75, "val": 0.25}, CFG, seed=0, workers=1, progress=False)
    m1 = json.loads((tmp_path / "d1" / "train" / "manifest.json").read_text())
    m2 = json.loads((tmp_path / "d2" / "train" / "manifest.json").read_text())
    assert m1["files"] == m2["files"]
    tr, va = load_split(tmp_path / "d1", "train", CFG), load_split(tmp_path / "d1", "val", CFG)
    assert len(va) == 2 and all(i["object_type"] == "AGENT" for i in va.info)  # eval split: the AGENT only
    assert len(tr) == 18 and {i["object_type"] for i in tr.info} == {"AGENT", "AV", "OTHERS"}
    assert not {i["scenario_id"] for i in tr.info} & {i["scenario_id"] for i in va.info}  # split by scenario
    import_av1(src, tmp_path / "d3", {"test": 1.0}, CFG, seed=0, workers=1, progress=False)
    te = load_split(tmp_path / "d3", "test", CFG)
    assert len(te) == 8 and all(i["object_type"] == "AGENT" for i in te.info)
    import_av1(src, tmp_path / "d4", {"train": 1.0}, CFG, seed=0, targets="agent", workers=1, progress=False)
    assert len(load_split(tmp_path / "d4", "train", CFG)) == 8


def test_import_cli_bad_input_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "1.csv").write_text(av1_csv_text([r for r in av1_scenario_rows(seed=1) if r[2] != "AGENT"]))
    code = main(["import", "av1", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "AGENT" in err and "1.csv" in err
    good = make_folder(tmp_path / "good", 2)
    code = main(["import", "av1", str(good), "--out", str(tmp_path / "o"), "--splits", "train=0.5"])
    err = capsys.readouterr().err
    assert code == 2 and "--splits" in err and len(err.strip().splitlines()) == 1
    code = main(["import", "av1", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert code == 2 and "does not exist" in capsys.readouterr().err


def test_baselines_and_eval_json(tmp_path, capsys):
    from siptraj.model.network import SIPTraj
    from siptraj.training.train import save_inference

    src = make_folder(tmp_path / "csv", 6)
    data = tmp_path / "data"
    import_av1(src, data, {"train": 0.5, "val": 0.5}, CFG, seed=1, workers=1, progress=False)
    va, tr = load_split(data, "val", CFG), load_split(data, "train", CFG)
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


def test_timed_schedule_and_init(tmp_path):
    from siptraj.model.network import SIPTraj
    from siptraj.training.train import TrainConfig, init_from_model, lr_time_factor, save_inference, train

    assert lr_time_factor(0.0, 0.02) == pytest.approx(1e-3 / 0.05)
    assert lr_time_factor(0.05, 0.02) == pytest.approx(1.0)
    assert lr_time_factor(1.0, 0.02) == pytest.approx(0.02) and lr_time_factor(2.0, 0.02) == pytest.approx(0.02)
    assert lr_time_factor(0.3, 0.02) > lr_time_factor(0.6, 0.02)
    src = make_folder(tmp_path / "csv", 3)
    import_av1(src, tmp_path / "d", {"train": 1.0}, CFG, seed=0, workers=1, progress=False)
    from dataclasses import replace

    cfg = replace(CFG, n_anchors=6)  # 9 training targets: fewer anchors than the preset's 36
    tr = load_split(tmp_path / "d", "train", cfg)
    tc = TrainConfig(epochs=50, batch_size=4, max_minutes=0.005, timed_schedule=True)
    train(cfg, tc, tr, tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "model" / "model.safetensors").exists()
    rows = open(tmp_path / "run" / "log.csv").read().splitlines()
    assert 2 <= len(rows) < 51  # stopped by the time budget, not after the 50 epochs
    other = SIPTraj(cfg)
    copied, total = init_from_model(other, tmp_path / "run" / "model")
    assert copied == total - 1  # everything but the anchors (refitted on the training split)
    save_inference(other, tmp_path / "m2")


def test_partial_history_targets(tmp_path):
    """A moving OTHERS track that appears at frame 8 and stays to the end: a training target with
    --min-history-frames 12 or less (its history masked before frame 8), not with the default 20."""
    rows = av1_scenario_rows(seed=4, n_others=2)
    frame8 = sorted({r[0] for r in rows})[8]
    rows = [r for r in rows if not (r[1] == "other-1" and r[0] < frame8)]
    (sc,) = read_av1_scenarios(_one(tmp_path / "x.csv", rows))
    ids = lambda m: [i["track_id"] for _, _, i, _ in scenario_samples(sc, CFG, "moving", min_history_frames=m)]  # noqa: E731
    assert "other-1" not in ids(20) and "other-1" not in ids(13)
    sample = next(
        s for s, _, i, _ in scenario_samples(sc, CFG, "moving", min_history_frames=12) if i["track_id"] == "other-1"
    )
    assert not sample["agent_mask"][0, :8].any() and sample["agent_mask"][0, 8:].all()
    assert sample["fut_mask"].all()
    with pytest.raises(KinpriorInputError, match="min-history-frames"):
        import_av1(_one(tmp_path / "y.csv", rows), tmp_path / "d", {"train": 1.0}, CFG, min_history_frames=0)


def test_repeat_draws_the_chosen_samples_n_times_per_epoch(tmp_path):
    from siptraj.training.train import TrainConfig, epoch_rows

    src = make_folder(tmp_path / "csv", 3)
    import_av1(src, tmp_path / "d", {"train": 1.0}, CFG, seed=0, workers=1, progress=False)
    tr = load_split(tmp_path / "d", "train", CFG)
    agent = [i for i, info in enumerate(tr.info) if info["object_type"] == "AGENT"]
    assert len(agent) == 3 and len(tr) > 3
    assert np.array_equal(epoch_rows(tr, ""), np.arange(len(tr)))
    rows = epoch_rows(tr, "object_type=AGENT:3")
    counts = np.bincount(rows, minlength=len(tr))
    assert len(rows) == len(tr) + 2 * 3
    assert all(counts[i] == 3 for i in agent) and all(c == 1 for i, c in enumerate(counts) if i not in agent)
    for bad, msg in (
        ("object_type=AGENT", "FIELD=VALUE:N"),
        ("object_type=AGENT:0", "FIELD=VALUE:N"),
        ("=x:2", "FIELD"),
    ):
        with pytest.raises(ValueError, match=msg):
            TrainConfig(repeat=bad)
    with pytest.raises(ValueError, match="info field 'colour'"):
        epoch_rows(tr, "colour=red:2")
    with pytest.raises(ValueError, match="object_type == 'BUS'"):
        epoch_rows(tr, "object_type=BUS:2")


def test_predict_writes_world_coordinates_ids_and_history_that_kinprior_reads(tmp_path, capsys):
    """siptraj predict -> kinprior audit --history -> kinprior project, no conversion: the modes
    come back in the source's world frame with scenario / track ids, timestamps and dt; the
    ground truth written as "predictions" lands on the world-frame future the CSVs hold."""
    import csv

    import torch

    from kinprior.cli import main as kinprior_main
    from kinprior.io.predictions import read_predictions
    from siptraj.evaluation.evaluate import write_predictions
    from siptraj.model.network import SIPTraj
    from siptraj.training.train import save_inference

    src = make_folder(tmp_path / "csv", 4)
    data = tmp_path / "data"
    import_av1(src, data, {"val": 1.0}, CFG, seed=1, workers=1, progress=False)
    va = load_split(data, "val", CFG)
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
