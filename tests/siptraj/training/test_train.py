"""The training loop: exact resume, refused checkpoints, the inference folder, the timed schedule,
``--init`` and ``--repeat``."""

import numpy as np
import pytest
import torch

from siptraj.cli import main as cli_main
from siptraj.config import SIPTrajConfig
from siptraj.data.av1 import import_av1
from siptraj.data.dataset import load_split
from siptraj.model.folder import CheckpointError, load_inference
from siptraj.training.checkpoints import load_checkpoint
from siptraj.training.train import TrainConfig, epoch_rows, lr_time_factor, train
from tests.siptraj.helpers import CFG, TINY, make_folder


def _state(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_resume_gives_the_same_weights_and_cut_checkpoints_are_refused(tmp_path, tiny_bench):
    data = tiny_bench
    tr, va = load_split(data, "train", TINY.data), load_split(data, "val", TINY.data)
    tc = TrainConfig(epochs=2, batch_size=16, seed=1)
    full = _state(train(TINY, tc, tr, tmp_path / "a", progress=False))
    train(TINY, tc, tr, tmp_path / "b", progress=False, stop_after_epochs=1)
    assert load_checkpoint(tmp_path / "b" / "checkpoint.pt", TINY)["epoch"] == 0
    resumed = _state(train(TINY, tc, tr, tmp_path / "b", progress=False))
    assert full.keys() == resumed.keys()
    assert all(torch.equal(full[k], resumed[k]) for k in full)
    # a checkpoint written before a setting existed resumes with that setting's default ...
    train(TINY, tc, tr, tmp_path / "c", progress=False, stop_after_epochs=1)
    ck_c = tmp_path / "c" / "checkpoint.pt"
    old_ck = torch.load(ck_c, weights_only=False)
    del old_ck["train_config"]["mirror_prob"]
    torch.save(old_ck, ck_c)
    assert all(torch.equal(full[k], v) for k, v in _state(train(TINY, tc, tr, tmp_path / "c", progress=False)).items())
    # ... and is refused with another one
    train(TINY, tc, tr, tmp_path / "d", progress=False, stop_after_epochs=1)
    with pytest.raises(CheckpointError, match="other training settings"):
        train(TINY, TrainConfig(epochs=2, batch_size=16, seed=1, mirror_prob=0.5), tr, tmp_path / "d", progress=False)
    # a checkpoint cut short (as by a kill mid-write) is never loaded as valid
    ck = tmp_path / "b" / "checkpoint.pt"
    raw = ck.read_bytes()
    ck.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(ck, TINY)
    with pytest.raises(CheckpointError, match="made for another config"):
        load_checkpoint(tmp_path / "a" / "checkpoint.pt", SIPTrajConfig.preset("cpu"))
    # inference weights round-trip through safetensors + JSON
    model = load_inference(tmp_path / "a" / "model")
    assert all(torch.equal(model.state_dict()[k], full[k]) for k in full)
    b = va.batch(np.arange(4))
    with torch.no_grad():
        assert torch.isfinite(model(b).trajectories).all()
    # predictions of a split as a long table that kinprior's audit reads
    from kinprior.io.predictions import read_predictions

    csv_path = tmp_path / "pred.csv"
    assert (
        cli_main(
            [
                "predict",
                "--model",
                str(tmp_path / "a" / "model"),
                "--data",
                str(data),
                "--split",
                "val",
                "--out",
                str(csv_path),
            ]
        )
        == 0
    )
    metrics_path = tmp_path / "eval.json"
    assert (
        cli_main(
            [
                "eval",
                "--model",
                str(tmp_path / "a" / "model"),
                "--data",
                str(data),
                "--split",
                "val",
                "--out",
                str(metrics_path),
                "--project",
                "5",
            ]
        )
        == 0
    )
    import json

    res = json.loads(metrics_path.read_text())
    assert {"all", "av2", "nuscenes", "feasibility", "feasibility_junction", "by_agent_class", "by_scenario"} <= set(
        res
    )
    assert res["after_projection"]["projection"]["projected"] <= 5
    preds = read_predictions(csv_path, dt_s=TINY.data.dt_s)
    assert preds.trajectories_m.shape == (len(va) * TINY.decoder.n_modes, TINY.data.future_steps, 2)
    assert np.isfinite(preds.probability).all()


def test_timed_schedule_and_init(tmp_path):
    from siptraj.model.folder import save_inference
    from siptraj.model.network import SIPTraj
    from siptraj.training.checkpoints import init_from_model

    assert lr_time_factor(0.0, 0.02) == pytest.approx(1e-3 / 0.05)
    assert lr_time_factor(0.05, 0.02) == pytest.approx(1.0)
    assert lr_time_factor(1.0, 0.02) == pytest.approx(0.02) and lr_time_factor(2.0, 0.02) == pytest.approx(0.02)
    assert lr_time_factor(0.3, 0.02) > lr_time_factor(0.6, 0.02)
    src = make_folder(tmp_path / "csv", 3)
    import_av1(src, tmp_path / "d", {"train": 1.0}, CFG.data, seed=0, workers=1, progress=False)
    cfg = CFG.replace(n_anchors=6)  # 9 training targets: fewer anchors than the preset's 36
    tr = load_split(tmp_path / "d", "train", cfg.data)
    tc = TrainConfig(epochs=50, batch_size=4, max_minutes=0.005, timed_schedule=True)
    train(cfg, tc, tr, tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "model" / "model.safetensors").exists()
    rows = open(tmp_path / "run" / "log.csv").read().splitlines()
    assert 2 <= len(rows) < 51  # stopped by the time budget, not after the 50 epochs
    other = SIPTraj(cfg)
    copied, total = init_from_model(other, tmp_path / "run" / "model")
    assert copied == total - 1  # everything but the anchors (refitted on the training split)
    save_inference(other, tmp_path / "m2")


def test_repeat_draws_the_chosen_samples_n_times_per_epoch(tmp_path):
    src = make_folder(tmp_path / "csv", 3)
    import_av1(src, tmp_path / "d", {"train": 1.0}, CFG.data, seed=0, workers=1, progress=False)
    tr = load_split(tmp_path / "d", "train", CFG.data)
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


def test_validation_metrics_are_logged_when_asked_for(tmp_path, tiny_bench):
    from siptraj.evaluation.evaluate import validation_metrics

    tr, va = load_split(tiny_bench, "train", TINY.data), load_split(tiny_bench, "val", TINY.data)
    tc = TrainConfig(epochs=1, batch_size=16, seed=1)
    with pytest.raises(ValueError, match="validate: give val_split and validate together"):
        train(TINY, tc, tr, tmp_path / "a", va, progress=False)
    train(TINY, tc, tr, tmp_path / "b", va, progress=False, validate=validation_metrics)
    header = (tmp_path / "b" / "log.csv").read_text().splitlines()[0].split(",")
    assert {"epoch", "lr", "seconds", "steps", "train_total", "val_mADE10", "val_MR"} <= set(header)
