"""Helpers of the siptraj tests: a tiny config, and tiny Argoverse 1 CSV folders for the import,
training and evaluation tests."""

from __future__ import annotations

from siptraj.config import SIPTrajConfig
from tests.helpers import av1_csv_text, av1_scenario_rows

#: The av1 preset.
CFG = SIPTrajConfig.preset("av1")
#: A config small enough to train in seconds.
TINY = SIPTrajConfig().replace(
    name="tiny",
    max_agents=8,
    hidden_dim=16,
    n_heads=2,
    n_scene_queries=16,
    k_scene=4,
    k_neighbours=3,
    n_modes=6,
    n_anchors=8,
    decoder_layers=1,
    pcar_dim=16,
)


def make_folder(root, n=6, seed=0):
    """``root`` with ``n`` scenario CSVs ``1.csv .. n.csv`` (seeds ``seed .. seed + n - 1``)."""
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        (root / f"{i + 1}.csv").write_text(av1_csv_text(av1_scenario_rows(seed=seed + i)))
    return root


def one_csv(path, rows):
    """``rows`` written as one scenario CSV at ``path``; returns the path."""
    path.write_text(av1_csv_text(rows))
    return path
