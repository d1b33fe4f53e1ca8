"""The projection onto the feasible set: the nearest feasible trajectory.

* :mod:`kinprior.projection.project`: :func:`project` (and :func:`project_validated`, on validated
  arrays), the batched interior point first and IPOPT for what it leaves;
* :mod:`kinprior.projection.result`: :class:`ProjectionResult`, :class:`ProjectionStatus`;
* :mod:`kinprior.projection.bounds`: the bound margin and the curvature gate both solvers share;
* :mod:`kinprior.projection.ipopt`: the IPOPT path;
* the batched interior point, one room per concern: :mod:`kinprior.projection.stencil` (the
  per-trajectory CasADi stencil and its quantities), :mod:`kinprior.projection.band` (the band
  layout and the band Cholesky with inertia correction), :mod:`kinprior.projection.iterate` (the
  iterate, its residuals, barrier and penalty, Newton step, line search), :mod:`kinprior.projection.loop`
  (:func:`kinprior.projection.loop.solve`), :mod:`kinprior.projection.options` (its tuning);
  :mod:`kinprior.projection.sxvec`, the vectorised evaluation of CasADi expressions.
"""
