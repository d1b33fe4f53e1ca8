"""PGID stage 3: the iterative physics-guided decoder layer and its GMM head; the
``bounded_rollout`` output head's integrator."""

from __future__ import annotations

import torch
from torch import nn

from kinprior.core.limits import AGENT_CLASSES
from kinprior.dynamics.rollout import bounded_rollout, rollout_bounds, track_rollout
from kinprior.kinematics import state_prefix
from siptraj.config import SIPTrajConfig
from siptraj.model.layers import MLP, AttentionBlock, DeformableBEVAttention, FeedForward, SinusoidalPositionEncoder
from siptraj.model.layers.basis import spline_projection

#: log-scales of the GMM are clamped to this range (metres: 1.8 cm .. 148 m).
LOG_SCALE_RANGE = (-4.0, 5.0)


class ControlIntegrator:
    """The ``bounded_rollout`` head's map from mode controls to positions, for one batch.

    Each target starts from its smoothed current state, the state the model was given: position
    ``p`` (the target frame's origin), velocity ``v = agent_vel[:, 0]`` and acceleration ``a =
    agent_hist[:, 0, -1, 4:6]``, as the three points whose audit differences are that velocity and
    acceleration (:func:`kinprior.kinematics.state_prefix`; the prefix of the "after the state"
    verdict, :func:`siptraj.evaluation.evaluate.state_prefix_of`). Controls are integrated by
    :func:`kinprior.bounded_rollout` under the target class's limits, so every mode passes the
    strict audit on its own and after that prefix (when the state itself is inside the class's
    limits and the rollout's invariant).

    Shapes: controls (B, K, T_f, 2) -> positions (B, K, T_f, 2), target frame.
    """

    def __init__(self, batch, config: SIPTrajConfig) -> None:
        dt = config.dt_s
        p, v = batch.agent_pos[:, 0], batch.agent_vel[:, 0]
        a = batch.agent_hist[:, 0, -1, 4:6]
        self.history = state_prefix(p, v, a, dt)
        self.heading = batch.agent_heading[:, 0]
        self.dt_s = dt
        self.classes = batch.target_class

    def _state(self, like: torch.Tensor) -> dict:
        return {
            "history_m": self.history[:, None].to(like.dtype),
            "heading_rad": self.heading[:, None].to(like.dtype),
        }

    def __call__(self, controls: torch.Tensor) -> torch.Tensor:
        """(B, K, T_f, 2) controls -> (B, K, T_f, 2) positions, one rollout call for the batch."""
        return bounded_rollout(controls, self._state(controls), self.dt_s, self.classes)

    def track(self, targets_m: torch.Tensor) -> torch.Tensor:
        """(B, K, T_f, 2) target positions -> (B, K, T_f, 2) the feasible trajectories that
        follow them (:func:`kinprior.track_rollout` from the same state)."""
        return track_rollout(targets_m, self._state(targets_m), self.dt_s, self.classes)


def control_scales(config: SIPTrajConfig) -> torch.Tensor:
    """(n_classes, 2) the rollout's longitudinal and lateral acceleration bounds per kinprior
    class (m/s^2): the scale that turns a desired acceleration into a control."""
    rows = []
    for c in AGENT_CLASSES:
        b = rollout_bounds(c, config.dt_s)
        rows.append([min(b.longitudinal_mps2, b.jerk_step_mps2), min(b.lateral_mps2, b.jerk_step_mps2)])
    return torch.tensor(rows, dtype=torch.float32)


