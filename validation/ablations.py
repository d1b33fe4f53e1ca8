"""The paper's ablation tables on the synthetic benchmark, every variant trained the same way.

    python -m validation.ablations --data out/demo/data --out out/ablations --train 3000 --epochs 5

Variants (config switches of ``SIPTrajConfig``): ``B3`` full model; ``A1`` A2S only (scene memory
pooled onto agents: s2a_rel and gsf off); ``A2`` + S2A/relations (gsf off); ``B1`` no physics
query; ``B2`` no physics losses; ``no_bev`` the map-free lower bound (the BEV unused). Same data,
seed, schedule and number of updates for each. Prints a markdown table (test split) with the
feasibility of the predicted modes.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from siptraj.bench.generate import generate_split
from siptraj.dataset import load_split
from siptraj.config import SIPTrajConfig
from siptraj.evaluate import constant_velocity, evaluate_predictions, predict
from siptraj.train import TrainConfig, train

VARIANTS = {
    "B3 (full)": {},
    "A1 (A2S only)": {"s2a_rel": False, "gsf": False},
    "A2 (A2S + S2A/Rel)": {"gsf": False},
    "B1 (no physics query)": {"physics_query": False},
    "B2 (no physics losses)": {"physics_losses": False},
    "no BEV": {"use_bev": False},
}


class _Head:
    """The first ``n`` rows of a split (same object interface for training)."""

    def __init__(self, split, n):
        self.split, self.n = split, min(n, len(split))
        self.arrays = {k: v[: self.n] for k, v in split.arrays.items()}
        self.info = split.info[: self.n]

    def __len__(self):
        return self.n

    def batch(self, rows):
        return self.split.batch(rows)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="out/ablations/data")
    ap.add_argument("--out", default="out/ablations")
    ap.add_argument("--train", type=int, default=3000)
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--only", nargs="*", help="variant name prefixes (default all)")
    args = ap.parse_args(argv)
    cfg0 = SIPTrajConfig.preset("cpu")
    data, out = Path(args.data), Path(args.out)
    for split, n in (("train", args.train), ("val", 200), ("test", 1000)):
        if not (data / split / "manifest.json").exists():
            generate_split(data, split, n, cfg0, seed=0)
    tr = _Head(load_split(data, "train", cfg0), args.train)
    te = load_split(data, "test", cfg0)
    cv = evaluate_predictions(*constant_velocity(te, cfg0.n_modes, cfg0.dt_s, cfg0.future_steps), te, cfg0.dt_s)
    rows = {"constant velocity": cv}
    for name, switches in VARIANTS.items():
        if args.only and not any(name.startswith(p) for p in args.only):
            continue
        cfg = replace(cfg0, **switches)
        run = out / name.split()[0].lower().replace("_", "")
        model = train(cfg, TrainConfig(epochs=args.epochs, seed=0), tr, run, resume=True, progress=False)
        rows[name] = evaluate_predictions(*predict(model, te), te, cfg.dt_s)
        print(name, json.dumps(rows[name]["all"]), flush=True)
    lines = [f"train {len(tr)} samples x {args.epochs} epochs, test {len(te)} samples", "",
             "| variant | mADE5 | mADE10 | mFDE1 | mFDE10 | MR | infeasible modes |", "|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        a = r["all"]
        lines.append(f"| {name} | {a['mADE5']:.3f} | {a['mADE10']:.3f} | {a['mFDE1']:.3f} | {a['mFDE10']:.3f} | "
                     f"{a['MR']:.3f} | {100 * r['feasibility']['infeasible_rate']:.1f} % |")
    text = "\n".join(lines)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablations.md").write_text(text + "\n")
    (out / "ablations.json").write_text(json.dumps({k: {"all": v["all"], "feasibility": v["feasibility"]}
                                                    for k, v in rows.items()}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
