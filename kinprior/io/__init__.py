"""Readers: tracker tables, Argoverse 1 and 2, and KITTI to :class:`kinprior.core.tracks.Track` lists.

Every reader converts units and frames explicitly (documented per function) and raises
:class:`kinprior.core.errors.KinpriorInputError` naming the file and field on bad input.
"""

from kinprior.io.av1 import read_av1, read_av1_scenarios
from kinprior.io.av2 import read_av2_scenario, read_av2_sensor_log
from kinprior.io.detect import read_tracks
from kinprior.io.kitti import read_kitti_tracking
from kinprior.io.table import read_tracks_table

__all__ = [
    "read_av1",
    "read_av1_scenarios",
    "read_av2_scenario",
    "read_av2_sensor_log",
    "read_kitti_tracking",
    "read_tracks",
    "read_tracks_table",
]
