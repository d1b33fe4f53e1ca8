"""SIPTraj's ``output_head="bounded_rollout"``: feasible modes, training, every ablation switch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import siptraj
from kinprior.feasibility.audit import is_feasible
from siptraj.config import ConfigError
from siptraj.losses import siptraj_loss

CPU = dataclasses.replace(siptraj.SIPTrajConfig.preset("cpu"), output_head="positions")
BOUNDED = dataclasses.replace(CPU, output_head="bounded_rollout")


def _feasible_rates(out, batch, cfg):
    hist = batch.agent_hist[:, 0, -3:, :2].numpy()
    traj = out.trajectories.detach().double().numpy()
    alone = [is_feasible(traj[i], cfg.dt_s, batch.target_class[i], dtype=np.float64) for i in range(len(traj))]
    after = [
        is_feasible(traj[i], cfg.dt_s, batch.target_class[i], history_m=hist[i], dtype=np.float64)
        for i in range(len(traj))
    ]
    return float(np.mean(alone)), float(np.mean(after))


def test_config_field():
    assert siptraj.SIPTrajConfig.preset("paper").output_head == "positions"
    with pytest.raises(ConfigError, match="output_head"):
        dataclasses.replace(CPU, output_head="controls")


@pytest.mark.parametrize(
    "variant",
    [
        {},
        {"physics_losses": False},
        {"physics_query": False},
        {"use_bev": False},
        {"s2a_rel": False, "gsf": False, "a2s": False},
        {"dense_future": False},
        {"trajectory_basis": 0},
    ],
)
def test_every_switch_works_and_every_mode_is_feasible(variant):
    cfg = dataclasses.replace(BOUNDED, **variant)
    batch = siptraj.example_batch(cfg, batch_size=4, seed=5)
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg)
    out = model(batch)
    assert out.trajectories.shape == (4, cfg.n_modes, cfg.future_steps, 2)
    assert len(out.controls) == cfg.decoder_layers
    loss = siptraj_loss(out, batch, cfg)
    assert ("accel" in loss.terms) == cfg.physics_losses
    loss.total.backward()
    bad = [
        n
        for n, p in model.named_parameters()
        if p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().sum() == 0
    ]
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    if not cfg.physics_query:  # the descriptor's embeddings are unused by design (B1)
        bad = [n for n in bad if "phys_embed" not in n and ".pq." not in n]
    # a deformable BEV sample can land outside the grid (zero padding: an exactly zero gradient)
    assert [n for n in bad if ".deform." not in n] == []
    # every mode, of every layer and PCAR refinement, passes the strict audit alone and after the history
    assert _feasible_rates(out, batch, cfg) == (1.0, 1.0)
    for y in out.refined + [g[..., :2] for g in out.gmm]:
        out2 = dataclasses.replace(out, trajectories=y)
        assert _feasible_rates(out2, batch, cfg) == (1.0, 1.0)


def test_bounded_head_trains_loss_decreases():
    cfg = BOUNDED
    batch = siptraj.example_batch(cfg, batch_size=4, seed=11)
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        opt.zero_grad()
        loss = siptraj_loss(model(batch), batch, cfg).total
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append(float(loss.detach()))
    assert np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5]), losses


def test_zero_controls_at_the_head_give_the_rollout_of_the_refinement():
    # the GMM mean is the rollout of the refined controls plus the head's residual: with the head's
    # regression zeroed, the last GMM mean is exactly the rollout of PCAR's controls
    cfg = BOUNDED
    batch = siptraj.example_batch(cfg, batch_size=2, seed=3)
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg).eval()
    last = model.decoder[-1].head.reg.net[-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    with torch.no_grad():
        out = model(batch)
    torch.testing.assert_close(out.trajectories, out.refined[-1])
