"""Track smoothing: constant-acceleration Kalman filter + Rauch-Tung-Striebel smoother.

The model (per axis ``s = [p, v, a]``, white-noise jerk, exact discretisation over irregular
steps; a missed observation is a skipped update) is :mod:`kinprior.smoothing.model`. Two
implementations of the same equations, behind :func:`smooth_tracks`:

* :func:`kinprior.smoothing.filterpy_path.smooth_track_filterpy`: the reference,
  ``filterpy.kalman.KalmanFilter.batch_filter`` + ``rts_smoother`` on the 6-state
  ``[x, vx, ax, y, vy, ay]``, one track at a time.
* :func:`kinprior.smoothing.batched.smooth_batch`: numpy, vectorised over tracks (the 3x3
  covariance is shared by both axes because it does not depend on the measurements), Joseph-form
  update as filterpy does.

A per-track origin (the first observed position) is subtracted before filtering so city-frame
coordinates (~1e5 m) keep their precision.

Stationary model (both paths, ``detect_stationary=True`` by default): per axis a constant
position (``F = 1``, ``Q = 0``); a track takes it (``v = a = 0``, flag ``stationary``) when its
innovation log-likelihood beats the CA model's and the CA speed stays below the class's gate
(:func:`kinprior.smoothing.stationary.choose_stationary`). Below that gate speed curvature and yaw
rate are shrunk towards 0 by their uncertainty (:func:`kinprior.smoothing.gating.gate_curvature`).
Noise defaults: :mod:`kinprior.smoothing.presets`; fitting: :mod:`kinprior.smoothing.fitting`.
See docs/smoothing.md.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track
from kinprior.smoothing.assemble import assemble_batch
from kinprior.smoothing.batched import pack_tracks, smooth_batch
from kinprior.smoothing.filterpy_path import smooth_track_filterpy
from kinprior.smoothing.gating import gate_speeds
from kinprior.smoothing.model import SmoothedTrack, SmootherNoise, check_track
from kinprior.smoothing.presets import DEFAULT_NOISE
from kinprior.smoothing.stationary import (
    apply_stationary,
    choose_stationary,
    first_observed_mask,
    innovation_log_likelihood,
    stationary_batch,
)

__all__ = ["smooth_tracks"]

#: Tracks per call of the batched smoother (bounds its padded arrays).
CHUNK_TRACKS = 2048


def _smooth_chunk(part: Sequence[Track], part_noise: Sequence[SmootherNoise], detect_stationary: bool):
    """The batched path on one chunk of tracks -> their :class:`SmoothedTrack` list."""
    packed = pack_tracks(part, part_noise)
    origins = packed.pop("origins")
    res = smooth_batch(**packed)
    states, cov_axis, stationary = res.states, res.covariance, None
    if detect_stationary:
        obs = packed["observed"]
        st = stationary_batch(packed["z_m"], obs, packed["sigma_position_m"], packed["prior_position_var_m2"])
        use = obs & ~first_observed_mask(obs)
        ll_ca = innovation_log_likelihood(res.innovation, res.innovation_var, use)
        # padding rows repeat the last state (dt = 0, no update), so the max is over the track
        max_speed = np.hypot(states[:, :, 1, 0], states[:, :, 1, 1]).max(axis=1)
        stationary = choose_stationary(ll_ca, st.log_likelihood, max_speed, gate_speeds(part))
        states, cov_axis = apply_stationary(states, cov_axis, stationary, st.position_m, st.position_var_m2)
    return assemble_batch(part, origins, states, cov_axis, stationary)


def smooth_tracks(
    tracks: Sequence[Track],
    noise: SmootherNoise | dict[str, SmootherNoise] | None = None,
    method: str = "batched",
    progress: bool = False,
    detect_stationary: bool = True,
) -> list[SmoothedTrack]:
    """Smooth many tracks.

    Args:
        tracks: the tracks (each with at least one observed position).
        noise: one :class:`SmootherNoise` for all, a dict per class, or None for
            :data:`kinprior.smoothing.presets.DEFAULT_NOISE`.
        method: ``"batched"`` (numpy, vectorised) or ``"filterpy"`` (the reference loop).
        progress: show a progress bar on stderr (filterpy path, or batched chunks).
        detect_stationary: also run the stationary model and use it where
            :func:`kinprior.smoothing.stationary.choose_stationary` says so (flag ``stationary``; v = a = 0).

    Returns:
        One :class:`SmoothedTrack` per input, in order.
    """
    if method not in ("batched", "filterpy"):
        raise KinpriorInputError(f"method must be 'batched' or 'filterpy', got {method!r}", "method")
    for tr in tracks:
        check_track(tr)
    if isinstance(noise, SmootherNoise):
        noises = [noise] * len(tracks)
    else:
        table = {**DEFAULT_NOISE, **(noise or {})}
        noises = [table[tr.object_class] for tr in tracks]
    if not tracks:
        return []
    from kinprior.core.progress import progress_bar

    if method == "filterpy":
        return [
            smooth_track_filterpy(tr, nz, detect_stationary)
            for tr, nz in progress_bar(list(zip(tracks, noises)), "smoothing", progress)
        ]
    out: list[SmoothedTrack] = []
    chunk = CHUNK_TRACKS
    for start in progress_bar(range(0, len(tracks), chunk), "smoothing", progress and len(tracks) > chunk):
        part, part_noise = tracks[start : start + chunk], noises[start : start + chunk]
        out.extend(_smooth_chunk(part, part_noise, detect_stationary))
    return out
