"""Kinematic feasibility: the feasible set, the audit, and the projection onto the set.

* :mod:`kinprior.feasibility.constraints`: the feasible set, declared once (quantity, limit field,
  sides, difference order, speed gate); every consumer reads it.
* :mod:`kinprior.feasibility.audit`: the per-limit report, the strict check and the tolerance policy.
* :mod:`kinprior.feasibility.projection`: the nearest feasible trajectory, with two solvers:
  :mod:`kinprior.feasibility.ipm` (batched interior point) and CasADi's IPOPT.
* :mod:`kinprior.feasibility.review`: audit / project a whole prediction file against its tracks.
"""
