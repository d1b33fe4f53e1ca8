"""The bounded rollout against kinprior's strict audit on random control sequences.

    .venv/bin/python -m validation.bounded_rollout                # 24,000 cases (about a minute)
    .venv/bin/python -m validation.bounded_rollout --n 1200       # a quick subset

The cases and their check are :mod:`tests.rollout_cases` (its docstring describes the family):
this script runs many of them, in float64 and float32, and prints the counts per class and step.
"""

from __future__ import annotations

import argparse
import time

import torch

from tests.rollout_cases import CLASSES, check_cases


def run(n_total: int, seed: int = 0, dtype=torch.float64) -> dict[tuple, dict]:
    """The family split evenly over classes x steps; per group the counts of :func:`check_cases`."""
    groups = [(c, dt, steps) for c in CLASSES for dt, steps in ((0.1, 50), (0.2, 30))]
    per = max(n_total // len(groups), 1)
    out = {}
    for i, (c, dt, steps) in enumerate(groups):
        done = {"n": 0, "infeasible": 0, "infeasible_after_prefix": 0, "nonfinite_grad": 0}
        for j, start in enumerate(range(0, per, 2000)):
            r = check_cases(min(2000, per - start), seed + 1000 * i + j, c, dt, steps, dtype)
            done = {k: done[k] + r[k] for k in done}
        out[(c, dt, steps)] = done
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=24000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for dtype in (torch.float64, torch.float32):
        t0 = time.time()
        res = run(args.n if dtype == torch.float64 else args.n // 4, args.seed, dtype)
        print(f"\n{str(dtype).split('.')[-1]} rollouts, judged by is_feasible in float64 ({time.time() - t0:.0f} s)")
        print("| class | dt (s) | steps | cases | infeasible alone | after implied prefix | non-finite gradients |")
        print("|---|---|---|---|---|---|---|")
        tot = {"n": 0, "infeasible": 0, "infeasible_after_prefix": 0, "nonfinite_grad": 0}
        for (c, dt, steps), r in res.items():
            print(
                f"| {c} | {dt} | {steps} | {r['n']} | {r['infeasible']} | {r['infeasible_after_prefix']} | "
                f"{r['nonfinite_grad']} |"
            )
            tot = {k: tot[k] + r[k] for k in tot}
        print(
            f"| all | | | {tot['n']} | {tot['infeasible']} | {tot['infeasible_after_prefix']} | "
            f"{tot['nonfinite_grad']} |"
        )


if __name__ == "__main__":
    main()
