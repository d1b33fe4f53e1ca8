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
    project_infeasible,
    validation_metrics,
)
from siptraj.training.train import TrainConfig, train

METRICS = ("mADE5", "mADE10", "mFDE1", "mFDE10", "MR")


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


def generate_missing(data: Path, cfg: SIPTrajConfig, sizes: dict[str, int], seed: int, workers: int, progress: bool):
    """Generate the splits of ``sizes`` (name -> samples) into ``data`` where they are missing."""
    for split, n in sizes.items():
        if not (data / split / "manifest.json").exists():
            generate_split(data, split, n, cfg.data, seed=seed, workers=workers, progress=progress)


def evaluate_test(model, te, cfg: SIPTrajConfig, timings: dict) -> tuple[dict, np.ndarray, np.ndarray, dict]:
    """SIPTraj and constant velocity on the test split, then SIPTraj's modes after projecting the
    infeasible ones: (results by model, predictions, probabilities, the projection's counts);
    ``timings`` receives ``evaluate_s`` and ``project_s``."""
    t2 = time.time()
    rows = np.arange(len(te))
    dt_s = cfg.data.dt_s
    pred, prob = predict(model, te)
    cv_pred, cv_prob = constant_velocity(te, cfg.decoder.n_modes, dt_s, cfg.data.future_steps)
    results = {
        "siptraj": evaluate_predictions(pred, prob, te, dt_s),
        "constant_velocity": evaluate_predictions(cv_pred, cv_prob, te, dt_s),
    }
    timings["evaluate_s"] = round(time.time() - t2, 1)
    t3 = time.time()
    proj, proj_info = project_infeasible(pred, prob, te, rows, dt_s)
    results["siptraj_projected"] = evaluate_predictions(proj, prob, te, dt_s)
    timings["project_s"] = round(time.time() - t3, 1)
    return results, pred, prob, proj_info


def headline(results: dict) -> dict:
    """Per model the paper's metrics and the three infeasible rates (``metrics.json``)."""
    return {
        name: {
            **{m: r["all"][m] for m in METRICS},
            "infeasible_rate": r["feasibility"]["infeasible_rate"],
            "infeasible_rate_after_state": r["verdicts"]["strict_infeasible_rate_after_state"],
            "infeasible_rate_after_history": r["feasibility_junction"]["infeasible_rate"],
        }
        for name, r in results.items()
    }


def plot_scenes(out: Path, te, pred: np.ndarray, prob: np.ndarray, dt_s: float) -> list[str]:
    """Six test scenes spread over the split with SIPTraj's modes (the infeasible ones marked),
    ``out/scene_<i>.png``; returns the file names."""
    from kinprior.feasibility.audit import is_feasible
    from siptraj.evaluation.plots import plot_scene

    pics = []
    for i in np.linspace(0, len(te) - 1, 6).astype(int):
        b = te.batch([i])
        cls = te.info[i]["agent_class"]
        infeas = ~is_feasible(pred[i], dt_s, cls, dtype=np.float64)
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
    return pics


def scenario_rows(results: dict) -> str:
    """The rows of the report's table by scenario: SIPTraj's and constant velocity's mADE10, SIPTraj's MR."""
    by_scn = results["siptraj"]["by_scenario"]
    cv_scn = results["constant_velocity"]["by_scenario"]
    return "\n".join(
        f"| {k} | {v['n']} | {v['mADE10']:.2f} | {cv_scn[k]['mADE10']:.2f} | {v['MR']:.3f} |" for k, v in by_scn.items()
    )


