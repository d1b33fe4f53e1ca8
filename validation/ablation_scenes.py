"""Two trained variants on the same scenarios: paired per-scenario differences, and scene plots of
where they differ most.

A campaign's table compares variants by their means over the validation split, each with the
per-scenario standard error of one run (about 0.06 m on 900 Argoverse 1 scenarios). Two runs
scored on the *same* scenarios can be compared per scenario: the mean of the paired differences
of minADE6 has a much smaller standard error, because most of a scenario's difficulty is shared.
This script prints that paired comparison (the mean difference, its standard error, the share of
scenarios each variant wins, and the difference by the target's current speed) and plots the
scenarios where they differ most, both ways, plus the median one, for each model
(``OUT/<a|b>_<j>.png``; modes as the network gives them, before any projection, on the
track-derived BEV). With ``--feasibility`` it also prints each model's raw modes' verdicts
(:func:`siptraj.evaluation.metrics.verdict_metrics`: strictly infeasible alone and after the state,
and how far the projection moves the infeasible ones): what the projection of the ``av1`` preset
has to repair, which the campaign's rates (after it) do not show.

Run (after ``validation.campaign`` has trained both)::

    .venv/bin/python -m validation.ablation_scenes --data runs/select/data \\
        --a runs/ablations_av1_1core/B3/seed0/model --b runs/ablations_av1_1core/B1/seed0/model \\
        --out docs/figures/B3_vs_B1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from kinprior.kinematics import speed_components
from siptraj.data.dataset import load_split
from siptraj.evaluation.evaluate import predict, state_prefix_of
from siptraj.evaluation.metrics import av2_metrics, verdict_metrics
from siptraj.evaluation.plots import plot_scene
from siptraj.model.folder import load_inference


def per_scenario_min_ade(model, split) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S,) minADE6 of the raw modes, with the (S, K, T, 2) modes and (S, K) probabilities."""
    pred, prob = predict(model, split, feasible=False)
    fut, mask = split.arrays["fut"], split.arrays["fut_mask"].astype(bool)
    return av2_metrics(pred, prob, fut, mask)["minADE"], pred, prob


def paired(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Mean of ``b - a`` over scenarios, its standard error, and the share each side wins."""
    d = b - a
    return {
        "mean_a": float(a.mean()),
        "mean_b": float(b.mean()),
        "mean_diff": float(d.mean()),
        "se_diff": float(d.std(ddof=1) / np.sqrt(len(d))),
        "unpaired_se_a": float(a.std(ddof=1) / np.sqrt(len(a))),
        "a_better": float((d > 0).mean()),
        "b_better": float((d < 0).mean()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--a", required=True, help="model folder of the first variant")
    parser.add_argument("--b", required=True, help="model folder of the second variant")
    parser.add_argument("--out", default="", help="folder for the scene plots (none if empty)")
    parser.add_argument("--plots", type=int, default=2, help="scenes per direction (plus the median one)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--feasibility", action="store_true", help="also the raw modes' audit verdicts")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    models = {"a": load_inference(args.a), "b": load_inference(args.b)}
    split = load_split(args.data, args.split, models["a"].config.data, verify=False)
    res = {}
    with torch.inference_mode():
        for key, model in models.items():
            res[key] = per_scenario_min_ade(model, split)
    s = paired(res["a"][0], res["b"][0])
    print(f"{len(split)} {args.split} scenarios; a = {args.a}, b = {args.b}")
    print(f"  minADE6: a {s['mean_a']:.3f}, b {s['mean_b']:.3f} (one run's unpaired SE {s['unpaired_se_a']:.3f})")
    print(f"  b - a: {s['mean_diff']:+.3f} m, paired SE {s['se_diff']:.3f} m")
    print(f"  a better on {100 * s['a_better']:.1f} % of scenarios, b better on {100 * s['b_better']:.1f} %")
    vel = split.arrays["agent_vel"][:, 0]  # the target's, now
    speed = speed_components(vel[:, 0], vel[:, 1])
    d_all = res["b"][0] - res["a"][0]
    for lo, hi in ((0.0, 2.0), (2.0, 8.0), (8.0, 15.0), (15.0, np.inf)):
        sel = (speed >= lo) & (speed < hi)
        if sel.sum() > 1:
            se = d_all[sel].std(ddof=1) / np.sqrt(sel.sum())
            band = f"target speed {lo:4.0f}-{hi:<4.0f} m/s: {sel.sum():4d} scenarios"
            print(f"  {band}, b - a {d_all[sel].mean():+.3f} m (SE {se:.3f})")
    if args.feasibility:
        rows = np.arange(len(split))
        classes = [split.info[i]["agent_class"] for i in rows]
        prefix = state_prefix_of(split, rows, models["a"].config.data.dt_s)
        for key, model in models.items():
            v = verdict_metrics(res[key][1], classes, model.config.data.dt_s, prefix)
            print(
                f"  {key}'s raw modes: infeasible alone {100 * v['infeasible_rate']:.1f} %, after the state "
                f"{100 * v['strict_infeasible_rate_after_state']:.1f} % strictly, "
                f"{100 * v['infeasible_rate_after_state']:.1f} % beyond the tolerance; the projection moves them "
                f"{v['projection_distance_median_m']:.3f} m (median), {v['projection_distance_p90_m']:.3f} m (p90) "
                f"over {v['projection_distance_n']} modes"
            )
    if not args.out:
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    d = res["b"][0] - res["a"][0]
    order = np.argsort(d)
    picks = list(order[-args.plots :][::-1]) + list(order[: args.plots]) + [order[len(order) // 2]]
    names = [f"a better by {d[i]:.2f} m" for i in order[-args.plots :][::-1]]
    names += [f"b better by {-d[i]:.2f} m" for i in order[: args.plots]] + [
        f"median ({d[order[len(order) // 2]]:+.2f} m)"
    ]
    for j, (i, label) in enumerate(zip(picks, names)):
        batch = split.batch([i])
        info = split.info[i]
        for key in ("a", "b"):
            ade, pred, prob = res[key]
            plot_scene(
                out / f"{key}_{j}.png",
                batch.bev[0].numpy(),
                batch.bev_from_target[0].numpy(),
                batch.agent_hist[0, :, :, :2].numpy(),
                batch.agent_mask[0].numpy(),
                batch.fut[0].numpy(),
                pred[i],
                prob[i],
                title=f"{key}: scenario {info['scenario_id']}, minADE6 {ade[i]:.2f} m ({label})",
            )
        print(f"  {out}/a_{j}.png, b_{j}.png: scenario {info['scenario_id']}, {label}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
