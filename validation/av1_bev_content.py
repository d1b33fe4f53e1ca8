"""What the track-derived BEV of an Argoverse 1 import carries that the agent tokens do not.

Both come from the same observed history (2 s): the tokens hold the ``max_agents`` tracks nearest
the target (slot 0 the target), the BEV (:func:`siptraj.data.scenes.track_bev`) every track of
the scenario. This script re-renders each sample's BEV from its agent slots alone, with the same
function and frame, and compares it with the stored BEV:

* ``sweep cells beyond the slots``: of the cells the stored sweep channel (0) marks, the share not
  within one cell of the slots' own sweep (tracks outside the slots; the one-cell margin absorbs
  the smoothing of the slots' positions against the raw tracks the import rasterised);
* ``occupied cells beyond the slots``: the same for ``occupancy_now`` (channel 3, other agents now);
* ``future on the sweep``: of the target's valid future points inside the grid, the share on a
  cell the stored sweep marks, and on one the slots' sweep marks (the map-free evidence of
  drivable area where the target will go, with and without the tracks beyond the slots);
* ``samples whose future gains``: the share of samples with at least one future point on the
  stored sweep but not within one cell of the slots' sweep.

Run (after ``siptraj import av1``)::

    .venv/bin/python -m validation.av1_bev_content --data runs/select/data --split val
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy.ndimage import binary_dilation

from siptraj.config import AGENT_FEATURES, SIPTrajConfig
from siptraj.data.dataset import load_split
from siptraj.data.scenes import track_bev

TIME = AGENT_FEATURES.index("time_s")


def grid_cells(cfg, bev_from_target: np.ndarray, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target-frame points (P, 2) -> (row, col, inside) of the BEV grid (module docstring of
    :mod:`siptraj.data.bev_grid`: normalised coordinates, ``align_corners=False``)."""
    g = points_m @ bev_from_target[:2, :2].T + bev_from_target[:2, 2]
    col = np.floor((g[:, 0] + 1.0) * 0.5 * cfg.bev_width).astype(int)
    row = np.floor((g[:, 1] + 1.0) * 0.5 * cfg.bev_height).astype(int)
    inside = (col >= 0) & (col < cfg.bev_width) & (row >= 0) & (row < cfg.bev_height)
    return row, col, inside


def slots_bev(cfg, hist: np.ndarray, mask: np.ndarray, bev_from_target: np.ndarray) -> np.ndarray:
    """(6, H, W) the BEV of the agent slots alone: hist (N, T_h, F) target frame, mask (N, T_h)."""
    pos = np.where(mask[..., None], hist[..., :2], np.nan).astype(np.float64)
    hx, hy = cfg.bev_half_extent_m
    world_from_bev = np.linalg.inv(np.diag([hx, hy, 1.0]) @ bev_from_target.astype(np.float64))
    times = hist[0, :, TIME].astype(np.float64)
    return track_bev(cfg, pos, times, world_from_bev, target=0)


def sample_stats(cfg, split, i: int) -> dict[str, float]:
    """The module docstring's figures for sample ``i`` (counts, to be pooled)."""
    a = split.arrays
    stored = split.bev[split.scene_index[i]].astype(np.float32) / 255.0
    own = slots_bev(cfg, a["agent_hist"][i], a["agent_mask"][i], a["bev_from_target"][i])
    out = {}
    for ch, name in ((0, "sweep"), (3, "occupied")):
        s, o = stored[ch] > 0, binary_dilation(own[ch] > 0, iterations=1)
        out[f"{name}_cells"] = float(s.sum())
        out[f"{name}_beyond"] = float((s & ~o).sum())
    fut, fm = a["fut"][i], a["fut_mask"][i].astype(bool)
    r, c, inside = grid_cells(cfg, a["bev_from_target"][i], fut[fm])
    r, c = r[inside], c[inside]
    s_all = stored[0] > 0
    s_own = own[0] > 0
    near_own = binary_dilation(s_own, iterations=1)
    out["future_points"] = float(len(r))
    out["future_on_sweep"] = float(s_all[r, c].sum())
    out["future_on_slots_sweep"] = float(s_own[r, c].sum())
    out["future_gains"] = float((s_all[r, c] & ~near_own[r, c]).any()) if len(r) else 0.0
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="runs/select/data")
    parser.add_argument("--split", default="val")
    parser.add_argument("--limit", type=int, default=0, help="the first N samples only (0: all)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    cfg = SIPTrajConfig.preset("av1").data
    split = load_split(args.data, args.split, cfg, verify=False)
    n = len(split) if args.limit <= 0 else min(args.limit, len(split))
    rows = [sample_stats(cfg, split, i) for i in range(n)]
    tot = {k: float(sum(r[k] for r in rows)) for k in rows[0]}
    slots = split.arrays["agent_mask"][:n, :, -1].sum(1)
    res = {
        "samples": n,
        "agents_in_slots_mean": float(slots.mean()),
        "samples_with_full_slots": float((slots >= cfg.max_agents).mean()),
        "sweep_cells_beyond_slots": tot["sweep_beyond"] / max(tot["sweep_cells"], 1.0),
        "occupied_cells_beyond_slots": tot["occupied_beyond"] / max(tot["occupied_cells"], 1.0),
        "future_on_sweep": tot["future_on_sweep"] / max(tot["future_points"], 1.0),
        "future_on_slots_sweep": tot["future_on_slots_sweep"] / max(tot["future_points"], 1.0),
        "samples_whose_future_gains": tot["future_gains"] / n,
    }
    if args.json:
        print(json.dumps(res))
        return 0
    slots_line = f"{res['agents_in_slots_mean']:.1f} agents in the {cfg.max_agents} slots"
    print(f"{args.data}/{args.split}: {n} samples, {slots_line}")
    labels = {
        "samples_with_full_slots": "samples with every slot filled (more tracks than slots)",
        "sweep_cells_beyond_slots": "sweep cells beyond the slots' sweep (+1 cell)",
        "occupied_cells_beyond_slots": "occupied-now cells beyond the slots' (+1 cell)",
        "future_on_sweep": "target's future points on the stored sweep",
        "future_on_slots_sweep": "target's future points on the slots' sweep",
        "samples_whose_future_gains": "samples with a future point only the full sweep marks",
    }
    for key, label in labels.items():
        print(f"  {label + ':':58s} {100 * res[key]:.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
