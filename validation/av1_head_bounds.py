"""Why the bounded head loses on real motion: what each output parametrisation can express.

On an imported Argoverse 1 split (the AGENTs of ``val``; ``siptraj import av1``), with the smoothed
ground truth of :func:`siptraj.evaluation.evaluate.smoothed_ground_truth` (each target's whole track smoothed
on the frame clock) and the raw ground truth:

(a) the share of smoothed futures the feasible set admits after their own state, strictly and with
    :data:`kinprior.feasibility.audit.AFTER_STATE`, and per limit the share exceeding it; beside
    it, the share whose accelerations stay within the ``bounded_rollout`` invariant ``|a| <= r``
    (``r = 0.98 j_max dt``, 4.9 m/s^2 for a vehicle at 10 Hz), the only ones it can reproduce;
(b) the expressivity bound of the ``bounded_rollout`` head: controls fitted to each raw future
    directly (Adam on the controls, ``--iterations``), the ADE of the best fit, from the state the
    head starts from (the smoothed history's state, :func:`siptraj.evaluation.evaluate.state_prefix_of`) and
    from the true state at frame 19 (the whole-track smoothing's); the same bound for the feasible
    set itself (the projection of the future after each state, :func:`kinprior.project`, vehicles);
    and the ADE of :func:`kinprior.track_rollout` following the future from the head's state;
(c) the same bound for the ``positions`` head: its modes lie in the span of the
    ``trajectory_basis`` cubic B-splines (the linear initialisation included), so the least-squares
    projection of each future onto that span is the best it can do.

Run (about 2 minutes on 2 cores)::

    .venv/bin/python -m validation.av1_head_bounds --data runs/av1/data [--split val] [--iterations 300]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from kinprior.dynamics.rollout import bounded_rollout, rollout_bounds, track_rollout
from kinprior.feasibility.audit import QUANTITIES, audit
from kinprior.feasibility.tolerance import AFTER_STATE
from kinprior.projection.project import project
from siptraj.config import SIPTrajConfig
from siptraj.data.dataset import load_split
from siptraj.evaluation.evaluate import smoothed_ground_truth, state_prefix_of
from siptraj.model.layers.basis import spline_projection


def ade(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(S, T, 2) x 2 -> (S,) mean displacement."""
    return np.linalg.norm(a - b, axis=-1).mean(-1)


def fit_controls(target: torch.Tensor, prefix: torch.Tensor, classes, dt: float, iterations: int) -> torch.Tensor:
    """(S, T, 2) targets, (S, 3, 2) start prefixes -> (S, T, 2) the rollout of controls fitted by
    Adam to minimise the mean squared distance (the best a control head can output, locally)."""
    u = torch.zeros_like(target, requires_grad=True)
    opt = torch.optim.Adam([u], lr=0.1)
    state = {"history_m": prefix}
    for _ in range(iterations):
        opt.zero_grad()
        y = bounded_rollout(u, state, dt, classes)
        loss = ((y - target) ** 2).sum(-1).mean(-1).sum()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return bounded_rollout(u, state, dt, classes)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--preset", default="av1")
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--limit", type=int, default=0, help="first N samples only (0: all)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cfg = SIPTrajConfig.preset(args.preset)
    sp = load_split(args.data, args.split, cfg.data)
    rows = np.arange(len(sp) if not args.limit else min(args.limit, len(sp)))
    dt = cfg.data.dt_s
    classes = [sp.info[i]["agent_class"] for i in rows]
    raw = np.asarray(sp.arrays["fut"])[rows].astype(np.float64)
    smooth_all, own_all = smoothed_ground_truth(sp, dt)
    smooth, own = smooth_all[rows], own_all[rows]
    head = state_prefix_of(sp, rows, dt)
    print(f"{len(rows)} targets of {args.data}/{args.split} ({', '.join(sorted(set(classes)))})\n")

    print("(a) smoothed futures after their own state")
    for cls in sorted(set(classes)):
        idx = np.array([i for i, c in enumerate(classes) if c == cls])
        strict = audit(smooth[idx], dt, cls, history_m=own[idx])
        tol = audit(smooth[idx], dt, cls, history_m=own[idx], tolerance=AFTER_STATE)
        r = rollout_bounds(cls, dt).jerk_step_mps2
        acc = np.abs(strict.values["total_acceleration"]).max(-1)
        print(
            f"  {cls}: {len(idx)}; admitted strictly {100 * strict.strictly_feasible.mean():.1f} %, with the "
            f"after-state tolerance {100 * tol.feasible.mean():.1f} %; |a| <= r = {r:.2f} m/s^2 throughout "
            f"(what bounded_rollout can reproduce) {100 * (acc <= r).mean():.1f} %"
        )
        print(
            "    exceeding, strictly: "
            + ", ".join(f"{q} {100 * strict.violated(q).mean():.1f} %" for q in QUANTITIES if strict.violated(q).any())
        )
    cls_list = classes
    S = spline_projection(cfg.data.future_steps, cfg.decoder.trajectory_basis or cfg.data.future_steps).double().numpy()
    for label, future in (("raw", raw), ("smoothed", smooth)):
        tgt = torch.tensor(future)
        print(f"\n(b) bounded_rollout, controls fitted to the {label} future ({args.iterations} Adam steps)")
        for name, pre in (
            ("from the head's state (smoothed history)", head),
            ("from the true state (whole track)", own),
        ):
            y = fit_controls(tgt, torch.tensor(pre), cls_list, dt, args.iterations).numpy()
            e = ade(y, future)
            print(f"  {name:<44} ADE mean {e.mean():.3f} m, median {np.median(e):.3f}, p90 {np.percentile(e, 90):.3f}")
        for name, pre in (
            ("the feasible set after the head's state", head),
            ("the feasible set after the true state", own),
        ):
            res = project(future, dt, "vehicle", pre, workers=1) if set(classes) == {"vehicle"} else None
            if res is not None:
                e = ade(np.where(res.success[:, None, None], res.trajectories_m, future), future)
                print(
                    f"  {name + ' (projection)':<44} ADE mean {e.mean():.3f} m, median {np.median(e):.3f}, "
                    f"p90 {np.percentile(e, 90):.3f} ({int(res.success.sum())} solved)"
                )
        tr = track_rollout(tgt, {"history_m": torch.tensor(head)}, dt, cls_list, pole=0.6).numpy()
        e = ade(tr, future)
        print(
            f"  {'track_rollout from the head state, no fit':<44} ADE mean {e.mean():.3f} m, median {np.median(e):.3f}"
        )
        fit = np.einsum("ts,nsc->ntc", S, future)
        e = ade(fit, future)
        print(
            f"(c) positions head: the span of {cfg.decoder.trajectory_basis} cubic B-splines, least squares to the "
            f"{label} future\n"
            f"  {'':<44} ADE mean {e.mean():.3f} m, median {np.median(e):.3f}, p90 {np.percentile(e, 90):.3f}"
        )
    fit_strict = np.mean([audit(fit[i], dt, classes[i], history_m=head[i]).strictly_feasible for i in range(len(rows))])
    print(f"  those fits strictly feasible after the head's state: {100 * fit_strict:.1f} %")
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
