"""Benchmark generation, caching, loading errors, training resume, checkpoints and the CLI."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from kinprior.feasibility.audit import audit
from siptraj.cli import main as cli_main
from siptraj.config import SIPTrajConfig
from siptraj.data.bench.generate import generate_split
from siptraj.data.bench.scene import generate_scene
from siptraj.data.dataset import DatasetError, load_split
from siptraj.training.train import CheckpointError, TrainConfig, load_checkpoint, load_inference, train

TINY = SIPTrajConfig(
    name="tiny",
    max_agents=8,
    hidden_dim=16,
    n_heads=2,
    n_scene_queries=16,
    k_scene=4,
    k_neighbours=3,
    n_modes=6,
    n_anchors=8,
    decoder_layers=1,
    pcar_dim=16,
)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    generate_split(root, "train", 48, TINY, seed=3, workers=1, progress=False)
    generate_split(root, "val", 16, TINY, seed=3, workers=1, progress=False)
    return root


def test_generation_is_reproducible_bit_for_bit(tmp_path, data):
    generate_split(tmp_path, "train", 48, TINY, seed=3, workers=2, progress=False)
    for f in sorted((data / "train").iterdir()):
        assert (tmp_path / "train" / f.name).read_bytes() == f.read_bytes(), f.name
    generate_split(tmp_path / "other", "train", 48, TINY, seed=4, workers=1, progress=False)
    assert (tmp_path / "other" / "train" / "fut.npy").read_bytes() != (data / "train" / "fut.npy").read_bytes()


def test_every_ground_truth_passes_the_audit_and_the_bev_is_sensor_like(data):
    split = load_split(data, "train", TINY)
    b = split.batch(np.arange(len(split)))
    b.validate(TINY)
    for i, info in enumerate(split.info):  # (the generator also audits each with its true history)
        rep = audit(b.fut[i].numpy(), TINY.dt_s, info["agent_class"])
        assert bool(rep.strictly_feasible)
    road = b.bev[:, 0]
    assert 0.0 < float((road > 0).float().mean()) < 0.6  # partial returns, not a filled map
    assert set(np.unique(b.bev[:, 3].numpy())) <= {0.0, 1.0}
    assert len({i["scenario"] for i in split.info}) >= 2


def test_generator_scenes_vary_with_the_road_kind():
    kinds = set()
    for k in range(6):
        _, _, info = generate_scene(np.random.SeedSequence([9, k]), TINY, 2)
        kinds |= {i["scenario"].split("/")[0] for i in info}
    assert len(kinds) >= 2


def test_loading_errors_name_the_file(tmp_path, data):
    with pytest.raises(DatasetError, match="missing split 'test'"):
        load_split(data, "test", TINY)
    with pytest.raises(DatasetError, match="made for max_agents=8"):
        load_split(data, "train", dataclasses.replace(TINY, max_agents=16))
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(data / "val", bad / "val")
    raw = bytearray((bad / "val" / "fut.npy").read_bytes())
    raw[-3] ^= 0xFF
    (bad / "val" / "fut.npy").write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"fut.npy: corrupt"):
        load_split(bad, "val", TINY)
    with pytest.raises(DatasetError, match="n_samples"):
        generate_split(tmp_path, "train", 0, TINY)
    import json

    empty = tmp_path / "empty" / "val"
    shutil.copytree(data / "val", empty)
    manifest = json.loads((empty / "manifest.json").read_text())
    (empty / "manifest.json").write_text(json.dumps({**manifest, "n_samples": 0}))
    with pytest.raises(DatasetError, match="the split is empty"):
        load_split(tmp_path / "empty", "val", TINY)
    (empty / "manifest.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_split(tmp_path / "empty", "val", TINY)


def _state(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_resume_gives_the_same_weights_and_cut_checkpoints_are_refused(tmp_path, data):
    tr, va = load_split(data, "train", TINY), load_split(data, "val", TINY)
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
    preds = read_predictions(csv_path, dt_s=TINY.dt_s)
    assert preds.trajectories_m.shape == (len(va) * TINY.n_modes, TINY.future_steps, 2)
    assert np.isfinite(preds.probability).all()


def test_cli_errors_are_clear(tmp_path, data, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('preset = "cpu"\nhidden_dim = "big"\n')
    assert cli_main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--config", str(cfg)]) == 2
    assert "hidden_dim: expected an integer" in capsys.readouterr().err
    assert cli_main(["eval", "--model", str(tmp_path / "nothing"), "--data", str(data)]) == 2
    assert "config.json: missing" in capsys.readouterr().err
