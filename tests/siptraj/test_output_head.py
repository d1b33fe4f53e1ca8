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


def test_feasible_output_track_gives_strictly_feasible_modes_in_eval_mode_only():
    from kinprior.feasibility.audit import audit
    from siptraj.evaluation.evaluate import state_prefix_of

    cfg = dataclasses.replace(siptraj.SIPTrajConfig.preset("av1"), feasible_output="track")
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

    pre = state_prefix_of(_Split, np.arange(4), cfg.dt_s)
    for b, cls in enumerate(batch.target_class):
        assert audit(traj[b], cfg.dt_s, cls).strictly_feasible.all()
        assert audit(traj[b], cfg.dt_s, cls, history_m=pre[b]).strictly_feasible.all()
    # an untrained network's modes are not feasible after the state: the tracker changed them
    raw_ok = [
        audit(raw[b], cfg.dt_s, c, history_m=pre[b]).strictly_feasible.all() for b, c in enumerate(batch.target_class)
    ]
    assert not all(raw_ok)
    with pytest.raises(ConfigError, match="feasible_output"):
        dataclasses.replace(cfg, feasible_output="repair")


class _StateSplit:
    """The arrays feasible_after_state reads: straight drives at 10 m/s along +x, no acceleration."""

    def __init__(self, n):
        hist = np.zeros((n, 1, 20, 18), np.float32)
        self.arrays = {
            "agent_pos": np.zeros((n, 1, 2), np.float32),
            "agent_vel": np.tile(np.array([[[10.0, 0.0]]], np.float32), (n, 1, 1)),
            "agent_hist": hist,
            "agent_heading": np.zeros((n, 1), np.float32),
        }
        self.info = [{"agent_class": "vehicle"} for _ in range(n)]


def _modes(n, K=3, T=30):
    t = np.arange(1, T + 1) * 0.1
    pred = np.zeros((n, K, T, 2))
    pred[..., 0] = 10.0 * t
    pred[:, 1, 12, 1] += 0.3  # a 30 cm kink: infeasible (jerk) after the state
    pred[:, 2, :, 0] += 0.4  # a jump at the junction: 4 m/s more than the state's velocity
    return pred


def test_feasible_after_state_projects_what_fails_and_keeps_the_rest():
    from kinprior.feasibility.audit import audit
    from siptraj.evaluation.evaluate import feasible_after_state, state_prefix_of

    sp = _StateSplit(4)
    pred = _modes(4)
    out, info = feasible_after_state(pred, sp, np.arange(4), 0.1, workers=1)
    pre = state_prefix_of(sp, np.arange(4), 0.1)
    for b in range(4):
        assert audit(out[b], 0.1, "vehicle", history_m=pre[b]).strictly_feasible.all()
    np.testing.assert_array_equal(out[:, 0], pred[:, 0])  # the feasible mode is untouched
    assert info["modes"] == 12 and info["feasible_input"] == 4 and info["projected"] == 8 and info["tracked"] == 0
    # the nearest feasible trajectory: the kink is flattened locally, not the whole mode moved
    dev = np.linalg.norm(out[:, 1] - pred[:, 1], axis=-1)
    assert dev.max() < 0.3 and dev[:, :5].max() < 0.05


def test_feasible_after_state_tracks_what_the_solver_does_not_solve(monkeypatch):
    import kinprior.projection.project as projection
    from kinprior.feasibility.audit import audit
    from siptraj.evaluation.evaluate import feasible_after_state, state_prefix_of

    real = projection.project

    def failing(*args, **kwargs):  # a solver that returns its input and reports no success
        r = real(*args, **kwargs)
        r.success[:] = False
        return r

    monkeypatch.setattr(projection, "project", failing)
    sp = _StateSplit(2)
    pred = _modes(2)
    out, info = feasible_after_state(pred, sp, np.arange(2), 0.1, workers=1)
    assert info["projected"] == 0 and info["tracked"] == 4 and info["still_infeasible"] == 0
    pre = state_prefix_of(sp, np.arange(2), 0.1)
    for b in range(2):
        assert audit(out[b], 0.1, "vehicle", history_m=pre[b]).strictly_feasible.all()
