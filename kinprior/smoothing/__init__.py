"""State estimation from tracked positions, and what is built on the estimates.

* :mod:`kinprior.smoothing.kalman`: the constant-acceleration Kalman + RTS smoother (filterpy, and
  a batched implementation of the same equations), noise defaults and :func:`fit_noise`.
* :mod:`kinprior.smoothing.descriptor`: the SIPTraj physics descriptor of smoothed states.
* :mod:`kinprior.smoothing.summary`: ``kinprior describe``'s per-track summary (table, CSV, JSON).
"""

from kinprior.smoothing.kalman import (
    DEFAULT_NOISE,
    SmoothedTrack,
    SmootherNoise,
    StateIndex,
    fit_noise,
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
    "hold_heading",
    "smooth_batch",
    "smooth_track_filterpy",
    "smooth_tracks",
]
