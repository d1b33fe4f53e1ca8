"""The Argoverse 1 report: tables of ``siptraj eval --format json`` results, the per-city breakdown,
the training curve and plots of real validation scenes (history, ground truth, modes).

    siptraj av1-report --model runs/av1/model --data runs/av1/data --split val \\
        --metrics runs/av1/metrics_val.json --log runs/av1/log.csv --out runs/av1 \\
        [--extra "use_bev off=runs/av1/no_bev/metrics_val.json" ...]
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from siptraj.config import SIPTrajConfig
from siptraj.data.dataset import Split
from siptraj.evaluation.baselines import HEADLINE_KEYS

__all__ = [
    "city_section",
    "headline_section",
    "scenes_section",
    "training_section",
    "variants_section",
    "verdict_section",
    "write_av1_report",
]

PAPER_KEYS = ("mADE5", "mADE10", "mFDE1", "mFDE10", "MR")
VERDICT_KEYS = (
    "infeasible_rate",
    "strict_infeasible_rate_after_state",
    "infeasible_rate_after_state",
    "infeasible_rate_after_history",
    "projection_distance_median_m",
    "projection_distance_p90_m",
)


def _row(name: str, r: dict, keys) -> str:
    cells = []
    for k in keys:
        v = r.get(k, float("nan"))
        cells.append(f"{100 * v:.1f} %" if "infeasible_rate" in k or k in ("MR6", "MR") else f"{v:.3f}")
    return f"| {name} | " + " | ".join(cells) + " |"


def _table(results: dict[str, dict], keys) -> str:
    head = "| model | " + " | ".join(keys) + " |\n|---" + "|---" * len(keys) + "|"
    return head + "\n" + "\n".join(_row(n, r, keys) for n, r in results.items())


def headline_section(res: dict, split: str, cfg: SIPTrajConfig, command: str) -> list[str]:
    """The title, the command, the setting and the headline table with SIPTraj's gain over
    constant velocity (``res``: the JSON of ``siptraj eval --format json``)."""
    cv = res["constant_velocity"]["minADE6"]
    s = res["siptraj"]
    gain = 100 * (1 - s["minADE6"] / cv) if cv > 0 else float("nan")
    lines = [f"# SIPTraj on Argoverse 1 ({split} split)", ""]
    if command:
        lines += [f"Produced by `{command}`.", ""]
    return lines + [
        f"{s['n']} {split} scenarios (the AGENT of each, the Argoverse protocol), preset `{cfg.name}` "
        f"(D = {cfg.encoder.hidden_dim}, K = {cfg.decoder.n_modes}, {cfg.data.history_steps} history / "
        f"{cfg.data.future_steps} future frames, use_bev = {cfg.ablations.use_bev}).",
        "",
        "## Headline metrics",
        "",
        _table(res, HEADLINE_KEYS),
        "",
        f"SIPTraj's minADE6 is **{gain:.1f} %** below constant velocity's (goal: >= 55 %; minADE6 <= 1.2 m, "
        f"minFDE6 <= 2.4 m).",
        "",
        "minADE_k / minFDE_k: the k most probable modes, the FDE-best of them (its ADE is minADE, the Argoverse "
        "convention); MR6: that mode's final error > 2 m; brier-minFDE6 = minFDE6 + (1 - p)^2; "
        "infeasible_rate: share of modes kinprior's strict audit rejects on their own motion "
        "(`infeasible_rate_after_history`: after the target's last three smoothed positions).",
        "",
    ]


def verdict_section(res: dict, cfg: SIPTrajConfig) -> list[str]:
    """The verdicts' table, what each verdict means and the model's feasible output, then the
    paper's five metrics."""
    s = res["siptraj"]
    fo = s.get("feasible_output")
    counts = (
        f" ({fo.get('projected', 0)} modes projected, {fo.get('tracked', 0)} "
        f"tracked, of {fo.get('modes', 0)}; predict "
        f"{1000 * s.get('predict_seconds_per_scenario', float('nan')):.1f} ms per scenario)"
        if isinstance(fo, dict)
        else ""
    )
    return [
        "## Verdicts",
        "",
        _table(res, VERDICT_KEYS),
        "",
        "Strict alone; strictly and with kinprior's calibrated tolerance (`AFTER_STATE`) after the state the "
        "modes start from (the prefix the target's smoothed position, velocity and acceleration imply; for "
        "`ground_truth_smoothed` its own whole-track smoothed state); strict after the smoothed history's last "
        "three points; the projection distance (median, p90, m) of the modes that fail after the state. "
        f"`feasible_output` of this model: `{cfg.decoder.feasible_output}`" + counts + ".",
        "",
        "## The paper's five metrics (over the K modes)",
        "",
        _table(res, PAPER_KEYS + ("infeasible_rate_after_history",)),
        "",
    ]