def report_text(
    out: Path,
    seed: int,
    cfg: SIPTrajConfig,
    splits: tuple,
    results: dict,
    proj_info: dict,
    gt_feas: dict,
    timings: dict,
    run_info: dict,
    pics: list[str],
) -> str:
    """The demo's ``report.md``; ``run_info``: ``epochs``, ``steps`` and ``max_minutes`` of the training."""
    tr, va, te = splits
    D, K, T_f, dt_s, head = (
        cfg.encoder.hidden_dim,
        cfg.decoder.n_modes,
        cfg.data.future_steps,
        cfg.data.dt_s,
        cfg.decoder.output_head,
    )
    epochs_run, steps_run, max_minutes = run_info["epochs"], run_info["steps"], run_info["max_minutes"]
    s, c = results["siptraj"]["all"]["mADE10"], results["constant_velocity"]["all"]["mADE10"]
    gain = 100 * (1 - s / c)
    scen_lines = scenario_rows(results)
    return (
        f"""# SIPTraj demo report

Produced by `python -m siptraj demo --out {out}` (seed {seed}) in {timings["total_s"] / 60:.1f} min:
generation {timings["generate_s"]:.0f} s, training {timings["train_s"]:.0f} s ({steps_run} steps, the
first of them compiling the rollout step), evaluation {timings["evaluate_s"]:.0f} s, projection
{timings["project_s"]:.0f} s, plots and report {timings["report_s"]:.0f} s.
Benchmark: {len(tr)} train / {len(va)} val / {len(te)} test samples of the synthetic driving
benchmark (map-free: the road is seen only through a sensor-like BEV), cpu preset
(D={D}, K={K}, {T_f} steps of {dt_s} s,
output head `{head}`), trained on a {max_minutes:g}-minute budget ({epochs_run} epochs; the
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


def run_demo(
    out_dir: str | Path,
    n_train: int = 6000,
    n_val: int = 400,
    n_test: int = 1000,
    epochs: int = 30,
    max_minutes: float = 6.5,
    seed: int = 0,
    workers: int = 2,
    progress: bool = True,
) -> dict:
    """Generate, train, evaluate, audit and project, write the report to ``out_dir``; the metrics."""
    from siptraj.evaluation.plots import plot_training

    t0 = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = SIPTrajConfig.preset("cpu")
    sizes = {"train": n_train, "val": n_val, "test": n_test}
    generate_missing(out / "data", cfg, sizes, seed, workers, progress)
    timings = {"generate_s": round(time.time() - t0, 1)}
    tr, va, te = (load_split(out / "data", s, cfg.data) for s in ("train", "val", "test"))
    # a time budget: the learning rate warms up and follows its cosine over max_minutes (the
    # schedule completes on any machine; epochs is only an upper bound), so the demo's length is
    # bounded and its result is the end of a schedule, not a cut through one
    # compile_rollout: the bounded rollout's step compiled once (under a minute, inside the budget),
    # then each step takes about half of the eager one (validation/step_time.py)
    tc = TrainConfig(epochs=epochs, seed=seed, max_minutes=max_minutes, timed_schedule=True, compile_rollout=True)
    t1 = time.time()
    model = train(cfg, tc, tr, out / "run", va, resume=True, progress=progress, validate=validation_metrics)
    timings["train_s"] = round(time.time() - t1, 1)
    results, pred, prob, proj_info = evaluate_test(model, te, cfg, timings)
    t4 = time.time()
    gt_feas = ground_truth_feasibility(te, cfg.data.dt_s)
    metrics = headline(results)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    plot_training(out / "training.png", out / "run" / "log.csv")
    pics = plot_scenes(out, te, pred, prob, cfg.data.dt_s)
    with open(out / "run" / "log.csv") as f:
        log = list(csv.DictReader(f))
    run_info = {"epochs": len(log), "steps": int(log[-1]["steps"]), "max_minutes": max_minutes}
    timings["report_s"] = round(time.time() - t4, 1)
    timings["total_s"] = round(time.time() - t0, 1)
    report = report_text(out, seed, cfg, (tr, va, te), results, proj_info, gt_feas, timings, run_info, pics)
    (out / "report.md").write_text(report)
    (out / "results_full.json").write_text(
        json.dumps({"results": results, "projection": proj_info, "ground_truth": gt_feas, "timings": timings}, indent=1)
    )
    return metrics
