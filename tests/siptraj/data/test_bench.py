"""The synthetic benchmark: reproducible generation, audited ground truth, a sensor-like BEV, and the
cache's loading errors."""

from __future__ import annotations

import numpy as np
import pytest

from kinprior.feasibility.audit import audit
from siptraj.data.bench.generate import generate_split
from siptraj.data.bench.scene import generate_scene
from siptraj.data.dataset import DatasetError, load_split
from tests.siptraj.helpers import TINY


def test_generation_is_reproducible_bit_for_bit(tmp_path, tiny_bench):
    data = tiny_bench
    generate_split(tmp_path, "train", 48, TINY.data, seed=3, workers=2, progress=False)
    for f in sorted((data / "train").iterdir()):
        assert (tmp_path / "train" / f.name).read_bytes() == f.read_bytes(), f.name
    generate_split(tmp_path / "other", "train", 48, TINY.data, seed=4, workers=1, progress=False)
    assert (tmp_path / "other" / "train" / "fut.npy").read_bytes() != (data / "train" / "fut.npy").read_bytes()

def test_every_ground_truth_passes_the_audit_and_the_bev_is_sensor_like(tiny_bench):
    data = tiny_bench
    split = load_split(data, "train", TINY.data)
    b = split.batch(np.arange(len(split)))
    b.validate(TINY.data)
    for i, info in enumerate(split.info):  # (the generator also audits each with its true history)
        rep = audit(b.fut[i].numpy(), TINY.data.dt_s, info["agent_class"])
        assert bool(rep.strictly_feasible)
    road = b.bev[:, 0]
    assert 0.0 < float((road > 0).float().mean()) < 0.6  # partial returns, not a filled map
    assert set(np.unique(b.bev[:, 3].numpy())) <= {0.0, 1.0}
    assert len({i["scenario"] for i in split.info}) >= 2

def test_generator_scenes_vary_with_the_road_kind():
    kinds = set()
    for k in range(6):
        _, _, info = generate_scene(np.random.SeedSequence([9, k]), TINY.data, 2)
        kinds |= {i["scenario"].split("/")[0] for i in info}
    assert len(kinds) >= 2

def test_loading_errors_name_the_file(tmp_path, tiny_bench):
    data = tiny_bench
    with pytest.raises(DatasetError, match="missing split 'test'"):
        load_split(data, "test", TINY.data)
    with pytest.raises(DatasetError, match="made for max_agents=8"):
        load_split(data, "train", TINY.replace(max_agents=16).data)
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(data / "val", bad / "val")
    raw = bytearray((bad / "val" / "fut.npy").read_bytes())
    raw[-3] ^= 0xFF
    (bad / "val" / "fut.npy").write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"fut.npy: corrupt"):
        load_split(bad, "val", TINY.data)
    with pytest.raises(DatasetError, match="n_samples"):
        generate_split(tmp_path, "train", 0, TINY.data)
    import json

    empty = tmp_path / "empty" / "val"
    shutil.copytree(data / "val", empty)
    manifest = json.loads((empty / "manifest.json").read_text())
    (empty / "manifest.json").write_text(json.dumps({**manifest, "n_samples": 0}))
    with pytest.raises(DatasetError, match="the split is empty"):
        load_split(tmp_path / "empty", "val", TINY.data)
    (empty / "manifest.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_split(tmp_path / "empty", "val", TINY.data)
