"""The projection onto the feasible set: the nearest feasible trajectory.

* :mod:`kinprior.projection.project`: :func:`project`, :class:`ProjectionResult`, :class:`ProjectionStatus`.
* :mod:`kinprior.projection.ipm`: the batched interior-point solver; :mod:`kinprior.projection.sxvec`,
  its vectorised evaluation of CasADi expressions.
"""
