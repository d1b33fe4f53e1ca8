"""Kinematic feasibility: the audit, the strict check and the tolerance policy.

* :mod:`kinprior.constraints`: the feasible set, declared once (quantity, limit field, sides,
  difference order, speed gate); every consumer reads it.
* :mod:`kinprior.feasibility.audit`: the per-limit report.
* :mod:`kinprior.feasibility.strict`: the strict check, :func:`kinprior.feasibility.strict.is_feasible`.
* :mod:`kinprior.feasibility.tolerance`: the tolerance policy (:data:`STRICT`, :data:`MEASURED`, ...).
* :mod:`kinprior.projection.project`: the nearest feasible trajectory, with two solvers: the
  batched interior point (:mod:`kinprior.projection.loop`) and CasADi's IPOPT
  (:mod:`kinprior.projection.ipopt`).
* :mod:`kinprior.workflows.review`: audit / project a whole prediction file against its tracks.
"""
