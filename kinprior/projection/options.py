"""The interior point's tuning: :class:`IPMOptions` (tolerances, penalty, start, iteration limit)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["IPMOptions"]


@dataclass(frozen=True)
class IPMOptions:
    """Tuning of :func:`kinprior.projection.loop.solve`.

    Attributes:
        tol: scaled tolerance of the primal, dual and complementarity errors.
        max_iter: iteration limit (300: on the unseen families of ``validation/families.py`` it left
            4 of 198 infeasible inputs to IPOPT where 100 left 12, for 0.1-0.7 s more per family;
            the iterations past 100 run on the few trajectories still unconverged).
        rho: initial l1 penalty of the elastic variables (in scratch runs 1000 took fewer
            iterations than 100 at the same share solved; larger penalties gained little).
        kappa_s: initial slack above ``max(c, 0)`` (constraints are scaled to O(1)).
        theta_cap: largest constraint violation ``theta`` a step accepted by the Armijo branch
            may reach (or ten times the present one).
        acceptable_tol: tolerance accepted when the line search rejects every step.
        mu_init: initial barrier parameter.
        verbose: print one line per iteration for the first trajectory of the batch.
    """

    tol: float = 1e-8
    max_iter: int = 300
    rho: float = 1000.0
    kappa_s: float = 1.0
    theta_cap: float = 1.0
    acceptable_tol: float = 1e-4
    mu_init: float = 0.1
    verbose: bool = False

    def __post_init__(self) -> None:
        for name in ("tol", "rho", "kappa_s", "theta_cap", "acceptable_tol", "mu_init"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"IPMOptions.{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ValueError(f"IPMOptions.max_iter must be an integer >= 1, got {self.max_iter!r}")
