"""``siptraj eval --format json``'s headline metrics against the av2 package, on random inputs.

    python -m venv /tmp/refvenv && /tmp/refvenv/bin/pip install numpy av2
    .venv/bin/python validation/av1_reference_metrics.py --av2-site /tmp/refvenv/lib/python3.11/site-packages

Draws B random samples of K = 10 modes (T_f = 30 steps, random probabilities, so the top-6 choice
matters), computes :func:`siptraj.evaluation.baselines.headline_metrics` (the function behind the JSON) and
the same quantities from ``av2.datasets.motion_forecasting.eval.metrics``: the k most probable
modes (k = 1, 6), ``compute_ade`` / ``compute_fde`` / ``compute_is_missed_prediction`` of the
FDE-best of them, ``compute_brier_fde`` with the top-6 probabilities normalised. Prints the
largest difference per metric; exits 1 if any exceeds 1e-9.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--av2-site", help="site-packages folder that has av2 (if not importable as it is)")
    ap.add_argument("--n", type=int, default=400)
    args = ap.parse_args()
    if args.av2_site:
        sys.path.append(args.av2_site)
    from av2.datasets.motion_forecasting.eval import metrics as av2m

    from siptraj.data.dataset import Split
    from siptraj.evaluation.baselines import headline_metrics

    rng = np.random.default_rng(0)
    B, K, T = args.n, 10, 30
    gt = rng.normal(0, 0.5, (B, T, 2)).cumsum(1)
    pred = gt[:, None] + rng.normal(0, 0.4, (B, K, T, 2)).cumsum(2)
    prob = rng.dirichlet(np.ones(K), B)
    split = Split(
        Path("."),
        {"fut": gt, "fut_mask": np.ones((B, T), bool), "agent_hist": np.zeros((B, 1, 20, 18))},
        np.zeros((1, 6, 1, 1)),
        np.zeros(B, int),
        [{"agent_class": "vehicle"}] * B,
    )
    ours = headline_metrics(pred, prob, split, 0.1)
    ref: dict[str, list[float]] = {k: [] for k in ("minADE1", "minFDE1", "minADE6", "minFDE6", "MR6", "brier_minFDE6")}
    for b in range(B):
        order = np.argsort(-prob[b], kind="stable")
        for k in (1, 6):
            top, p = pred[b, order[:k]], prob[b, order[:k]]
            fde = av2m.compute_fde(top, gt[b])
            best = int(np.argmin(fde))
            ref[f"minFDE{k}"].append(float(fde[best]))
            ref[f"minADE{k}"].append(float(av2m.compute_ade(top, gt[b])[best]))
            if k == 6:
                ref["MR6"].append(float(av2m.compute_is_missed_prediction(top, gt[b])[best]))
                ref["brier_minFDE6"].append(float(av2m.compute_brier_fde(top, gt[b], p, normalize=True)[best]))
    worst = 0.0
    for name, values in ref.items():
        diff = abs(ours[name] - float(np.mean(values)))
        worst = max(worst, diff)
        print(f"{name}: siptraj {ours[name]:.6f}, av2 {np.mean(values):.6f}, |diff| = {diff:.2e} over {B} samples")
    return 0 if worst <= 1e-9 else 1


if __name__ == "__main__":
    raise SystemExit(main())