def variants_section(res: dict, extra: dict[str, str | Path] | None) -> list[str]:
    """The headline table of this run and of the ``extra`` runs' eval JSONs that exist (none without)."""
    if not extra:
        return []
    others = {"SIPTraj (this run)": res["siptraj"]}
    for name, path in extra.items():
        p = Path(path)
        if p.exists():
            others[name] = json.loads(p.read_text())["siptraj"]
    return ["## Variants", "", _table(others, HEADLINE_KEYS), ""]


def city_section(res: dict) -> list[str]:
    """Every model's headline metrics per city."""
    lines = [
        "## By city",
        "",
        "| model | city | n | minADE6 | minFDE6 | MR6 | minADE1 | minFDE1 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in res.items():
        for city, c in r.get("by_city", {}).items():
            lines.append(
                f"| {name} | {city} | {c['n']} | {c['minADE6']:.3f} | {c['minFDE6']:.3f} | {100 * c['MR6']:.1f} % | "
                f"{c['minADE1']:.3f} | {c['minFDE1']:.3f} |"
            )
    lines.append("")
    return lines


def training_section(out: Path, log_csv: str | Path | None) -> list[str]:
    """The training curve (``out/training.png``) of ``log_csv``, where it exists."""
    if log_csv is None or not Path(log_csv).exists():
        return []
    from siptraj.evaluation.plots import plot_training

    plot_training(out / "training.png", log_csv)
    rows = list(open(log_csv))
    return ["## Training", "", f"{len(rows) - 1} epochs logged in `{log_csv}`.", "", "![training](training.png)", ""]


def scenes_section(out: Path, model, sp: Split, split: str, n_plots: int) -> list[str]:
    """``n_plots`` scenes of the split spread over it, each plotted with the model's modes to
    ``out/scene_<j>.png``."""
    from siptraj.evaluation.evaluate import predict
    from siptraj.evaluation.plots import plot_scene

    rows = np.linspace(0, len(sp) - 1, n_plots).astype(int)
    pred, prob = predict(model, sp, rows=rows)
    lines = [
        "## Real validation scenes",
        "",
        "Target frame (x along the AGENT's heading). Background: the track-derived BEV (cyan: where the scene's "
        "tracks drove in the observed 2 s and their direction; red: the others now, -0.5 s, -1 s). Yellow: the "
        "AGENT's smoothed history; white: other agents; green: ground truth; orange: the modes (width by "
        "probability).",
        "",
    ]
    for j, i in enumerate(rows):
        b = sp.batch([i])
        info = sp.info[i]
        name = f"scene_{j}.png"
        plot_scene(
            out / name,
            b.bev[0].numpy(),
            b.bev_from_target[0].numpy(),
            b.agent_hist[0, :, :, :2].numpy(),
            b.agent_mask[0].numpy(),
            b.fut[0].numpy(),
            pred[j],
            prob[j],
            title=f"{split} scenario {info['scenario_id']} ({info['city']})",
        )
        lines.append(f"![{name}]({name})")
    return lines


def write_av1_report(
    out_dir: str | Path,
    model_dir: str | Path,
    data_dir: str | Path,
    split: str,
    metrics_path: str | Path,
    log_csv: str | Path | None = None,
    extra: dict[str, str | Path] | None = None,
    n_plots: int = 6,
    command: str = "",
) -> Path:
    """Write ``out_dir/report.md`` and its PNGs; returns the report's path."""
    from siptraj.data.dataset import load_split
    from siptraj.model.folder import load_inference

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = json.loads(Path(metrics_path).read_text())
    model = load_inference(model_dir)
    cfg = model.config
    sp = load_split(data_dir, split, cfg.data)
    lines = headline_section(res, split, cfg, command) + verdict_section(res, cfg) + variants_section(res, extra)
    lines += city_section(res) + training_section(out, log_csv) + scenes_section(out, model, sp, split, n_plots)
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
