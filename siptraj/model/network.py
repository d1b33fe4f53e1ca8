"""SIPTraj: hierarchical agent-scene encoder (HASE) + physics-guided iterative decoder (PGID)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from siptraj.config import SIPTrajConfig
from siptraj.data.batch import Batch
from siptraj.model.modules.a2s import AgentToScene
from siptraj.model.modules.bev import BEVAdapter
from siptraj.model.modules.decoder import DecoderLayer
from siptraj.model.modules.gsf import DenseFuture, GlobalSceneFusion
from siptraj.model.modules.heads import ModeHead, output_head
from siptraj.model.modules.mode_init import ModeInitialisation
from siptraj.model.modules.pcar import PCAR
from siptraj.model.modules.pre_encoder import PreEncoder
from siptraj.model.modules.s2a import SceneToAgent

__all__ = ["SIPTraj", "SIPTrajOutput"]


@dataclass
class SIPTrajOutput:
    """What the model returns, one structure whatever ``output_head`` (B scenes, K modes, T_f
    future steps, N agents, M scene tokens; positions in the target frame, m).

    Attributes:
        trajectories: (B, K, T_f, 2) the last layer's GMM means; with ``feasible_output="track"``
            in eval mode those means tracked from the target's state (``positions`` head; the
            ``bounded_rollout`` head's means are rollouts already and stay as they are).
        probabilities: (B, K) softmax of the last layer's logits.
        gmm: per decoder layer (B, K, T_f, 5) ``[mu_x, mu_y, log_sx, log_sy, rho]``.
        logits: per decoder layer (B, K).
        refined: per decoder layer the PCAR output Y^j_p (B, K, T_f, 2).
        controls: per decoder layer (B, K, T_f, 2) the parameters of the layer's GMM means, what
            the output head maps to them and the next layer refines
            (:mod:`siptraj.model.modules.heads`): ``bounded_rollout``: the controls (longitudinal,
            lateral acceleration over the class's control scale) whose rollout the means are;
            ``positions``: the means themselves (the head's map is the identity).
        intention: (B, K, 2) dynamic intention points; anchor_weights (B, K, P).
        initial: (B, K, T_f, 2) Y^0.
        dense_future: (B, N, T_f, 4) or None (``dense_future`` off).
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
        phys, G, C, BEV --mode init--> I (B, K, 2), Y^0 = head(U^0), C^0
        for j in decoder layers: U^j --PCAR--> U^j_p, Y^j_p = head(U^j_p), T~^j;
                                 C^j --layer--> C^{j+1}, GMM^{j+1} (means head(U^{j+1})), logits

    The output head (:mod:`siptraj.model.modules.heads`) is the one difference between
    ``output_head="positions"`` (a mode's parameters U are its positions) and
    ``"bounded_rollout"`` (U are controls and every trajectory, Y^0, each Y^j_p and each GMM mean,
    is their integration by :func:`kinprior.bounded_rollout` from the target's smoothed state, so
    PCAR and the GMM head refine controls instead of positions); both run the same steps.

    With ``feasible_output="track"`` (positions head, eval mode) ``trajectories`` are the last
    layer's means tracked by :func:`kinprior.track_rollout` from the target's smoothed state, so
    they pass the strict audit alone and after that state; training is unchanged.
    """

    def __init__(self, config: SIPTrajConfig) -> None:
        super().__init__()
        self.config = config
        enc, abl = config.encoder, config.ablations
        self.bev_adapter = BEVAdapter(enc, config.data) if abl.use_bev else None
        cv = self.bev_adapter.out_channels if abl.use_bev else 0
        self.pre_encoder = PreEncoder(enc, abl)
        self.a2s = AgentToScene(enc, abl, cv)
        self.s2a = SceneToAgent(enc, abl)
        self.gsf = GlobalSceneFusion(enc, abl)
        self.dense = DenseFuture(enc, config.data) if abl.dense_future else None
        self.mode_init = ModeInitialisation(config, cv)
        self.pcar = nn.ModuleList([PCAR(config) for _ in range(config.decoder.decoder_layers)])
        self.decoder = nn.ModuleList([DecoderLayer(config, cv) for _ in range(config.decoder.decoder_layers)])

    @property
    def anchors(self) -> torch.Tensor:
        """(P, 2) goal anchors (saved with the weights)."""
        return self.mode_init.anchors

    def set_anchors(self, anchors_m: torch.Tensor) -> None:
        """Replace the goal anchors (see :meth:`ModeInitialisation.set_anchors`)."""
        self.mode_init.set_anchors(anchors_m)

    def forward(self, batch: Batch) -> SIPTrajOutput:
        """Encode the scene and decode the modes (flow in the class docstring)."""
        bev_value = self.bev_adapter(batch.bev) if self.bev_adapter is not None else None
        Z, C, dense = self.encode(batch, bev_value)
        head = output_head(batch, self.config.decoder.output_head, self.config.data.dt_s)
        out = self.decode(batch, bev_value, Z, C, dense, head)
        if self.config.decoder.feasible_output == "track" and not self.training:
            # eval mode: the modes as the nearest the bounded rollout gets to them from the
            # target's state (kinprior.track_rollout); out.gmm keeps the raw means
            out.trajectories = head.feasible_modes(out.trajectories)
        out.probabilities = torch.softmax(out.logits[-1], dim=-1)
        return out

    def encode(
        self, batch: Batch, bev_value: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """HASE: the scene memory Z (B, M, D), the agents' context C (B, N, D) and their dense
        futures (B, N, T_f, 4) (None with ``dense_future`` off), from the batch and the BEV value map."""
        valid = batch.agent_valid
        H, F = self.pre_encoder(batch.agent_hist, batch.agent_mask, batch.agent_pos)
        Z, ref = self.a2s(
            H, valid, batch.agent_pos, batch.agent_vel, batch.agent_heading, bev_value, batch.bev_from_target
        )
        Ft = self.s2a(F, valid, batch.agent_pos, batch.agent_vel, batch.agent_heading, Z, ref)
        C = self.gsf(Ft, valid, batch.agent_pos, Z, ref)
        dense = None
        if self.dense is not None:
            C, dense = self.dense(C, valid)
        return Z, C, dense

    def decode(
        self,
        batch: Batch,
        bev_value: torch.Tensor | None,
        Z: torch.Tensor,
        C: torch.Tensor,
        dense: torch.Tensor | None,
        head: ModeHead,
    ) -> SIPTrajOutput:
        """PGID: the mode initialisation, then PCAR and a decoder layer per iteration, the output
        head mapping each stage's parameters to positions; ``probabilities`` are left to :meth:`forward`."""
        valid = batch.agent_valid
        init = self.mode_init(
            batch.phys,
            C,
            valid,
            batch.agent_pos,
            batch.agent_vel[:, 0].norm(dim=-1),
            batch.target_class_index,
            bev_value,
            batch.bev_from_target,
            batch.agent_vel[:, 0],
            head,
        )
        Y, U, content = init["trajectory"], init["controls"], init["content"]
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
            Y_p, tokens, U_p = pcar(Y, batch.phys, U, head)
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
                head,
            )
            Y = gmm[..., :2]
            U = head.carry(Y, U)
            out.controls.append(U)
            out.refined.append(Y_p)
            out.gmm.append(gmm)
            out.logits.append(logits)
        out.trajectories = Y
        return out

    def parameter_count(self) -> int:
        """Number of parameters."""
        return sum(p.numel() for p in self.parameters())
