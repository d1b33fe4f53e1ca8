"""The paper's ablation tables on the synthetic benchmark, every variant trained the same way.

    python -m validation.ablations --data out/demo/data --out out/ablations --train 3000 --epochs 5

Variants (config switches of ``SIPTrajConfig``): ``B3`` full model; ``A1`` A2S only (scene memory
pooled onto agents: s2a_rel and gsf off); ``A2`` + S2A/relations (gsf off); ``B1`` no physics
query; ``B2`` no physics losses; ``no_bev`` the map-free lower bound (the BEV unused); ``R3`` the
``bounded_rollout`` output head with the physics losses, ``R2`` without them (B1-B3, A1, A2 and
no BEV use the ``positions`` head). Same data, seed, schedule and number of updates for each.
With ``--project N`` also ``B3 + projection``: B3's first N modes that are infeasible after the
smoothed history projected onto the class limits by kinprior. Prints a markdown table (test
split) with mADE10, mFDE1, minADE6 and the infeasible share of the predicted modes, alone and
after the smoothed history (the three points the model was given).

    python -m validation.ablations --data out/demo/data --out out/heads --only B2 B3 R2 R3 --project 400
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from siptraj.config import SIPTrajConfig
from siptraj.data.bench.generate import generate_split
from siptraj.data.dataset import load_split
from siptraj.evaluation.evaluate import constant_velocity, evaluate_predictions, predict
from siptraj.training.train import TrainConfig, train

POS = {"output_head": "positions"}
VARIANTS = {
    "B3 (full)": {**POS},
    "A1 (A2S only)": {**POS, "s2a_rel": False, "gsf": False},
    "A2 (A2S + S2A/Rel)": {**POS, "gsf": False},
    "B1 (no physics query)": {**POS, "physics_query": False},
    "B2 (no physics losses)": {**POS, "physics_losses": False},
    "no BEV": {**POS, "use_bev": False},
    "R3 (bounded rollout)": {"output_head": "bounded_rollout"},
    "R2 (bounded rollout, no physics losses)": {"output_head": "bounded_rollout", "physics_losses": False},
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
    ap.add_argument("--threads", type=int, default=2, help="torch threads (1 on a loaded machine)")
    ap.add_argument("--project", type=int, default=0, help="with B3: also project its first N infeasible modes")
    args = ap.parse_args(argv)
    cfg0 = SIPTrajConfig.preset("cpu")
    data, out = Path(args.data), Path(args.out)
    for split, n in (("train", args.train), ("val", 200), ("test", 1000)):
        if not (data / split / "manifest.json").exists():
            generate_split(data, split, n, cfg0.data, seed=0)
    tr = _Head(load_split(data, "train", cfg0.data), args.train)
    te = load_split(data, "test", cfg0.data)
    cv = evaluate_predictions(
        *constant_velocity(te, cfg0.decoder.n_modes, cfg0.data.dt_s, cfg0.data.future_steps), te, cfg0.data.dt_s
    )
    rows = {"constant velocity": cv}
    names = list(VARIANTS)
    if args.only:  # in the order given
        names = [n for p in args.only for n in VARIANTS if n.startswith(p)]
    for name in names:
        switches = VARIANTS[name]
        cfg = cfg0.replace(**switches)
        run = out / name.split()[0].lower().replace("_", "")
        model = train(
            cfg, TrainConfig(epochs=args.epochs, seed=0, threads=args.threads), tr, run, resume=True, progress=False
        )
        pred, prob = predict(model, te)
        rows[name] = evaluate_predictions(pred, prob, te, cfg.data.dt_s)
        print(name, json.dumps(rows[name]["all"]), flush=True)
        if name.startswith("B3") and args.project:
            from siptraj.evaluation.evaluate import project_infeasible

            proj, info = project_infeasible(pred, prob, te, np.arange(len(te)), cfg.data.dt_s, args.project)
            rows["B3 + projection"] = evaluate_predictions(proj, prob, te, cfg.data.dt_s)
            print("B3 + projection", json.dumps(info), flush=True)
        _write(rows, out, len(tr), args.epochs, len(te))  # after every variant: a killed run keeps its rows
    print(_write(rows, out, len(tr), args.epochs, len(te)))


def _write(rows: dict, out: Path, n_train: int, epochs: int, n_test: int) -> str:
    """The markdown table and the JSON of every row so far, written to ``out``; returns the table."""
    lines = [
        f"train {n_train} samples x {epochs} epochs, test {n_test} samples",
        "",
        "| variant | mADE5 | mADE10 | mFDE1 | mFDE10 | MR | minADE6 | infeasible modes | after the smoothed history |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        a = r["all"]
        lines.append(
            f"| {name} | {a['mADE5']:.3f} | {a['mADE10']:.3f} | {a['mFDE1']:.3f} | {a['mFDE10']:.3f} | "
            f"{a['MR']:.3f} | {r['av2']['minADE']:.3f} | {100 * r['feasibility']['infeasible_rate']:.1f} % | "
            f"{100 * r['feasibility_junction']['infeasible_rate']:.1f} % |"
        )
    text = "\n".join(lines)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablations.md").write_text(text + "\n")
    (out / "ablations.json").write_text(
        json.dumps(
            {
                k: {
                    "all": v["all"],
                    "av2": v.get("av2"),
                    "feasibility": v["feasibility"],
                    "feasibility_junction": v["feasibility_junction"],
                }
                for k, v in rows.items()
            },
            indent=1,
        )
    )
    return text


if __name__ == "__main__":
    main()
