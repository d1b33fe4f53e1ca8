"""SIPTraj's ``output_head="bounded_rollout"``: feasible modes, training, every ablation switch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import siptraj
from kinprior.feasibility.audit import is_feasible
from siptraj.config import ConfigError
from siptraj.training.losses import siptraj_loss

CPU = siptraj.SIPTrajConfig.preset("cpu").replace(output_head="positions")
BOUNDED = CPU.replace(output_head="bounded_rollout")


def _feasible_rates(out, batch, cfg):
    hist = batch.agent_hist[:, 0, -3:, :2].numpy()
    traj = out.trajectories.detach().double().numpy()
    alone = [is_feasible(traj[i], cfg.data.dt_s, batch.target_class[i], dtype=np.float64) for i in range(len(traj))]
    after = [
        is_feasible(traj[i], cfg.data.dt_s, batch.target_class[i], history_m=hist[i], dtype=np.float64)
        for i in range(len(traj))
    ]
    return float(np.mean(alone)), float(np.mean(after))


def test_config_field():
    assert siptraj.SIPTrajConfig.preset("paper").decoder.output_head == "positions"
    with pytest.raises(ConfigError, match="output_head"):
        CPU.replace(output_head="controls")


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
    cfg = BOUNDED.replace(**variant)
    batch = siptraj.example_batch(cfg, batch_size=4, seed=5)
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg)
    out = model(batch)
    assert out.trajectories.shape == (4, cfg.decoder.n_modes, cfg.data.future_steps, 2)
    assert len(out.controls) == cfg.decoder.decoder_layers
    loss = siptraj_loss(out, batch, cfg)
    assert ("accel" in loss.terms) == cfg.ablations.physics_losses
    loss.total.backward()
    bad = [
        n
        for n, p in model.named_parameters()
        if p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().sum() == 0
    ]
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    if not cfg.ablations.physics_query:  # the descriptor's embeddings are unused by design (B1)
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


def test_feasible_output_track_gives_strictly_feasible_modes_in_eval_mode_only():
    from kinprior.feasibility.audit import audit
    from siptraj.evaluation.evaluate import state_prefix_of

    cfg = siptraj.SIPTrajConfig.preset("av1").replace(feasible_output="track")
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg)
    batch = siptraj.example_batch(cfg, batch_size=4, seed=2)
    model.train()
    out = model(batch)
    torch.testing.assert_close(out.trajectories, out.gmm[-1][..., :2])  # training sees the raw means
    model.eval()
    with torch.no_grad():
        out = model(batch)
    raw = out.gmm[-1][..., :2].double().numpy()
    traj = out.trajectories.double().numpy()

    class _Split:  # the arrays state_prefix_of reads, from the batch
        arrays = {
            "agent_pos": batch.agent_pos.numpy(),
            "agent_vel": batch.agent_vel.numpy(),
            "agent_hist": batch.agent_hist.numpy(),
        }

    pre = state_prefix_of(_Split, np.arange(4), cfg.data.dt_s)
    for b, cls in enumerate(batch.target_class):
        assert audit(traj[b], cfg.data.dt_s, cls).strictly_feasible.all()
        assert audit(traj[b], cfg.data.dt_s, cls, history_m=pre[b]).strictly_feasible.all()
    # an untrained network's modes are not feasible after the state: the tracker changed them
    raw_ok = [
        audit(raw[b], cfg.data.dt_s, c, history_m=pre[b]).strictly_feasible.all()
        for b, c in enumerate(batch.target_class)
    ]
    assert not all(raw_ok)
    with pytest.raises(ConfigError, match="feasible_output"):
        cfg.replace(feasible_output="repair")


@pytest.mark.parametrize("head", ["positions", "bounded_rollout"])
def test_both_heads_return_the_same_structure(head):
    """One output type: every field filled for both heads, ``controls`` per layer the parameters
    whose map by the head are that layer's GMM means (the identity for positions)."""
    from siptraj.model.modules.heads import output_head

    cfg = CPU.replace(output_head=head)
    batch = siptraj.example_batch(cfg, batch_size=2, seed=4)
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg).eval()
    with torch.no_grad():
        out = model(batch)
    L, K, T = cfg.decoder.decoder_layers, cfg.decoder.n_modes, cfg.data.future_steps
    for name in ("gmm", "logits", "refined", "controls"):
        assert len(getattr(out, name)) == L, name
    for name in ("intention", "anchor_weights", "initial", "dense_future", "scene_memory", "context"):
        assert getattr(out, name) is not None, name
    mapped = output_head(batch, head, cfg.data.dt_s)
    for g, u in zip(out.gmm, out.controls):
        assert u.shape == (2, K, T, 2)
        torch.testing.assert_close(mapped(u), g[..., :2])
    if head == "positions":
        assert all(torch.equal(u, g[..., :2]) for g, u in zip(out.gmm, out.controls))
    torch.testing.assert_close(out.trajectories, out.gmm[-1][..., :2])
