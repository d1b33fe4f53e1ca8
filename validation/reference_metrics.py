"""siptraj's official metric variants against the reference implementations, on random inputs.

Needs av2 and/or nuscenes-devkit installed (not project dependencies; use a separate venv):

    python -m venv /tmp/refvenv && /tmp/refvenv/bin/pip install numpy av2 nuscenes-devkit
    PYTHONPATH=. /tmp/refvenv/bin/python validation/reference_metrics.py

Loads ``siptraj/evaluation/metrics.py`` by path (it needs only numpy), draws random trajectories and
probabilities, and prints the largest difference per metric. Skips a reference that does not import.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

spec = importlib.util.spec_from_file_location(
    "siptraj_metrics", Path(__file__).resolve().parents[1] / "siptraj" / "evaluation" / "metrics.py"
)
M = importlib.util.module_from_spec(spec)
spec.loader.exec_module(M)


def main() -> None:
    rng = np.random.default_rng(0)
    B, K, T = 500, 6, 30
    pred = rng.normal(0, 1, (B, K, T, 2)).cumsum(2)
    gt = rng.normal(0, 1, (B, T, 2)).cumsum(1)
    prob = rng.dirichlet(np.ones(K), B)
    try:
        from av2.datasets.motion_forecasting.eval import metrics as av2m
    except ImportError as exc:
        print(f"av2: skipped ({exc})")
    else:
        ours = M.av2_metrics(pred, prob, gt, k=K)
        ref = {"minADE": [], "minFDE": [], "MR": [], "brier_minFDE": []}
        for b in range(B):
            fde = av2m.compute_fde(pred[b], gt[b])
            best = int(np.argmin(fde))
            ref["minFDE"].append(fde[best])
            ref["minADE"].append(av2m.compute_ade(pred[b], gt[b])[best])
            ref["MR"].append(float(av2m.compute_is_missed_prediction(pred[b], gt[b])[best]))
            ref["brier_minFDE"].append(av2m.compute_brier_fde(pred[b], gt[b], prob[b])[best])
        for k, v in ref.items():
            print(f"av2 {k}: max |ours - av2| = {np.max(np.abs(ours[k] - np.array(v))):.3e} over {B} samples")
    try:
        from nuscenes.eval.prediction import metrics as nm
    except ImportError as exc:
        print(f"nuscenes-devkit: skipped ({exc})")
        return
    K = 10
    pred = rng.normal(0, 1, (B, K, 12, 2)).cumsum(2)
    gt = rng.normal(0, 1, (B, 12, 2)).cumsum(1)
    prob = rng.dirichlet(np.ones(K), B)
    ours = M.nuscenes_metrics(pred, prob, gt, ks=(1, 5, 10))
    for k in (1, 5, 10):
        ref_ade, ref_fde, ref_miss = [], [], []
        for b in range(B):
            sg = nm.stack_ground_truth(gt[b], K)
            ref_ade.append(nm.min_ade_k(pred[b], sg, prob[b : b + 1])[0, k - 1])
            ref_fde.append(nm.min_fde_k(pred[b], sg, prob[b : b + 1])[0, k - 1])
            ref_miss.append(nm.miss_rate_top_k(pred[b], sg, prob[b : b + 1], 2.0)[0, k - 1])
        for name, ref in ((f"MinADE_{k}", ref_ade), (f"MinFDE_{k}", ref_fde), (f"MissRateTopK_2_{k}", ref_miss)):
            print(f"nuscenes {name}: max |ours - devkit| = {np.max(np.abs(ours[name] - np.array(ref, float))):.3e}")


if __name__ == "__main__":
    main()
