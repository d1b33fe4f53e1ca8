"""SIPTraj: hierarchical agent-scene encoder (HASE) + physics-guided iterative decoder (PGID)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from siptraj.config import SIPTrajConfig
from siptraj.data.batch import Batch
from siptraj.model.modules.a2s import AgentToScene
from siptraj.model.modules.bev import BEVAdapter
from siptraj.model.modules.decoder import ControlIntegrator, DecoderLayer
from siptraj.model.modules.gsf import DenseFuture, GlobalSceneFusion
from siptraj.model.modules.mode_init import ModeInitialisation
from siptraj.model.modules.pcar import PCAR
from siptraj.model.modules.pre_encoder import PreEncoder
from siptraj.model.modules.s2a import SceneToAgent

__all__ = ["SIPTraj", "SIPTrajOutput"]


@dataclass
class SIPTrajOutput:
    """What the model returns.

    Attributes:
        trajectories: (B, K, T_f, 2) the last layer's GMM means, target frame (m).
        probabilities: (B, K) softmax of the last layer's logits.
        gmm: per decoder layer (B, K, T_f, 5) ``[mu_x, mu_y, log_sx, log_sy, rho]``.
        logits: per decoder layer (B, K).
        refined: per decoder layer the PCAR output Y^j_p (B, K, T_f, 2).
        controls: per decoder layer the GMM means' controls (B, K, T_f, 2) with the
            ``bounded_rollout`` head (empty with ``positions``).
        intention: (B, K, 2) dynamic intention points; anchor_weights (B, K, P).
        initial: (B, K, T_f, 2) Y^0.
        dense_future: (B, N, T_f, 4) or None.
        scene_memory: (B, M, D) Z; context: (B, N, D) C (for inspection and tests).
    """

    trajectories: torch.Tensor
    probabilities: torch.Tensor
    gmm: list[torch.Tensor] = field(default_factory=list)
    logits: list[torch.Tensor] = field(default_factory=list)
    refined: list[torch.Tensor] = field(default_factory=list)
    controls: list[torch.Tensor] = field(default_factory=list)
    intention: torch.Tensor | None = None
    anchor_weights: torch.Tensor | None = None
    initial: torch.Tensor | None = None
    dense_future: torch.Tensor | None = None
    scene_memory: torch.Tensor | None = None
    context: torch.Tensor | None = None


class SIPTraj(nn.Module):
    """The network. ``SIPTraj(config)(batch) -> SIPTrajOutput``.

    Flow (shapes for B scenes, N agents, M scene tokens, K modes)::

        agent_hist --PreEncoder--> H, F (B, N, D)
        H, BEV   --A2S + SceneUpdate--> Z (B, M, D) at P^s (B, M, 2)
        F, Z     --S2A + relations--> F~ --GSF--> C --dense future--> C (B, N, D)
        phys, G, C, BEV --mode init--> I (B, K, 2), Y^0, C^0
        for j in decoder layers: Y^j --PCAR--> Y^j_p, T~^j; C^j --layer--> C^{j+1}, GMM^{j+1}, logits

    With ``feasible_output="track"`` (positions head, eval mode) ``trajectories`` are the last
    layer's means tracked by :func:`kinprior.track_rollout` from the target's smoothed state, so
    they pass the strict audit alone and after that state; training is unchanged.

    With ``output_head="bounded_rollout"`` every trajectory (Y^0, each Y^j_p and each GMM mean)
    is the integration of controls by :func:`kinprior.bounded_rollout` from the target's smoothed
    state (:class:`siptraj.model.modules.decoder.ControlIntegrator`); PCAR and the GMM head refine
    controls instead of positions.
    """

    def __init__(self, config: SIPTrajConfig) -> None:
        super().__init__()
        self.config = config
        self.bev_adapter = BEVAdapter(config) if config.use_bev else None
        cv = self.bev_adapter.out_channels if config.use_bev else 0
        self.pre_encoder = PreEncoder(config)
        self.a2s = AgentToScene(config, cv)
        self.s2a = SceneToAgent(config)
        self.gsf = GlobalSceneFusion(config)
        self.dense = DenseFuture(config) if config.dense_future else None
        self.mode_init = ModeInitialisation(config, cv)
        self.pcar = nn.ModuleList([PCAR(config) for _ in range(config.decoder_layers)])
        self.decoder = nn.ModuleList([DecoderLayer(config, cv) for _ in range(config.decoder_layers)])

    @property
    def anchors(self) -> torch.Tensor:
        """(P, 2) goal anchors (saved with the weights)."""
        return self.mode_init.anchors

    def set_anchors(self, anchors_m: torch.Tensor) -> None:
        """Replace the goal anchors (see :meth:`ModeInitialisation.set_anchors`)."""
        self.mode_init.set_anchors(anchors_m)

    def forward(self, batch: Batch) -> SIPTrajOutput:
        """Encode the scene and decode the modes (flow in the class docstring)."""
        cfg = self.config
        valid = batch.agent_valid
        bev_value = self.bev_adapter(batch.bev) if cfg.use_bev else None
        H, F = self.pre_encoder(batch.agent_hist, batch.agent_mask, batch.agent_pos)
        Z, ref = self.a2s(
            H, valid, batch.agent_pos, batch.agent_vel, batch.agent_heading, bev_value, batch.bev_from_target
        )
        Ft = self.s2a(F, valid, batch.agent_pos, batch.agent_vel, batch.agent_heading, Z, ref)
        C = self.gsf(Ft, valid, batch.agent_pos, Z, ref)
        dense = None
        if self.dense is not None:
            C, dense = self.dense(C, valid)
        integrate = ControlIntegrator(batch, cfg) if cfg.output_head == "bounded_rollout" else None
        init = self.mode_init(
            batch.phys,
            C,
            valid,
            batch.agent_pos,
            batch.agent_vel[:, 0].norm(dim=-1),
            batch.target_class_index,
            bev_value,
            batch.bev_from_target,
            target_velocity_mps=batch.agent_vel[:, 0],
            integrate=integrate,
        )
        Y, content = init["trajectory"], init["content"]
        U = init.get("controls")
        out = SIPTrajOutput(
            trajectories=Y,
            probabilities=Y.new_zeros(Y.shape[:2]),
            intention=init["intention"],
            anchor_weights=init["anchor_weights"],
            initial=Y,
            dense_future=dense,
            scene_memory=Z,
            context=C,
        )
        for pcar, layer in zip(self.pcar, self.decoder):
            if integrate is not None:
                Y_p, tokens, U_p = pcar(Y, batch.phys, U, integrate)
                content, gmm, logits, U = layer(
                    content,
                    init["intention_pos"],
                    Y_p,
                    tokens,
                    C,
                    valid,
                    batch.agent_pos,
                    bev_value,
                    batch.bev_from_target,
                    U_p,
                    integrate,
                )
                out.controls.append(U)
            else:
                Y_p, tokens = pcar(Y, batch.phys)
                content, gmm, logits = layer(
                    content,
                    init["intention_pos"],
                    Y_p,
                    tokens,
                    C,
                    valid,
                    batch.agent_pos,
                    bev_value,
                    batch.bev_from_target,
                )
            out.refined.append(Y_p)
            out.gmm.append(gmm)
            out.logits.append(logits)
            Y = gmm[..., :2]
        if cfg.feasible_output == "track" and integrate is None and not self.training:
            # eval mode: the modes as the nearest the bounded rollout gets to them from the
            # target's state (kinprior.track_rollout); out.gmm keeps the raw means
            Y = ControlIntegrator(batch, cfg).track(Y)
        out.trajectories = Y
        out.probabilities = torch.softmax(out.logits[-1], dim=-1)
        return out

    def parameter_count(self) -> int:
        """Number of parameters."""
        return sum(p.numel() for p in self.parameters())