class GMMHead(nn.Module):
    """Content -> per-step bivariate Gaussians as a residual on the detached trajectory, and logits.

    Shapes: content (B, K, D), Y_p (B, K, T_f, 2) -> gmm (B, K, T_f, 5) ``[mu_x, mu_y, log_sx,
    log_sy, rho]`` with ``mu = stopgrad(Y_p) + delta``, logits (B, K). With ``trajectory_basis`` > 0
    the per-step outputs are projected onto that many cubic B-splines (smooth residuals).

    ``bounded_rollout`` head: the first two outputs are a residual on the detached controls of
    ``Y_p`` instead, ``U = stopgrad(U_p) + delta_u``, and ``mu = integrate(U)``; returns the
    controls too (``controls_p`` and ``integrate`` given).
    """

    def __init__(self, config: SIPTrajConfig) -> None:
        super().__init__()
        D, self.T = config.hidden_dim, config.future_steps
        self.reg = MLP(D, D, self.T * 5)
        self.register_buffer("smooth", spline_projection(self.T, config.trajectory_basis or self.T), persistent=False)
        # no bias on the logit: softmax is shift invariant, a shared bias would get no gradient
        self.cls = nn.Sequential(nn.Linear(D, D), nn.LayerNorm(D), nn.ReLU(), nn.Linear(D, 1, bias=False))

    def forward(
        self,
        content: torch.Tensor,
        Y_p: torch.Tensor,
        controls_p: torch.Tensor | None = None,
        integrate: ControlIntegrator | None = None,
    ):
        """Gaussians and logits (and the controls with ``integrate``); shapes in the class docstring."""
        B, K, _ = content.shape
        out = torch.einsum("ts,bksc->bktc", self.smooth, self.reg(content).view(B, K, self.T, 5))
        log_s = out[..., 2:4].clamp(*LOG_SCALE_RANGE)
        rho = 0.95 * torch.tanh(out[..., 4:5])
        if integrate is not None:
            controls = controls_p.detach() + out[..., :2]
            mu = integrate(controls)
            return torch.cat([mu, log_s, rho], -1), self.cls(content)[..., 0], controls
        mu = Y_p.detach() + out[..., :2]
        return torch.cat([mu, log_s, rho], -1), self.cls(content)[..., 0]


class DecoderLayer(nn.Module):
    """One iteration: positional query from I and the endpoint of Y^j_p; mode self-attention;
    physics cross-attention (each mode to its own PCAR tokens); cross-attention to C (padded
    agents masked); deformable BEV attention at the endpoint; FFN; GMM head.

    Shapes: content (B, K, D), intention_pos (B, K, D), Y_p (B, K, T_f, 2), tokens
    (B, K, T_f, pcar_dim), C (B, N, D), agent_valid (B, N), agent_pos (B, N, 2), bev_value or
    None -> content (B, K, D), gmm (B, K, T_f, 5), logits (B, K) (and the controls (B, K, T_f, 2)
    with the ``bounded_rollout`` head: ``controls_p`` and ``integrate`` given).
    """

    def __init__(self, config: SIPTrajConfig, value_channels: int) -> None:
        super().__init__()
        D, h = config.hidden_dim, config.n_heads
        self.end_pe = SinusoidalPositionEncoder(2, D)
        self.pos = MLP(2 * D, D, D)
        self.self_attn = AttentionBlock(D, h, config.dropout)
        self.tok_proj = nn.Linear(config.pcar_dim, D)
        self.phys_attn = AttentionBlock(D, h, config.dropout)
        self.agent_pe = SinusoidalPositionEncoder(2, D)
        self.scene_attn = AttentionBlock(D, h, config.dropout)
        if config.use_bev:  # the BEV parts exist only where they are used
            self.deform = DeformableBEVAttention(D, h, config.deform_points, config.deform_offset_m, value_channels)
            self.norm = nn.LayerNorm(D)
        self.ffn = FeedForward(D)
        self.head = GMMHead(config)

    def forward(
        self,
        content: torch.Tensor,
        intention_pos: torch.Tensor,
        Y_p: torch.Tensor,
        tokens: torch.Tensor,
        C: torch.Tensor,
        agent_valid: torch.Tensor,
        agent_pos: torch.Tensor,
        bev_value: torch.Tensor | None,
        bev_from_target: torch.Tensor,
        controls_p: torch.Tensor | None = None,
        integrate: ControlIntegrator | None = None,
    ):
        """One decoder iteration; shapes in the class docstring."""
        end = Y_p[:, :, -1].detach()
        pos = self.pos(torch.cat([intention_pos, self.end_pe(end)], -1))
        x = self.self_attn(content, content, pos_q=pos, pos_k=pos)
        x = self.phys_attn(x, self.tok_proj(tokens), pos_q=pos)
        x = self.scene_attn(x, C, valid=agent_valid, pos_q=pos, pos_k=self.agent_pe(agent_pos))
        if bev_value is not None:
            x = self.norm(x + self.deform(x + pos, end, bev_value, bev_from_target))
        x = self.ffn(x)
        if integrate is not None:
            gmm, logits, controls = self.head(x, Y_p, controls_p, integrate)
            return x, gmm, logits, controls
        gmm, logits = self.head(x, Y_p)
        return x, gmm, logits
