"""The track container every reader returns and the smoother consumes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import canonical_class

__all__ = ["Track"]


@dataclass
class Track:
    """One tracked object, positions in a metric world frame.

    Notation: T observed times of this track.

    Attributes:
        track_id: identifier from the source, as a string.
        timestamps_s: (T,) strictly increasing times in seconds (any origin).
        positions_m: (T, 2) x, y in metres; a row of NaN is a missed observation at that time
            (skipped by the filter, never interpolated).
        object_class: canonical class (see :data:`kinprior.core.limits.AGENT_CLASSES`).
        yaw_rad: optional (T,) box yaw in the same frame (used for heading at standstill).
        length_m, width_m: optional box size.
        flags: notes about what was repaired or could not be estimated, for the user.
        extras: per-row arrays a reader keeps for reference (e.g. AV2's reported
            ``velocity_mps`` (T, 2)); never used by the smoother.
    """

    track_id: str
    timestamps_s: np.ndarray
    positions_m: np.ndarray
    object_class: str = "vehicle"
    yaw_rad: np.ndarray | None = None
    length_m: float | None = None
    width_m: float | None = None
    flags: list[str] = field(default_factory=list)
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.track_id = str(self.track_id)
        where = f"track {self.track_id!r}"
        t = np.asarray(self.timestamps_s, dtype=np.float64)
        p = np.asarray(self.positions_m, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise KinpriorInputError(
                f"{where}: timestamps_s must be a non-empty 1-D array, got shape {t.shape}", "timestamps_s"
            )
        if p.shape != (t.size, 2):
            raise KinpriorInputError(
                f"{where}: positions_m must have shape ({t.size}, 2), got {p.shape}", "positions_m"
            )
        if not np.all(np.isfinite(t)):
            raise KinpriorInputError(f"{where}: timestamps_s contains NaN or inf", "timestamps_s")
        dt = np.diff(t)
        if np.any(dt == 0):
            k = int(np.argmax(dt == 0))
            raise KinpriorInputError(f"{where}: duplicated timestamp {t[k + 1]!r} s", "timestamps_s")
        if np.any(dt < 0):
            k = int(np.argmax(dt < 0))
            raise KinpriorInputError(
                f"{where}: timestamps decrease ({t[k]!r} s then {t[k + 1]!r} s); expected increasing",
                "timestamps_s",
            )
        partial = np.isnan(p).any(axis=1) & ~np.isnan(p).all(axis=1)
        if np.any(np.isinf(p)) or np.any(partial):
            raise KinpriorInputError(
                f"{where}: positions_m has inf or half-NaN rows; expected finite x and y or both NaN", "positions_m"
            )
        self.timestamps_s, self.positions_m = t, p
        if self.yaw_rad is not None:
            yaw = np.asarray(self.yaw_rad, dtype=np.float64)
            if yaw.shape != t.shape:
                raise KinpriorInputError(f"{where}: yaw_rad must have shape {t.shape}, got {yaw.shape}", "yaw_rad")
            self.yaw_rad = yaw
        self.object_class = canonical_class(self.object_class)

    @property
    def observed(self) -> np.ndarray:
        """(T,) bool, True where the position was measured."""
        return ~np.isnan(self.positions_m[:, 0])

    @property
    def num_observed(self) -> int:
        """Rows with a finite position."""
        return int(self.observed.sum())
