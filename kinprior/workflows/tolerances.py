"""The command line's named tolerance policies, shared by the reviews of prediction files and of tracks."""

from __future__ import annotations

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.feasibility.audit import QUANTITIES
from kinprior.feasibility.tolerance import MEASURED, STRICT, TolerancePolicy

__all__ = ["TOLERANCES", "check_finite_report", "tolerance_name", "tolerance_policy"]

#: Named tolerance policies of the command line: ``strict`` (predictions' default) and
#: ``measured`` (smoothed measured tracks' default, 5 cm in position, curvature above 1.5 m/s).
TOLERANCES: dict[str, TolerancePolicy] = {"strict": STRICT, "measured": MEASURED}


def tolerance_name(policy: TolerancePolicy) -> str:
    """The command-line name of a policy in :data:`TOLERANCES`, else its own ``name``."""
    return next((k for k, v in TOLERANCES.items() if v == policy), policy.name)


def tolerance_policy(name: str | TolerancePolicy) -> TolerancePolicy:
    """A :class:`TolerancePolicy` or one of the names in :data:`TOLERANCES`."""
    if isinstance(name, TolerancePolicy):
        return name
    if name not in TOLERANCES:
        raise KinpriorInputError(f"tolerance must be one of {', '.join(TOLERANCES)}, got {name!r}", "tolerance")
    return TOLERANCES[name]


def check_finite_report(rep, what: str) -> None:
    """Every judged value finite, else :class:`KinpriorInputError` (coordinates or dt so extreme
    that the differences overflow)."""
    for q in QUANTITIES:
        if not np.all(np.isfinite(rep.values[q])):
            raise KinpriorInputError(f"{what}: {q} is not finite (coordinates or dt out of range)", q)
