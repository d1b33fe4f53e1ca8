"""SIPTrajConfig: five frozen sections, the presets as they were, flat TOML / JSON / overrides,
errors that name the field."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

import siptraj
from siptraj.config import (
    FLAT_FIELDS,
    PRESETS,
    SECTIONS,
    AblationConfig,
    ConfigError,
    DataConfig,
    DecoderConfig,
    EncoderConfig,
    LossConfig,
    SIPTrajConfig,
)

#: ``preset(name).to_dict()`` of each preset, recorded from the flat config before it had sections.
RECORDED = json.loads((Path(__file__).resolve().parent / "fixtures" / "presets.json").read_text())


@pytest.mark.parametrize("name", sorted(RECORDED))
def test_presets_give_the_recorded_values_in_the_recorded_order(name):
    flat = SIPTrajConfig.preset(name).to_dict()
    assert json.dumps(flat) == json.dumps(RECORDED[name])  # values, types (1.0 vs 1) and key order
    assert set(PRESETS) == set(RECORDED)


def test_the_sections_partition_the_flat_fields():
    names = [f.name for cls in SECTIONS.values() for f in dataclasses.fields(cls)]
    assert sorted(["name", *names]) == sorted(FLAT_FIELDS) and len(set(names)) == len(names)
    cfg = SIPTrajConfig.preset("av1")
    assert isinstance(cfg.data, DataConfig) and isinstance(cfg.encoder, EncoderConfig)
    assert isinstance(cfg.decoder, DecoderConfig) and isinstance(cfg.losses, LossConfig)
    assert isinstance(cfg.ablations, AblationConfig)
    assert cfg.data.dt_s == 0.1 and cfg.encoder.hidden_dim == 48 and cfg.decoder.n_modes == 6
    assert cfg.losses.w_dense == 0.5 and cfg.ablations.use_bev is False
    assert cfg.encoder.scene_grid == 5 and cfg.data.bev_half_extent_m == (40.0, 30.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.data.dt_s = 0.2  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.data = DataConfig()  # type: ignore[misc]


def test_flat_overrides_reach_every_section_and_leave_the_rest():
    cfg = SIPTrajConfig.preset("cpu")
    v = cfg.replace(use_bev=False, output_head="positions", hidden_dim=32, w_nll=2, dt_s=0.1, name="x")
    assert (v.ablations.use_bev, v.decoder.output_head, v.encoder.hidden_dim) == (False, "positions", 32)
    assert v.losses.w_nll == 2.0 and isinstance(v.losses.w_nll, float) and v.data.dt_s == 0.1 and v.name == "x"
    assert v.replace(use_bev=True, output_head="bounded_rollout", hidden_dim=64, w_nll=1.0, dt_s=0.2, name="cpu") == cfg
    assert cfg.replace() == cfg and cfg.replace(gsf=False).ablations.gsf is False and cfg.ablations.gsf is True
    assert cfg.replace(decoder={"n_modes": 6, "n_anchors": 12}).decoder.n_anchors == 12  # a section's table
    with pytest.raises(ConfigError, match="hiden_dim: unknown config field"):
        cfg.replace(hiden_dim=3)
    with pytest.raises(ConfigError, match="data.hidden_dim: unknown field of the data section"):
        cfg.replace(data={"hidden_dim": 3})


@pytest.mark.parametrize(
    "override, message",
    [
        ({"n_scene_queries": 60}, "n_scene_queries: expected a perfect square"),
        ({"gsf": "yes"}, "gsf: expected true or false"),
        ({"hidden_dim": 64.5}, "hidden_dim: expected an integer"),
        ({"dt_s": 0}, "dt_s: expected > 0"),
        ({"history_steps": 2}, "history_steps: expected >= 3"),
        ({"output_head": "controls"}, "output_head: expected 'positions' or 'bounded_rollout'"),
        ({"feasible_output": "repair"}, "feasible_output: expected 'none', 'project' or 'track'"),
        ({"w_dense": -1.0}, "w_dense: expected >= 0"),
        ({"physics_history_steps": 12}, r"physics_history_steps: expected <= history_steps \(11\)"),
        ({"pcar_dim": 30}, "pcar_dim: 30 is not divisible by n_heads 4"),
        ({"n_anchors": 4}, r"n_anchors: expected >= n_modes \(10\)"),
        ({"dropout": 1.0}, "dropout: expected in"),
        ({"name": 3}, "name: expected a string"),
    ],
)
def test_errors_name_the_field(override, message):
    with pytest.raises(ConfigError, match=message):
        SIPTrajConfig().replace(**override)


def test_config_presets_overrides_and_errors(tmp_path):
    cfg = siptraj.SIPTrajConfig.preset("cpu")
    assert siptraj.SIPTrajConfig.preset("paper").encoder.hidden_dim == 256
    with pytest.raises(siptraj.ConfigError, match="preset: unknown preset"):
        siptraj.SIPTrajConfig.preset("huge")
    with pytest.raises(siptraj.ConfigError, match="data: expected a DataConfig"):
        siptraj.SIPTrajConfig(data={"dt_s": 0.1})
    p = tmp_path / "c.toml"
    p.write_text('preset = "cpu"\n[model]\nhidden_dim = 32\ngsf = false\n')
    loaded = siptraj.SIPTrajConfig.from_toml(p)
    assert loaded.encoder.hidden_dim == 32 and loaded.ablations.gsf is False
    assert loaded.decoder.n_modes == cfg.decoder.n_modes
    p.write_text('preset = "cpu"\nhiden_dim = 32\n')
    with pytest.raises(siptraj.ConfigError, match="hiden_dim: unknown config field"):
        siptraj.SIPTrajConfig.from_toml(p)
    p.write_text('preset = "cpu"\nn_heads = [1]\n')
    with pytest.raises(siptraj.ConfigError, match=r"c.toml: n_heads: expected an integer"):
        siptraj.SIPTrajConfig.from_toml(p)


def test_flat_toml_as_the_campaign_writes_it(tmp_path):
    p = tmp_path / "variant.toml"
    p.write_text('preset = "av1"\nuse_bev = true\noutput_head = "bounded_rollout"\nfeasible_output = "none"\n')
    cfg = SIPTrajConfig.from_toml(p)
    assert cfg == SIPTrajConfig.preset("av1").replace(
        use_bev=True, output_head="bounded_rollout", feasible_output="none"
    )
    p.write_text('preset = "av1"\n[ablations]\nuse_bev = true\n')  # a section's table works too
    assert SIPTrajConfig.from_toml(p).ablations.use_bev is True


def test_a_flat_config_json_loads_also_one_written_before_a_field_existed(tmp_path):
    for name, flat in RECORDED.items():
        assert SIPTrajConfig.from_dict(flat, base=SIPTrajConfig()) == SIPTrajConfig.preset(name)
        assert SIPTrajConfig.from_dict(json.loads(json.dumps(flat)), base=SIPTrajConfig()).to_dict() == flat
    older = {k: v for k, v in RECORDED["av1"].items() if k not in ("feasible_output", "w_feasibility_all")}
    cfg = SIPTrajConfig.from_dict(older, base=SIPTrajConfig())
    assert cfg.decoder.feasible_output == "none" and cfg.losses.w_feasibility_all == 1.0
    assert cfg.encoder.hidden_dim == 48


def test_a_model_folder_written_with_a_flat_config_json_loads(tmp_path):
    import torch

    from siptraj.model.folder import load_inference, save_inference

    cfg = SIPTrajConfig.preset("av1").replace(hidden_dim=16, pcar_dim=16, n_scene_queries=4, n_anchors=8)
    torch.manual_seed(0)
    save_inference(siptraj.SIPTraj(cfg), tmp_path / "m")
    saved = json.loads((tmp_path / "m" / "config.json").read_text())
    assert list(saved) == list(FLAT_FIELDS) and saved["hidden_dim"] == 16  # flat on disk
    assert load_inference(tmp_path / "m").config == cfg
