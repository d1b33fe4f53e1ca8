"""Infeasible modes on Argoverse 1 by the three definitions: alone, after the smoothed history
(the prefix the model was given), after the measured (raw tracker) history.

For each model directory: its modes on a split (``siptraj.evaluation.evaluate.predict``), judged by
kinprior's strict audit (:func:`kinprior.feasibility.strict.is_feasible`, float64, the target's
class) on their own, after :func:`siptraj.evaluation.evaluate.smoothed_history_prefix`, and after the
target's last three raw positions (``target_history_raw_m.npy`` of the AV1 import); constant
velocity (the Argoverse definition) beside them.

Run: ``.venv/bin/python -m validation.av1_feasibility_rates --data runs/av1/data --models runs/av1/model ...``
"""

from __future__ import annotations

import argparse

import numpy as np

from kinprior.feasibility.strict import is_feasible
from siptraj.data.dataset import load_split
from siptraj.evaluation.baselines import constant_velocity_mean, raw_target_history
from siptraj.evaluation.evaluate import predict, smoothed_history_prefix
from siptraj.model.folder import load_inference


def rates(pred: np.ndarray, split, dt_s: float) -> tuple[float, float, float]:
    """(S, K, T, 2) modes -> shares infeasible alone, after the smoothed and after the raw history."""
    rows = np.arange(len(split))
    smooth = smoothed_history_prefix(split, rows, dt_s)
    raw = raw_target_history(split)[:, -3:]
    out = np.zeros((3, len(split)))
    for i in rows:
        cls = split.info[i]["agent_class"]
        out[0, i] = 1 - is_feasible(pred[i], dt_s, cls, dtype=np.float64).mean()
        out[1, i] = 1 - is_feasible(pred[i], dt_s, cls, smooth[i], dtype=np.float64).mean()
        out[2, i] = 1 - is_feasible(pred[i], dt_s, cls, raw[i], dtype=np.float64).mean()
    return tuple(float(x) for x in out.mean(axis=1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="runs/av1/data")
    parser.add_argument("--split", default="val")
    parser.add_argument("--models", nargs="+", required=True)
    args = parser.parse_args(argv)
    print("| model | infeasible alone | after the smoothed history | after the measured history |")
    print("|---|---|---|---|")
    split = None
    for path in args.models:
        model = load_inference(path)
        cfg = model.config
        split = load_split(args.data, args.split, cfg.data)
        pred, _ = predict(model, split)
        a, s, r = rates(pred, split, cfg.data.dt_s)
        name = f"{path} ({cfg.decoder.output_head}, use_bev {cfg.ablations.use_bev})"
        print(f"| {name} | {100 * a:.1f} % | {100 * s:.1f} % | {100 * r:.1f} % |")
    cv, _ = constant_velocity_mean(split, 1, cfg.data.future_steps)
    a, s, r = rates(cv, split, cfg.data.dt_s)
    print(f"| constant velocity (whole-history mean) | {100 * a:.1f} % | {100 * s:.1f} % | {100 * r:.1f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
