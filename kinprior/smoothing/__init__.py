"""State estimation from tracked positions, and what is built on the estimates.

* :mod:`kinprior.smoothing.kalman`: :func:`smooth_tracks`, the constant-acceleration Kalman + RTS
  smoother with a stationary model chosen by likelihood, on one of two implementations of the
  same equations: :mod:`kinprior.smoothing.batched` (numpy, vectorised) and
  :mod:`kinprior.smoothing.filterpy_path` (the filterpy reference).
* :mod:`kinprior.smoothing.model`: the model (state layout, :class:`SmootherNoise`, ``F`` and
  ``Q``) and :class:`SmoothedTrack`; :mod:`kinprior.smoothing.presets`: noise defaults
  (:data:`DEFAULT_NOISE`, ``AV1_NOISE``); :mod:`kinprior.smoothing.fitting`: :func:`fit_noise`
  and :func:`fit_noise_by_class`.
* :mod:`kinprior.smoothing.stationary`: the stationary model and its choice;
  :mod:`kinprior.smoothing.gating`: the heading hold and the curvature gate;
  :mod:`kinprior.smoothing.assemble`: the derived quantities of the smoothed states.
* :mod:`kinprior.smoothing.ukf`: CTRV and CTRA smoothers on filterpy's UKF, and
  :mod:`kinprior.smoothing.imm`: an IMM filter over CA modes on filterpy's ``IMMEstimator``
  (alternatives, measured in validation/smoothing_real.py; not the default).
* :mod:`kinprior.smoothing.descriptor`: the SIPTraj physics descriptor of smoothed states.
* :mod:`kinprior.workflows.describe`: ``kinprior describe``'s per-track summary (table, CSV, JSON).
"""

from kinprior.smoothing.batched import smooth_batch
from kinprior.smoothing.filterpy_path import smooth_track_filterpy
from kinprior.smoothing.fitting import fit_noise, fit_noise_by_class
from kinprior.smoothing.gating import gate_curvature, hold_heading
from kinprior.smoothing.kalman import smooth_tracks
from kinprior.smoothing.model import SmoothedTrack, SmootherNoise, StateIndex
from kinprior.smoothing.presets import DEFAULT_NOISE

__all__ = [
    "DEFAULT_NOISE",
    "SmoothedTrack",
    "SmootherNoise",
    "StateIndex",
    "fit_noise",
    "fit_noise_by_class",
    "gate_curvature",
    "hold_heading",
    "smooth_batch",
    "smooth_track_filterpy",
    "smooth_tracks",
]
