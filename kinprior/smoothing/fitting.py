"""The smoother's noise fitted to a tracker's output by maximum likelihood."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import AGENT_CLASSES
from kinprior.core.tracks import Track
from kinprior.smoothing.batched import pack_tracks, smooth_batch
from kinprior.smoothing.model import SmootherNoise
from kinprior.smoothing.presets import DEFAULT_NOISE

__all__ = ["fit_noise", "fit_noise_by_class"]


def fit_noise(
    tracks: Sequence[Track],
    initial: SmootherNoise | None = None,
) -> SmootherNoise:
    """Fit ``sigma_position_m`` and ``sigma_jerk_mps3`` to a set of tracks by maximum likelihood.

    The log-likelihood of the innovations of the causal filter,
    ``-1/2 sum_k sum_axes [log(2 pi S_k) + y_k^2 / S_k]`` over observed rows after each track's
    first, is maximised over ``log sigma`` with Nelder-Mead (the priors stay as ``initial``).

    Args:
        tracks: tracks of one class (at least 3 observed rows in all beyond the firsts).
        initial: starting point and priors (default: vehicle defaults).

    Returns:
        A :class:`SmootherNoise` with the fitted sigmas.
    """
    from scipy.optimize import minimize

    initial = initial or DEFAULT_NOISE["vehicle"]
    usable = [tr for tr in tracks if tr.num_observed >= 3]
    if not usable:
        raise KinpriorInputError("fit_noise needs tracks with at least 3 observed positions", "tracks")
    packed = pack_tracks(usable, [initial] * len(usable))
    packed.pop("origins")
    first = np.zeros_like(packed["observed"])
    first[np.arange(len(usable)), np.argmax(packed["observed"], axis=1)] = True
    use = packed["observed"] & ~first

    def nll(log_sigmas: np.ndarray) -> float:
        sp, sj = np.exp(log_sigmas)
        args = {
            **packed,
            "sigma_position_m": sp,
            "sigma_jerk_mps3": sj,
            "prior_position_var_m2": np.full(len(usable), sp**2),
        }
        res = smooth_batch(**args, smooth=False)
        S = res.innovation_var[use]
        y2 = (res.innovation[use] ** 2).sum(-1)
        return float(0.5 * np.sum(2.0 * np.log(2 * np.pi * S) + y2 / S))

    x0 = np.log([initial.sigma_position_m, initial.sigma_jerk_mps3])
    result = minimize(nll, x0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 400})
    sp, sj = np.exp(result.x)
    return SmootherNoise(float(sp), float(sj), initial.initial_speed_std_mps, initial.initial_acceleration_std_mps2)


def fit_noise_by_class(tracks: Sequence[Track], min_tracks: int = 3) -> dict[str, tuple[SmootherNoise, int]]:
    """:func:`fit_noise` per class, each started from (and keeping the priors of) the class's
    :data:`kinprior.smoothing.presets.DEFAULT_NOISE`.

    Args:
        tracks: tracks of any classes.
        min_tracks: classes with fewer tracks of >= 3 observed positions keep their default.

    Returns:
        ``{class: (fitted noise, number of tracks used)}`` for the classes that were fitted.
    """
    out: dict[str, tuple[SmootherNoise, int]] = {}
    for cls in AGENT_CLASSES:
        usable = [tr for tr in tracks if tr.object_class == cls and tr.num_observed >= 3]
        if len(usable) >= min_tracks:
            out[cls] = (fit_noise(usable, DEFAULT_NOISE[cls]), len(usable))
    return out
