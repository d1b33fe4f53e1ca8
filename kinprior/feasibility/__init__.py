"""Kinematic feasibility: the feasible set, the audit, and the projection onto the set.

* :mod:`kinprior.constraints.feasible_set`: the feasible set, declared once (quantity, limit field,
  sides, difference order, speed gate); every consumer reads it.
* :mod:`kinprior.feasibility.audit`: the per-limit report, the strict check and the tolerance policy.
* :mod:`kinprior.projection.project`: the nearest feasible trajectory, with two solvers:
  :mod:`kinprior.projection.ipm` (batched interior point) and CasADi's IPOPT.
* :mod:`kinprior.workflows.review`: audit / project a whole prediction file against its tracks.
"""
