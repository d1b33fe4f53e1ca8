"""Why a bounded-rollout model's modes can fail the audit after the state it was given.

The ``bounded_rollout`` head is feasible by construction on its own, and after its initial state
when that state lies inside the rollout's invariant: speed at most ``V`` and acceleration at most
``r = safety * max_jerk * dt`` (:mod:`kinprior.dynamics.rollout`; vehicle at 10 Hz:
``r = 0.98 * 50 * 0.1 = 4.9 m/s^2``). A state accelerating harder than ``r`` is scaled into the
invariant first, so the rollout's first acceleration may lie up to ``|a_state| + r`` from the
state's, a junction jerk of up to ``(|a_state| + r) / dt``, beyond the class's ``max_jerk``.

This script scores a trained model's raw modes on a split with the strict audit after the state
(:func:`siptraj.evaluation.evaluate.state_prefix_of`, as ``siptraj eval`` does), tallies the
quantity and step at which each strictly infeasible mode fails worst, and splits the modes by
whether their sample's state acceleration is above ``r``: if the head's construction holds,
every failure is at the junction (step 0) and from a state outside the invariant. (The tally
checks the acceleration side of the invariant only; a state faster than ``V``, 49 m/s for a
vehicle, is outside too, and would be counted as inside here.)

Run::

    .venv/bin/python -m validation.bounded_after_state --data runs/select/data \\
        --model runs/ablations_av1_1core/bounded/seed0/model
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from kinprior.dynamics.rollout import rollout_bounds
from kinprior.feasibility.audit import QUANTITIES, audit
from kinprior.feasibility.tolerance import AFTER_STATE
from siptraj.data.dataset import load_split
from siptraj.evaluation.evaluate import predict, state_prefix_of
from siptraj.model.folder import load_inference


def tally(pred: np.ndarray, prefix: np.ndarray, accel: np.ndarray, classes: list[str], dt_s: float) -> dict:
    """Counts over (S, K, T, 2) modes after (S, 3, 2) state prefixes with (S,) state acceleration
    magnitudes (m/s^2): modes strictly infeasible / beyond the after-state tolerance, inside and
    outside the invariant, and the (quantity, step) where each strict failure is worst."""
    S, K = pred.shape[:2]
    out = {"modes": S * K, "samples": S, "outside_samples": 0, "strict": Counter(), "tolerant": Counter()}
    where: Counter = Counter()
    for cls in sorted(set(classes)):
        rows = np.array([i for i, c in enumerate(classes) if c == cls])
        r = rollout_bounds(cls, dt_s).jerk_step_mps2
        outside = accel[rows] > r
        out["outside_samples"] += int(outside.sum())
        pre = np.repeat(prefix[rows][:, None], K, axis=1)
        rep = audit(pred[rows], dt_s, cls, history_m=pre)
        bad = ~rep.strictly_feasible
        tol = np.zeros_like(bad)
        if bad.any():
            i, k = np.nonzero(bad)
            tol[i, k] = ~audit(pred[rows][i, k], dt_s, cls, history_m=pre[i, k], tolerance=AFTER_STATE).feasible
        side = np.repeat(outside[:, None], K, axis=1)
        for name, mask in (("strict", bad), ("tolerant", tol)):
            out[name]["outside"] += int((mask & side).sum())
            out[name]["inside"] += int((mask & ~side).sum())
        for q, step in zip(rep.worst_quantity[bad], rep.worst_step[bad]):
            where[(QUANTITIES[int(q)], int(step))] += 1
    out["worst"] = where
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--split", default="val")
    args = ap.parse_args(argv)
    model = load_inference(args.model)
    if model.config.decoder.output_head != "bounded_rollout":
        raise SystemExit(f"--model: expected a bounded_rollout head, got {model.config.decoder.output_head!r}")
    split = load_split(args.data, args.split, model.config.data)
    dt = model.config.data.dt_s
    rows = np.arange(len(split))
    pred, _ = predict(model, split, feasible=False)
    prefix = state_prefix_of(split, rows, dt)
    accel = np.linalg.norm(np.asarray(split.arrays["agent_hist"], np.float64)[:, 0, -1, 4:6], axis=-1)
    classes = [split.info[i]["agent_class"] for i in rows]
    t = tally(np.asarray(pred, np.float64), prefix, accel, classes, dt)
    print(f"{args.model} on {args.split}: {t['samples']} samples, {t['modes']} modes")
    print(f"  samples whose state accelerates harder than r (outside the invariant): {t['outside_samples']}")
    for name, label in (("strict", "strictly infeasible after the state"), ("tolerant", "beyond the tolerance")):
        c = t[name]
        n = c["inside"] + c["outside"]
        share = 100 * n / t["modes"]
        print(f"  {label}: {n} modes ({share:.2f} %), {c['outside']} from states outside, {c['inside']} inside")
    for (q, step), n in t["worst"].most_common():
        print(f"    worst at {q}, step {step}: {n} modes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
