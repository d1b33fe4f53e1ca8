"""State estimation from tracked positions, and what is built on the estimates.

* :mod:`kinprior.smoothing.kalman`: the constant-acceleration Kalman + RTS smoother with a
  stationary model chosen by likelihood (filterpy, and a batched implementation of the same
  equations), the curvature gate, noise defaults, :func:`fit_noise` and :func:`fit_noise_by_class`.
* :mod:`kinprior.smoothing.ukf`: CTRV and CTRA smoothers on filterpy's UKF, and
  :mod:`kinprior.smoothing.imm`: an IMM filter over CA modes on filterpy's ``IMMEstimator``
  (alternatives, measured in validation/smoothing_real.py; not the default).
* :mod:`kinprior.smoothing.descriptor`: the SIPTraj physics descriptor of smoothed states.
* :mod:`kinprior.workflows.describe`: ``kinprior describe``'s per-track summary (table, CSV, JSON).
"""

from kinprior.smoothing.kalman import (
    DEFAULT_NOISE,
    SmoothedTrack,
    SmootherNoise,
    StateIndex,
    fit_noise,
    fit_noise_by_class,
    gate_curvature,
    hold_heading,
    smooth_batch,
    smooth_track_filterpy,
    smooth_tracks,
)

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
