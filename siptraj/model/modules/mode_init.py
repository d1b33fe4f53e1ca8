"""PGID stage 1: physics-conditioned mode queries, dynamic intention points, initial trajectories."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from kinprior.constraints.feasible_set import FEASIBLE_SET
from kinprior.core.limits import AGENT_CLASSES
from siptraj.config import DataConfig, SIPTrajConfig
from siptraj.model.layers import MLP, AttentionBlock, DeformableBEVAttention, FeedForward, SinusoidalPositionEncoder
from siptraj.model.modules.heads import ModeHead, control_scales


def default_anchors(data: DataConfig, n_anchors: int) -> torch.Tensor:
    """(P, 2) anchors before k-means has been fitted: a fan of endpoints ahead of the target
    (distances up to 15 m/s x horizon, headings within +-90 degrees), plus the origin."""
    P = n_anchors
    horizon = data.future_steps * data.dt_s
    n_r = max(int(math.sqrt(P / 2)), 1)
    n_a = max((P - 1) // n_r, 1)
    r = torch.linspace(0.15, 1.0, n_r) * 15.0 * horizon
    a = torch.linspace(-math.pi / 2, math.pi / 2, n_a)
    rr, aa = torch.meshgrid(r, a, indexing="ij")
    pts = torch.stack([rr * aa.cos(), rr * aa.sin()], -1).reshape(-1, 2)
    pts = torch.cat([torch.zeros(1, 2), pts], 0)
    if pts.shape[0] < P:
        pts = torch.cat([pts, pts[: P - pts.shape[0]] * 0.5], 0)
    return pts[:P].contiguous()


class ModeInitialisation(nn.Module):
    """Mode queries, anchor memory, intention points I, initial trajectories Y^0 and content C^0.

    ``Q_m = MLP([S_k; phi_m(m)])``; ``A = MLP([PE(G); G / 50; |G| / 50; m])``;
    ``W = softmax(Q_m A^T / sqrt(D))``; ``I = W G``; ``C^0`` from ``Q_m + PE(I)`` attending to C
    and, by deformable attention, to the BEV at I. With ``physics_query`` off the descriptor ``m``
    is replaced by zeros everywhere (the decoder never sees it).

    The initial modes (:meth:`initial_modes`), by output head: ``positions``: ``Y^0_t = I (t + 1) /
    T_f`` (``linear``) or a bicycle + LQR rollout toward I (``kinematic``, detached), and their
    parameters ``U^0 = Y^0``; ``bounded_rollout``: initial controls ``U^0`` from the constant
    acceleration that reaches I in the horizon from the current velocity, ``a* = 2 (I - v T_f dt)
    / (T_f dt)^2`` (target frame: x longitudinal, y lateral), divided by the class's control
    scales (detached, like the kinematic init), and ``Y^0 = head(U^0)``.

    Shapes: phys (B, 6), C (B, N, D), agent_valid (B, N), agent_pos (B, N, 2), target speed (B,),
    target class index (B,), bev_value or None, bev_from_target (B, 3, 3), target velocity (B, 2)
    -> dict with ``intention`` (B, K, 2), ``anchor_weights`` (B, K, P), ``trajectory`` Y^0
    (B, K, T_f, 2), ``controls`` U^0 (B, K, T_f, 2), ``content`` (B, K, D), ``intention_pos`` (B, K, D).
    """

    def __init__(self, config: SIPTrajConfig, value_channels: int) -> None:
        super().__init__()
        enc = config.encoder
        D, K = enc.hidden_dim, config.decoder.n_modes
        self.config = config
        self.use_phys = config.ablations.physics_query
        anchors = default_anchors(config.data, config.decoder.n_anchors)
        self.register_buffer("anchors", anchors[None].repeat(len(AGENT_CLASSES), 1, 1))
        self.slots = nn.Parameter(torch.randn(K, D) * 0.02)
        self.phys_embed = MLP(6, D, D)
        self.query = MLP(2 * D, D, D)
        self.anchor_pe = SinusoidalPositionEncoder(2, D)
        self.anchor_mlp = MLP(D + 3 + 6, D, D)
        self.intent_pe = SinusoidalPositionEncoder(2, D)
        self.agent_pe = SinusoidalPositionEncoder(2, D)
        self.scene = AttentionBlock(D, enc.n_heads, enc.dropout)
        if config.ablations.use_bev:  # the BEV parts exist only where they are used
            self.deform = DeformableBEVAttention(D, enc.n_heads, enc.deform_points, enc.deform_offset_m, value_channels)
            self.norm = nn.LayerNorm(D)
        self.ffn = FeedForward(D)
        self._trackers: dict = {}
        self.rollout_init = config.decoder.output_head == "bounded_rollout"
        if self.rollout_init:
            self.register_buffer("control_scale", control_scales(config.data.dt_s), persistent=False)

    def set_anchors(self, anchors_m: torch.Tensor) -> None:
        """Replace the goal anchors, (P, 2) for all classes or (n_classes, P, 2) per kinprior class
        (target-frame metres), e.g. from :func:`siptraj.model.anchors.fit_class_anchors`."""
        anchors_m = torch.as_tensor(anchors_m, dtype=self.anchors.dtype)
        if anchors_m.dim() == 2:
            anchors_m = anchors_m[None].repeat(self.anchors.shape[0], 1, 1)
        if tuple(anchors_m.shape) != tuple(self.anchors.shape):
            raise ValueError(f"anchors: expected shape {tuple(self.anchors.shape)}, got {tuple(anchors_m.shape)}")
        self.anchors.copy_(anchors_m.to(self.anchors))

    def forward(
        self,
        phys: torch.Tensor,
        C: torch.Tensor,
        agent_valid: torch.Tensor,
        agent_pos: torch.Tensor,
        target_speed_mps: torch.Tensor,
        target_class_index: torch.Tensor,
        bev_value: torch.Tensor | None,
        bev_from_target: torch.Tensor,
        target_velocity_mps: torch.Tensor,
        head: ModeHead,
    ) -> dict[str, torch.Tensor]:
        """Mode queries, intention points, Y^0, U^0 and C^0; shapes in the class docstring."""
        B = phys.shape[0]
        K, D = self.slots.shape
        m = phys if self.use_phys else torch.zeros_like(phys)
        pm = self.phys_embed(m) if self.use_phys else torch.zeros(B, D, dtype=phys.dtype, device=phys.device)
        Qm = self.query(torch.cat([self.slots[None].expand(B, K, D), pm[:, None].expand(B, K, D)], -1))
        G = self.anchors[target_class_index]  # (B, P, 2)
        P = G.shape[1]
        g_rel = torch.cat([G / 50.0, G.norm(dim=-1, keepdim=True) / 50.0], -1)
        A = self.anchor_mlp(torch.cat([self.anchor_pe(G), g_rel, m[:, None].expand(B, P, 6)], -1))
        W = torch.softmax(torch.einsum("bkd,bpd->bkp", Qm, A) / math.sqrt(D), dim=-1)
        intention = W @ G  # (B, K, 2)
        traj, controls = self.initial_modes(intention, target_speed_mps, target_velocity_mps, target_class_index, head)
        pos = self.intent_pe(intention)
        q = self.scene(Qm, C, valid=agent_valid, pos_q=pos, pos_k=self.agent_pe(agent_pos))
        if bev_value is not None:
            q = self.norm(q + self.deform(q + pos, intention, bev_value, bev_from_target))
        return {
            "intention": intention,
            "anchor_weights": W,
            "trajectory": traj,
            "controls": controls,
            "content": self.ffn(q),
            "intention_pos": pos,
        }

    def initial_modes(
        self,
        intention: torch.Tensor,
        target_speed_mps: torch.Tensor,
        target_velocity_mps: torch.Tensor,
        target_class_index: torch.Tensor,
        head: ModeHead,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, K, 2) intention points -> the initial modes Y^0 and their parameters U^0, both
        (B, K, T_f, 2) (the class docstring's rule for the head)."""
        B, K, _ = intention.shape
        T = self.config.data.future_steps
        if self.rollout_init:
            horizon = T * self.config.data.dt_s
            a_star = 2.0 * (intention.detach() - target_velocity_mps[:, None] * horizon) / horizon**2
            controls = (a_star / self.control_scale[target_class_index][:, None]).clamp(-2.0, 2.0)
            with torch.no_grad():  # detached controls: no gradient to carry
                traj = head(controls[:, :, None, :].expand(B, K, T, 2).contiguous())
            return traj, controls[:, :, None, :].expand(B, K, T, 2)
        if self.config.decoder.trajectory_init == "kinematic":
            names = [AGENT_CLASSES[i] for i in target_class_index.tolist()]
            traj = self.kinematic_init(intention.detach(), target_speed_mps.detach(), names)
        else:
            frac = torch.arange(1, T + 1, dtype=intention.dtype, device=intention.device) / T
            traj = intention[:, :, None, :] * frac[None, None, :, None]
        return traj, traj

    # -------------------------------------------------------------- kinematic prior
    def kinematic_init(self, intention: torch.Tensor, speed_mps: torch.Tensor, target_class: list[str]) -> torch.Tensor:
        """Roll kinprior's bicycle + LQR tracker from the target's current state (origin, heading +x,
        current speed) along a quadratic Bezier to each intention point, with the constant
        acceleration that covers the path in the horizon (clipped to the class limits).
        (B, K, 2), (B,), B class names -> (B, K, T_f, 2) rear-axle positions (no gradient)."""
        from kinprior.core.limits import default_limits
        from kinprior.dynamics.lqr import LQRPathTracker

        T, dt = self.config.data.future_steps, self.config.data.dt_s
        B, K, _ = intention.shape
        goals = intention.cpu().double().numpy()
        v0 = speed_mps.cpu().double().numpy()
        out = np.zeros((B, K, T, 2))
        spacing = 0.5
        for cls in sorted(set(target_class)):
            rows = [i for i, c in enumerate(target_class) if c == cls]
            lim = default_limits(cls)
            if cls not in self._trackers:
                self._trackers[cls] = LQRPathTracker(lim, dt_s=dt)
            tracker = self._trackers[cls]
            paths, vref, s0 = [], [], []
            for i in rows:
                for k in range(K):
                    curve, path = bezier_path(goals[i, k], spacing)
                    paths.append(path)
                    vref.append(speed_reference(curve, path, v0[i], T * dt, spacing, lim))
                    s0.append([0.0, 0.0, 0.0, v0[i]])
            M = min(p.shape[0] for p in paths)
            res = tracker.track(
                np.stack([p[:M] for p in paths]), np.stack([v[:M] for v in vref]), np.array(s0), T, spacing_m=spacing
            )
            xy = res.states[:, 1:, :2].reshape(len(rows), K, T, 2)
            out[rows] = xy
        return torch.from_numpy(out).to(intention)


