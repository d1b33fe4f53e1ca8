"""How hard the Argoverse 1 training targets are, by object type.

Per ``object_type`` of an imported training split (AGENT, AV, OTHERS): the number of targets,
the ADE of the Argoverse constant-velocity baseline (:func:`siptraj.evaluation.baselines.constant_velocity_mean`,
the whole-history mean velocity), and the share whose last future position lies more than 2 m to
the side of the target's heading (``|y| > 2 m`` in the target frame: turns and lane changes).
The evaluation splits score the AGENT only; this says how it differs from the other targets.

Run (after ``siptraj import av1``, e.g. by ``bash scripts/av1.sh``):
``.venv/bin/python -m validation.av1_targets [--data runs/av1/data]``
"""

from __future__ import annotations

import argparse

import numpy as np

from siptraj.config import SIPTrajConfig
from siptraj.data.dataset import load_split
from siptraj.evaluation.baselines import constant_velocity_mean


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="runs/av1/data")
    parser.add_argument("--split", default="train")
    args = parser.parse_args(argv)
    cfg = SIPTrajConfig.preset("av1")
    split = load_split(args.data, args.split, cfg.data, verify=False)
    fut = np.asarray(split.arrays["fut"], dtype=np.float64)  # (S, T_f, 2), target frame
    cv, _ = constant_velocity_mean(split, 1, cfg.data.future_steps)
    ade = np.linalg.norm(cv[:, 0] - fut, axis=-1).mean(1)
    side = np.abs(fut[:, -1, 1]) > 2.0
    kinds = np.array([info.get("object_type", "?") for info in split.info])
    print("| object_type | targets | CV ADE (m) | end > 2 m to the side |")
    print("|---|---:|---:|---:|")
    for kind in sorted(set(kinds)):
        m = kinds == kind
        print(f"| {kind} | {m.sum()} | {ade[m].mean():.2f} | {100 * side[m].mean():.0f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
