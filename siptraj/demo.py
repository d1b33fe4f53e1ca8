"""The main job: generate the benchmark, train the cpu preset, evaluate it against constant
velocity, audit and project its predictions, and write a report (markdown + PNG) to one folder.

    python -m siptraj demo --out out/demo
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from siptraj.config import SIPTrajConfig
from siptraj.data.bench.generate import generate_split
from siptraj.data.dataset import load_split
from siptraj.evaluation.evaluate import (
    constant_velocity,
    evaluate_predictions,
    ground_truth_feasibility,
    predict,
    smoothed_history_prefix,
)
from siptraj.training.train import TrainConfig, train

METRICS = ("mADE5", "mADE10", "mFDE1", "mFDE10", "MR")


def project_infeasible(
    pred: np.ndarray,
    prob: np.ndarray,
    split,
    rows: np.ndarray,
    dt_s: float,
    max_trajectories: int = 400,
    prefix: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """Project the (first ``max_trajectories``) modes infeasible after ``prefix`` (n, H, 2) onto
    the class limits after it with kinprior (default prefix: the smoothed history's last points)."""
    from kinprior.feasibility.audit import is_feasible
    from kinprior.projection.project import project

    out = np.array(pred, dtype=np.float64)  # projected modes sit within 1e-4 of a limit: no float32
    hist = smoothed_history_prefix(split, rows, dt_s) if prefix is None else prefix
    classes = [split.info[i]["agent_class"] for i in rows]
    todo = []
    for b in range(len(rows)):
        ok = is_feasible(pred[b], dt_s, classes[b], history_m=hist[b], dtype=np.float64)
        todo += [(b, k) for k in np.flatnonzero(~ok)]
    todo = todo[:max_trajectories]
    n_ok = n_infeasible = 0
    t0 = time.time()
    for cls in sorted({classes[b] for b, _ in todo}):
        sel = [(b, k) for b, k in todo if classes[b] == cls]
        res = project(np.stack([pred[b, k] for b, k in sel]), dt_s, cls, np.stack([hist[b] for b, _ in sel]), workers=2)
        for (b, k), traj, ok, st in zip(sel, res.trajectories_m, res.success, res.status):
            if ok:
                out[b, k] = traj
                n_ok += int(ok)
            n_infeasible += st.startswith("infeasible")
    return out, {
        "projected": len(todo),
        "succeeded": n_ok,
        "infeasible": n_infeasible,
        "seconds": round(time.time() - t0, 1),
    }


def _table(results: dict[str, dict]) -> str:
    """Metrics and three infeasibility definitions (strict): the modes alone, after the state the
    model was given (the prefix its smoothed position, velocity and acceleration imply), and after
    the smoothed history's last three points."""
    lines = [
        "| model | "
        + " | ".join(METRICS)
        + " | minADE6 | infeasible modes | ... after the state | ... after the smoothed history |",
        "|---" * (len(METRICS) + 5) + "|",
    ]
    for name, r in results.items():
        lines.append(
            f"| {name} | "
            + " | ".join(f"{r['all'][m]:.3f}" for m in METRICS)
            + f" | {r.get('av2', {}).get('minADE', float('nan')):.3f}"
            + f" | {100 * r['feasibility']['infeasible_rate']:.1f} %"
            + f" | {100 * r['verdicts']['strict_infeasible_rate_after_state']:.1f} %"
            + f" | {100 * r['feasibility_junction']['infeasible_rate']:.1f} % |"
        )
    return "\n".join(lines)


def run_demo(
    out_dir: str | Path,
    n_train: int = 6000,
    n_val: int = 400,
    n_test: int = 1000,
    epochs: int = 30,
    max_minutes: float = 7.0,
    seed: int = 0,
    workers: int = 2,
    progress: bool = True,
) -> dict:
    """Generate, train, evaluate, audit and project, write the report to ``out_dir``; the metrics."""
    from siptraj.evaluation.plots import plot_scene, plot_training

    t0 = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = SIPTrajConfig.preset("cpu")
    data = out / "data"
    timings = {}
    for split, n in (("train", n_train), ("val", n_val), ("test", n_test)):
        if not (data / split / "manifest.json").exists():
            generate_split(data, split, n, cfg, seed=seed, workers=workers, progress=progress)
    timings["generate_s"] = round(time.time() - t0, 1)
    tr, va, te = (load_split(data, s, cfg) for s in ("train", "val", "test"))
    # a time budget: the learning rate warms up and follows its cosine over max_minutes (the
    # schedule completes on any machine; epochs is only an upper bound), so the demo's length is
    # bounded and its result is the end of a schedule, not a cut through one
    # compile_rollout: the bounded rollout's step compiled once (under a minute, inside the budget),
    # then each step takes about half of the eager one (validation/step_time.py)
    tc = TrainConfig(epochs=epochs, seed=seed, max_minutes=max_minutes, timed_schedule=True, compile_rollout=True)
    t1 = time.time()
    model = train(cfg, tc, tr, out / "run", va, resume=True, progress=progress)
    timings["train_s"] = round(time.time() - t1, 1)

    t2 = time.time()
    rows = np.arange(len(te))
    pred, prob = predict(model, te)
    cv_pred, cv_prob = constant_velocity(te, cfg.n_modes, cfg.dt_s, cfg.future_steps)
    results = {
        "siptraj": evaluate_predictions(pred, prob, te, cfg.dt_s),
        "constant_velocity": evaluate_predictions(cv_pred, cv_prob, te, cfg.dt_s),
    }
    timings["evaluate_s"] = round(time.time() - t2, 1)
    t3 = time.time()
    proj, proj_info = project_infeasible(pred, prob, te, rows, cfg.dt_s)
    results["siptraj_projected"] = evaluate_predictions(proj, prob, te, cfg.dt_s)
    timings["project_s"] = round(time.time() - t3, 1)
    t4 = time.time()

    gt_feas = ground_truth_feasibility(te, cfg.dt_s)
    metrics = {
        name: {
            **{m: r["all"][m] for m in METRICS},
            "infeasible_rate": r["feasibility"]["infeasible_rate"],
            "infeasible_rate_after_state": r["verdicts"]["strict_infeasible_rate_after_state"],
            "infeasible_rate_after_history": r["feasibility_junction"]["infeasible_rate"],
        }
        for name, r in results.items()
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    plot_training(out / "training.png", out / "run" / "log.csv")
    from kinprior.feasibility.audit import is_feasible

    pics = []
    for i in np.linspace(0, len(te) - 1, 6).astype(int):
        b = te.batch([i])
        cls = te.info[i]["agent_class"]
        infeas = ~is_feasible(pred[i], cfg.dt_s, cls, dtype=np.float64)
        name = f"scene_{i:04d}.png"
        plot_scene(
            out / name,
            b.bev[0].numpy(),
            b.bev_from_target[0].numpy(),
            b.agent_hist[0, :, :, :2].numpy(),
            b.agent_mask[0].numpy(),
            b.fut[0].numpy(),
            pred[i],
            prob[i],
            infeas,
            title=f"test sample {i}: {te.info[i]['scenario']} ({cls}); red x: infeasible mode",
        )
        pics.append(name)
    epochs_run = sum(1 for _ in open(out / "run" / "log.csv")) - 1
    with open(out / "run" / "log.csv") as f:
        steps_run = int(list(csv.DictReader(f))[-1]["steps"])
    timings["report_s"] = round(time.time() - t4, 1)
    timings["total_s"] = round(time.time() - t0, 1)
    s, c = results["siptraj"]["all"]["mADE10"], results["constant_velocity"]["all"]["mADE10"]
    gain = 100 * (1 - s / c)
    by_scn = results["siptraj"]["by_scenario"]
    cv_scn = results["constant_velocity"]["by_scenario"]
    scen_lines = "\n".join(
        f"| {k} | {v['n']} | {v['mADE10']:.2f} | {cv_scn[k]['mADE10']:.2f} | {v['MR']:.3f} |" for k, v in by_scn.items()
    )
    report = (
        f"""# SIPTraj demo report

Produced by `python -m siptraj demo --out {out}` (seed {seed}) in {timings["total_s"] / 60:.1f} min:
generation {timings["generate_s"]:.0f} s, training {timings["train_s"]:.0f} s ({steps_run} steps, the
first of them compiling the rollout step), evaluation {timings["evaluate_s"]:.0f} s, projection
{timings["project_s"]:.0f} s, plots and report {timings["report_s"]:.0f} s.
Benchmark: {len(tr)} train / {len(va)} val / {len(te)} test samples of the synthetic driving
benchmark (map-free: the road is seen only through a sensor-like BEV), cpu preset
(D={cfg.hidden_dim}, K={cfg.n_modes}, {cfg.future_steps} steps of {cfg.dt_s} s,
output head `{cfg.output_head}`), trained on a {max_minutes:g}-minute budget ({epochs_run} epochs; the
learning rate warms up over 5 % of the budget and follows a cosine to its end).

## Test split

{_table(results)}

SIPTraj mADE10 is **{abs(gain):.1f} % {"lower" if gain >= 0 else "higher"}** than constant velocity on this run.
`siptraj_projected`: infeasible modes projected onto the class limits by kinprior
with the observed history held fixed ({proj_info["succeeded"]} of {proj_info["projected"]} infeasible-after-history
modes, the first of them in test order, projected successfully in {proj_info["seconds"]} s;
{proj_info.get("infeasible", 0)} found infeasible by both solvers: no continuation of that
history stays within the limits, so the mode is kept as predicted).
Infeasible modes: share of predicted modes kinprior's strict audit rejects (hard class limits),
on their own, after the state the model was given (the three points its smoothed position,
velocity and acceleration imply, where the `bounded_rollout` head starts, so its modes pass both
by construction wherever that state is inside the rollout's invariant), and after the target's
last three smoothed history positions (which the smoother's velocity need not match). For reference the
ground truth itself: {100 * gt_feas["feasibility"]["infeasible_rate"]:.1f} % alone,
{100 * gt_feas["feasibility_junction"]["infeasible_rate"]:.1f} % after the observed history (the
junction of a true future with a *measured* history carries the tracker's noise: at 5 Hz a 4 cm
offset is a jerk of 40 m/s^3).

## By scenario (road kind / route)

| scenario | n | SIPTraj mADE10 | CV mADE10 | SIPTraj MR |
|---|---|---|---|---|
{scen_lines}

## Training

![training](training.png)

## Scenes

BEV under the target frame (cyan: road / curb / paint returns; red: occupancy now and 0.5 s, 1 s ago),
histories (yellow: target), ground truth (green), modes (orange, width by probability; a red x
marks a mode whose own motion the audit rejects).

"""
        + "\n".join(f"![{p}]({p})" for p in pics)
        + "\n"
    )
    (out / "report.md").write_text(report)
    (out / "results_full.json").write_text(
        json.dumps({"results": results, "projection": proj_info, "ground_truth": gt_feas, "timings": timings}, indent=1)
    )
    return metrics
