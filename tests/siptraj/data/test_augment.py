"""The mirror augmentation: exact against a sample built from the mirrored scene, an involution,
only the chosen samples changed, the direction-coded BEV channel mirrored, bad input named."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from siptraj.config import SIPTrajConfig
from siptraj.data.augment import mirror_batch
from siptraj.data.batch import collate
from siptraj.data.example import random_scene
from siptraj.data.sample import SceneAgents, target_centric_sample

CFG = SIPTrajConfig.preset("cpu")
Y = np.array([1.0, -1.0])


def _mirror_scene(s: SceneAgents) -> SceneAgents:
    """The scene's mirror image across the world's x axis, built from its raw states."""
    return dataclasses.replace(
        s,
        position_m=s.position_m * Y,
        velocity_mps=s.velocity_mps * Y,
        acceleration_mps2=s.acceleration_mps2 * Y,
        heading_rad=-s.heading_rad,
        future_m=s.future_m * Y,
    )


def _pairs(n: int = 6, seed: int = 3):
    rng = np.random.default_rng(seed)
    plain, mirrored = [], []
    for _ in range(n):
        scene, bev, bev_from_world = random_scene(CFG.data, rng)
        plain.append(target_centric_sample(scene, 0, CFG.data.dt_s, CFG.data.max_agents, bev, bev_from_world))
        m = np.diag([1.0, -1.0, 1.0])
        mirrored.append(
            target_centric_sample(_mirror_scene(scene), 0, CFG.data.dt_s, CFG.data.max_agents, bev, bev_from_world @ m)
        )
    return collate(plain), collate(mirrored)


def _fields(b):
    return {f.name: getattr(b, f.name) for f in dataclasses.fields(b) if getattr(b, f.name) is not None}


def test_mirror_equals_the_sample_of_the_mirrored_scene():
    plain, want = _pairs()
    got = mirror_batch(plain, torch.ones(plain.batch_size, dtype=torch.bool), None)
    for name, w in _fields(want).items():
        g = getattr(got, name)
        if w.dtype == torch.bool:
            assert torch.equal(g, w), name
        else:
            # headings of +-pi wrap; compare them on the circle
            if name == "agent_heading":
                g, w = torch.stack([g.sin(), g.cos()]), torch.stack([w.sin(), w.cos()])
            assert torch.allclose(g, w, atol=2e-5), (name, (g - w).abs().max())
    # the descriptor's signed entries really changed (the test is not vacuous)
    assert (plain.phys[:, 5] != 0).any() and torch.allclose(got.phys[:, 5], -plain.phys[:, 5])


def test_mirror_is_an_involution_and_touches_only_the_chosen_samples():
    plain, _ = _pairs(seed=5)
    which = torch.tensor([True, False, True, False, False, True])
    once = mirror_batch(plain, which, None)
    twice = mirror_batch(once, which, None)
    for name, v in _fields(plain).items():
        assert torch.equal(getattr(twice, name), v), name
        assert torch.equal(getattr(once, name)[~which], v[~which]), name
    assert not torch.equal(once.fut[which], plain.fut[which])
    assert mirror_batch(plain, torch.zeros(6, dtype=torch.bool), None) is plain


def test_sin_coded_bev_channel_is_mirrored_where_a_direction_is():
    plain, _ = _pairs(n=2)
    bev = torch.zeros_like(plain.bev)
    bev[:, 2, 0, 0] = 0.95  # sin = +1
    bev[:, 2, 0, 1] = 0.0  # no direction
    bev[:, 0] = 0.7  # a scalar channel
    b = dataclasses.replace(plain, bev=bev)
    names = ("track_sweep", "flow_cos", "flow_sin", "occupancy_now", "occupancy_0.5s", "occupancy_1.0s")
    got = mirror_batch(b, torch.tensor([True, False]), names)
    assert got.bev[0, 2, 0, 0] == pytest.approx(0.05) and got.bev[0, 2, 0, 1] == 0.0
    assert got.bev[1, 2, 0, 0] == pytest.approx(0.95)
    assert torch.equal(got.bev[:, 0], bev[:, 0]) and torch.equal(b.bev, bev)  # input untouched


def test_bad_which_is_named():
    plain, _ = _pairs(n=2)
    with pytest.raises(ValueError, match="which: expected a \\(2,\\) bool"):
        mirror_batch(plain, torch.ones(3, dtype=torch.bool), None)


def test_train_config_rejects_a_share_outside_0_1():
    from siptraj.training.train import TrainConfig

    with pytest.raises(ValueError, match="mirror_prob"):
        TrainConfig(mirror_prob=1.5)