def bezier_path(goal_m: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The path the kinematic init tracks toward one intention point ``goal_m`` (2,), target frame:
    (the curve (103, 2): a quadratic Bezier from the origin, heading +x, to the goal in 64 points,
    then 39 points straight on past it; the path (n, 2): the curve resampled every ``spacing_m``,
    or a straight line along +x where the goal is within 1 m)."""
    from kinprior.dynamics.lqr import resample_path

    g = goal_m
    L_guess = max(np.linalg.norm(g), 1.0)
    ctrl = np.array([0.5 * L_guess * (1.0 if g[0] >= 0 else 0.2), 0.0])
    s = np.linspace(0, 1, 64)[:, None]
    curve = 2 * (1 - s) * s * ctrl + s**2 * g
    ahead = (g - curve[-2]) / max(np.linalg.norm(g - curve[-2]), 1e-6)
    curve = np.concatenate([curve, g + ahead * np.arange(1, 40)[:, None] * spacing_m * 4], 0)
    if np.linalg.norm(g) > 1.0:
        return curve, resample_path(curve, spacing_m)
    return curve, np.stack([np.arange(0, 200) * spacing_m, np.zeros(200)], -1)


def speed_reference(
    curve: np.ndarray, path: np.ndarray, v0_mps: np.float64, horizon_s: float, spacing_m: float, lim
) -> np.ndarray:
    """(n,) the speed along ``path`` (every ``spacing_m``) under the constant acceleration that
    covers the Bezier part of ``curve`` in ``horizon_s`` from ``v0_mps``, that acceleration and the
    speed clipped to half the class's longitudinal limits and to its speed limit (``lim``, read
    through kinprior's feasible set)."""
    accel = FEASIBLE_SET["longitudinal_acceleration"]
    a_max, a_min = accel.upper_limit(lim), accel.lower_limit(lim)  # a_min: a deceleration, > 0
    v_max = FEASIBLE_SET["speed"].upper_limit(lim)
    length = float(np.linalg.norm(np.diff(curve[:64], axis=0), axis=1).sum())
    a = np.clip(2 * (length - v0_mps * horizon_s) / horizon_s**2, -a_min * 0.5, a_max * 0.5)
    si = np.arange(path.shape[0]) * spacing_m
    return np.sqrt(np.clip(v0_mps**2 + 2 * a * si, 0.0, v_max**2))
