"""The output heads: how a mode's parameters become its positions, one object per batch.

Every decoder stage refines a mode's *parameters* U (B, K, T_f, 2) and reads its positions
Y = head(U) (B, K, T_f, 2), target frame; the network runs the same steps whatever the head:

* ``positions`` (:class:`PositionsHead`): U are the positions themselves (m), ``Y = U`` (the
  identity, no operation);
* ``bounded_rollout`` (:class:`ControlIntegrator`): U are controls, the longitudinal and lateral
  accelerations over the class's control scale (:func:`control_scales`), and Y their integration
  by :func:`kinprior.bounded_rollout` from the target's smoothed state.

Both start from the target's smoothed current state, the state the model was given: position
``p`` (the target frame's origin), velocity ``v = agent_vel[:, 0]`` and acceleration ``a =
agent_hist[:, 0, -1, 4:6]``, as the three points whose audit differences are that velocity and
acceleration (:func:`kinprior.kinematics.state_prefix`; the prefix of the "after the state"
verdict, :func:`siptraj.evaluation.evaluate.state_prefix_of`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch

from kinprior.core.limits import AGENT_CLASSES
from kinprior.dynamics.rollout import bounded_rollout, rollout_bounds, track_rollout
from kinprior.kinematics import state_prefix

__all__ = ["ControlIntegrator", "ModeHead", "PositionsHead", "control_scales", "output_head"]


class ModeHead(ABC):
    """The target's smoothed state for one batch (module docstring) and what both heads do with it.

    Subclasses define ``__call__`` (parameters (B, K, T_f, 2) -> positions (B, K, T_f, 2)),
    :meth:`carry` and :meth:`feasible_modes`.
    """

    def __init__(self, batch, dt_s: float) -> None:
        p, v = batch.agent_pos[:, 0], batch.agent_vel[:, 0]
        a = batch.agent_hist[:, 0, -1, 4:6]
        self.history = state_prefix(p, v, a, dt_s)
        self.heading = batch.agent_heading[:, 0]
        self.dt_s = dt_s
        self.classes = batch.target_class

    def state(self, like: torch.Tensor) -> dict:
        """The rollout state of kinprior's rollouts, ``history_m`` (B, 1, 3, 2) and ``heading_rad``
        (B, 1), in the dtype of ``like``."""
        return {
            "history_m": self.history[:, None].to(like.dtype),
            "heading_rad": self.heading[:, None].to(like.dtype),
        }

    def track(self, targets_m: torch.Tensor) -> torch.Tensor:
        """(B, K, T_f, 2) target positions -> (B, K, T_f, 2) the feasible trajectories that
        follow them (:func:`kinprior.track_rollout` from the state)."""
        return track_rollout(targets_m, self.state(targets_m), self.dt_s, self.classes)

    @abstractmethod
    def __call__(self, parameters: torch.Tensor) -> torch.Tensor:
        """(B, K, T_f, 2) parameters -> (B, K, T_f, 2) positions (the subclass's map)."""
        ...

    @abstractmethod
    def carry(self, means_m: torch.Tensor, parameters: torch.Tensor) -> torch.Tensor:
        """The parameters the next decoder stage refines, from a stage's GMM means (B, K, T_f, 2)
        and the parameters they are the positions of (B, K, T_f, 2) (the subclass's choice)."""
        ...

    @abstractmethod
    def feasible_modes(self, means_m: torch.Tensor) -> torch.Tensor:
        """(B, K, T_f, 2) the modes as ``feasible_output="track"`` returns them in eval mode."""
        ...


class PositionsHead(ModeHead):
    """``output_head="positions"``: the parameters are the positions (the map is the identity)."""

    def __call__(self, parameters: torch.Tensor) -> torch.Tensor:
        """The positions: ``parameters`` itself, (B, K, T_f, 2)."""
        return parameters

    def carry(self, means_m: torch.Tensor, parameters: torch.Tensor) -> torch.Tensor:
        """The GMM means: a positions mode is refined from the last stage's means."""
        return means_m

    def feasible_modes(self, means_m: torch.Tensor) -> torch.Tensor:
        """The means tracked from the state (:meth:`ModeHead.track`): strictly feasible alone and
        after that state."""
        return self.track(means_m)


class ControlIntegrator(ModeHead):
    """``output_head="bounded_rollout"``: the parameters are controls, integrated by
    :func:`kinprior.bounded_rollout` under the target class's limits, so every mode passes the
    strict audit on its own and after the state's prefix (when the state itself is inside the
    class's limits and the rollout's invariant).

    Shapes: controls (B, K, T_f, 2) -> positions (B, K, T_f, 2), target frame.
    """

    def __call__(self, controls: torch.Tensor) -> torch.Tensor:
        """(B, K, T_f, 2) controls -> (B, K, T_f, 2) positions, one rollout call for the batch."""
        return bounded_rollout(controls, self.state(controls), self.dt_s, self.classes)

    def carry(self, means_m: torch.Tensor, parameters: torch.Tensor) -> torch.Tensor:
        """The controls: a bounded mode is refined in its controls, whose rollout the means are."""
        return parameters

    def feasible_modes(self, means_m: torch.Tensor) -> torch.Tensor:
        """The means as they are: rollouts of controls, feasible by construction."""
        return means_m


#: ``output_head`` -> its class.
HEADS: dict[str, type[ModeHead]] = {"positions": PositionsHead, "bounded_rollout": ControlIntegrator}


def output_head(batch, output_head_name: str, dt_s: float) -> ModeHead:
    """The head named ``output_head_name`` (``DecoderConfig.output_head``) for ``batch``."""
    return HEADS[output_head_name](batch, dt_s)


def control_scales(dt_s: float) -> torch.Tensor:
    """(n_classes, 2) the rollout's longitudinal and lateral acceleration bounds per kinprior
    class (m/s^2): the scale that turns a desired acceleration into a control."""
    rows = []
    for c in AGENT_CLASSES:
        b = rollout_bounds(c, dt_s)
        rows.append([min(b.longitudinal_mps2, b.jerk_step_mps2), min(b.lateral_mps2, b.jerk_step_mps2)])
    return torch.tensor(rows, dtype=torch.float32)
