"""How much deviation from the limits the audit forgives: :class:`TolerancePolicy` and the named
policies :data:`STRICT`, :data:`MEASURED` and :data:`AFTER_STATE`.

Measured motion carries noise, and a derivative-space margin behaves badly on short horizons,
so the tolerance is in position space: a trajectory that fails the strict check but whose
nearest feasible trajectory (the projection) is within ``position_tolerance_m`` of it at every
step is *feasible within tolerance*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from kinprior.core.errors import KinpriorInputError

__all__ = ["AFTER_STATE", "MEASURED", "STRICT", "ToleranceName", "TolerancePolicy"]


class ToleranceName(StrEnum):
    """The kind of a tolerance policy (a ``str``: compares equal to its value).

    * ``STRICT``: no tolerance; the strict verdict is the verdict.
    * ``POSITION``: a strictly infeasible trajectory is forgiven if its projection moves no point
      farther than the policy's ``position_tolerance_m``.
    """

    STRICT = "strict"
    POSITION = "position"


@dataclass(frozen=True)
class TolerancePolicy:
    """How much deviation from the limits is forgiven.

    Attributes:
        name: :attr:`ToleranceName.STRICT` (no tolerance) or :attr:`ToleranceName.POSITION` (its
            value, a string, is converted).
        position_tolerance_m: with ``POSITION``, a strictly infeasible trajectory whose
            projection onto the feasible set moves no point farther than this is feasible within
            tolerance (CommonRoad's drivability checker uses 2 cm per step).
        gate_speed_mps: with ``POSITION``, the gated constraints (curvature, yaw rate) are judged
            only above this speed, or the class's own gate speed
            (:func:`kinprior.constraints.gate_speed_mps`) if that is higher (0: the class's). A
            measured track's heading is noise at walking pace: with 10 cm of position jitter at
            10 Hz, a car at 1 m/s has a heading uncertain by about 1 rad.
    """

    name: ToleranceName = ToleranceName.STRICT
    position_tolerance_m: float = 0.0
    gate_speed_mps: float = 0.0

    def __post_init__(self) -> None:
        try:
            name = ToleranceName(self.name)
        except (ValueError, TypeError):
            raise KinpriorInputError(
                f"tolerance policy must be '{ToleranceName.STRICT}' or '{ToleranceName.POSITION}', got {self.name!r}",
                "tolerance",
            ) from None
        object.__setattr__(self, "name", name)
        if not (self.position_tolerance_m >= 0 and math.isfinite(self.position_tolerance_m)):
            raise KinpriorInputError(f"position_tolerance_m must be >= 0, got {self.position_tolerance_m}", "tolerance")
        if not (self.gate_speed_mps >= 0 and math.isfinite(self.gate_speed_mps)):
            raise KinpriorInputError(f"gate_speed_mps must be >= 0, got {self.gate_speed_mps}", "tolerance")


#: No tolerance: what predictions (exact, uniformly sampled) are judged with.
STRICT = TolerancePolicy(ToleranceName.STRICT, 0.0)
#: For smoothed measured tracks: 5 cm in position, curvature and yaw rate judged above 1.5 m/s.
#: Chosen on the even half of the shared Argoverse 1 scenarios, checked on the odd half
#: (``python -m validation.feasibility_heldout``, docs/validation.md); it was 2 cm and the
#: class gate (0.6 m/s), which left 1.1 % of real vehicle windows infeasible.
MEASURED = TolerancePolicy(ToleranceName.POSITION, 0.05, 1.5)
#: For predictions judged after the state they start from (the prefix implied by the smoothed
#: position, velocity and acceleration, :func:`kinprior.kinematics.state_prefix`): calibrated on
#: real motion by ``python -m validation.after_state_verdict`` (docs/feasibility.md): 5 cm, and
#: curvature and yaw rate judged above 3 m/s (at 1.5 m/s, 1.0 % of the smoothed real futures were
#: flagged after their own state, all for curvature or yaw rate; at 3 m/s 0.4 %).
AFTER_STATE = TolerancePolicy(ToleranceName.POSITION, 0.05, 3.0)
