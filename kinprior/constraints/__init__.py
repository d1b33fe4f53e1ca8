"""The feasible set, declared once: every kinematic limit as a :class:`Constraint` (quantity, limit
field of :class:`kinprior.core.limits.AgentLimits`, sides, difference order, speed gate).

The audit, the strict check, the losses, both projection solvers, the bounded rollout and the LQR
tracker read it (:data:`FEASIBLE_SET`); no other room spells a limit.
"""
