"""Noise presets of the smoother: per-class defaults and the Argoverse 1 tracker's fit.

Each preset maps a kinprior class to a :class:`kinprior.smoothing.model.SmootherNoise`; pass one
as ``noise`` to :func:`kinprior.smoothing.kalman.smooth_tracks` (classes it lacks keep
:data:`DEFAULT_NOISE`).
"""

from __future__ import annotations

from kinprior.core.limits import AGENT_CLASSES
from kinprior.smoothing.model import SmootherNoise

__all__ = ["AV1_NOISE", "DEFAULT_NOISE"]

#: Per-class defaults. Vehicle: chosen on real Argoverse 1 tracker output (2,400 training
#: scenarios, ``python -m validation.smoothing_real --tune``): the last state's constant-velocity
#: rollout error is lowest for a jerk / position ratio of about 6-7 1/s^2 (the Kalman gains depend
#: only on that ratio); 0.3 m is the *effective* position noise of a box-centre tracker, whose
#: jitter is not white (the white-noise maximum-likelihood fit gives 0.21-0.22 m and 1.5-2.0 m/s^3
#: depending on the subset, ratios 7-10, an equal or worse rollout; see docs/smoothing.md). The
#: vehicle acceleration prior is 2 m/s^2 (tuned with it). The other classes: 0.1 m-class lidar noise and the jerk
#: intensities of kinprior.md section 2. Use :func:`kinprior.smoothing.fitting.fit_noise` (``kinprior describe
#: --fit-noise``) to fit them to your own tracker.
DEFAULT_NOISE: dict[str, SmootherNoise] = {
    "vehicle": SmootherNoise(0.3, 2.0, 15.0, 2.0),
    "large_vehicle": SmootherNoise(0.15, 1.5, 12.0, 3.0),
    "cyclist": SmootherNoise(0.1, 2.5, 6.0, 3.0),
    "pedestrian": SmootherNoise(0.08, 3.0, 2.0, 2.0),
    "other": SmootherNoise(0.1, 1.0, 2.0, 2.0),
}
assert set(DEFAULT_NOISE) == set(AGENT_CLASSES)

#: Argoverse 1's tracker (:mod:`kinprior.io.av1`): its object centres jitter far more than box
#: labels. Fitted by ``python validation/av1_noise.py`` (maximum likelihood on AGENT histories).
#: AGENT: 0.207 m, 2.111 m/s^3 (600 tracks); OTHERS present in all 20 frames: 0.215 m, 2.194 m/s^3 (1500).
AV1_NOISE = {"vehicle": SmootherNoise(0.21, 2.1, 15.0, 4.0), "other": SmootherNoise(0.22, 2.2, 15.0, 4.0)}
