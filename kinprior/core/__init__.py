"""The ground floor: what every other room of kinprior stands on, importing nothing above it.

* :mod:`kinprior.core.errors`: :class:`KinpriorInputError`, the one error of bad input (it names the field).
* :mod:`kinprior.core.limits`: the agent classes (:class:`AgentClass`), the limits table
  (:class:`AgentLimits` per class, with sources), the dataset class map and :func:`resolve_limits`.
* :mod:`kinprior.core.tracks`: :class:`Track`, one tracked object's timestamped positions.
* :mod:`kinprior.core.inputs`: validation of trajectory arrays shared by every entry point.
* :mod:`kinprior.core.geometry`, :mod:`kinprior.core.progress`: angles and frames; progress bars.
"""
