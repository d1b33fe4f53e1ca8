"""Motion models and the path tracker.

* :mod:`kinprior.dynamics.models`: bicycle, unicycle, CV, CA, CTRV and CTRA rollouts (RK4) and the
  inverse bicycle.
* :mod:`kinprior.dynamics.lqr`: a python-control LQR path tracker on the bicycle model.
* :mod:`kinprior.dynamics.rollout`: the bounded rollout (torch): unconstrained controls in,
  trajectories inside the class's strict limits out (``kinprior.bounded_rollout``), and the
  tracker on it (``kinprior.track_rollout``); its step, loops and ``torch.compile`` of the step
  are :mod:`kinprior.dynamics.rollout_step`, its initial state :mod:`kinprior.dynamics.rollout_state`.
"""
