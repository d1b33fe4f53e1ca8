"""``kinprior`` command line: a thin layer over :mod:`kinprior.smoothing.summary` and the readers.

Exit codes: 0 success, 2 bad input (one line on stderr naming the problem); ``project`` exits 1
when some projection failed (the output still holds every trajectory with its status).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kinprior.errors import KinpriorInputError

__all__ = ["main"]


def _build_parser() -> argparse.ArgumentParser:
    from kinprior.io.detect import INPUT_FORMATS

    parser = argparse.ArgumentParser(prog="kinprior", description="Kinematics from tracked positions.")
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("describe", help="smoothed states and the physics descriptor of every track")
    d.add_argument(
        "tracks",
        type=Path,
        help=(
            "tracker table (.csv/.parquet/.feather), AV2 scenario parquet, AV2 sensor log folder "
            "or KITTI label_02/<seq>.txt"
        ),
    )
    d.add_argument("--format", choices=("table", "json", "csv"), default="table", help="output format (default: table)")
    d.add_argument("--frame", choices=("world", "agent"), default="world", help="frame of the descriptor's vectors")
    d.add_argument("--input-format", choices=INPUT_FORMATS, default="auto", help="reader (default: by file name)")
    d.add_argument(
        "--class", dest="default_class", default="vehicle", help="class of tracks in a table without object_class"
    )
    d.add_argument(
        "--sort", action="store_true", help="sort each track's rows by time instead of rejecting decreasing timestamps"
    )
    d.add_argument("--out", type=Path, default=None, help="write to this file instead of stdout")
    d.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    d.add_argument(
        "--fit-noise",
        action="store_true",
        help="fit the smoother's noise per class to these tracks "
        "(maximum likelihood, kinprior.smoothing.fit_noise_by_class; printed on stderr) instead of the defaults",
    )

    def common(sp, optional=False):
        sp.add_argument(
            "predictions",
            type=Path,
            nargs="?" if optional else None,
            help="AV2 submission parquet, nuScenes prediction JSON, or a long table "
            "(track_id, mode, step, x_m, y_m[, probability]) as .csv/.parquet",
        )
        sp.add_argument("--dt", type=float, default=None, help="seconds per step (needed for a long table)")
        sp.add_argument(
            "--history",
            type=Path,
            default=None,
            help="tracks (any describe input): their last points prefix the predictions of the same track_id",
        )
        sp.add_argument(
            "--class", dest="default_class", default="vehicle", help="class of predictions without a history track"
        )

    a = sub.add_parser(
        "audit", help="judge predicted trajectories (or smoothed tracks, --tracks) against the class limits"
    )
    common(a, optional=True)
    a.add_argument(
        "--tracks",
        type=Path,
        default=None,
        help="instead of predictions: tracks (any describe input), smoothed "
        "and judged per track (a tracker QA check: an ID switch shows up as a teleport)",
    )
    a.add_argument(
        "--input-format", choices=INPUT_FORMATS, default="auto", help="reader of --tracks (default: by file name)"
    )
    a.add_argument(
        "--tolerance",
        choices=("strict", "measured"),
        default=None,
        help=(
            "strict (no tolerance; the default for predictions) "
            "or measured (5 cm in position, curvature above 1.5 m/s; the default for --tracks)"
        ),
    )
    a.add_argument("--format", choices=("table", "json", "csv"), default="table")
    a.add_argument("--plot", type=Path, default=None, help="write a PNG of the trajectories and profiles")
    a.add_argument("--out", type=Path, default=None, help="write to this file instead of stdout")
    pr = sub.add_parser("project", help="replace infeasible trajectories by the nearest feasible ones")
    common(pr)
    pr.add_argument("--out", type=Path, required=True, help="output long table (.csv or .parquet)")
    pr.add_argument("--workers", type=int, default=1, help="processes (2 uses both cores)")
    pr.add_argument("--no-progress", action="store_true")
    return parser


def _history_tracks(args: argparse.Namespace):
    if args.history is None:
        return None
    from kinprior.io.detect import read_tracks

    return read_tracks(args.history, default_class=args.default_class)


def _write_text(args: argparse.Namespace, text: str) -> None:
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    else:
        sys.stdout.write(text)


def _audit_tracks(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from kinprior.feasibility.review import audit_tracks
    from kinprior.io.detect import read_tracks

    for flag, value in (
        ("predictions", args.predictions),
        ("--history", args.history),
        ("--plot", args.plot),
        ("--dt", args.dt),
    ):
        if value is not None:
            raise KinpriorInputError(f"--tracks audits tracks alone; drop {flag}", flag.lstrip("-"))
    tracks = read_tracks(args.tracks, args.input_format, default_class=args.default_class)
    res = audit_tracks(tracks, args.tolerance or "measured")
    rows = [
        {
            "track_id": res.track_id[n],
            "object_class": res.object_class[n],
            "judged": bool(res.judged[n]),
            "feasible": bool(res.feasible[n]) if res.judged[n] else None,
            "strictly_feasible": bool(res.strictly_feasible[n]) if res.judged[n] else None,
            "worst": res.worst[n],
            "violated": res.violated[n],
            "projection_change_m": None if np.isnan(res.projection_change_m[n]) else float(res.projection_change_m[n]),
            "flags": res.flags[n],
        }
        for n in range(len(res.track_id))
    ]
    if args.format == "json":
        text = json.dumps({"tracks": rows, "summary": res.summary}, indent=1)
    elif args.format == "csv":
        lines = [
            "track_id,object_class,feasible,strictly_feasible,worst_quantity,worst_time_s,worst_value,worst_limit,violated,flags"
        ]
        for r in rows:
            w = r["worst"]
            verdict = ["" if r[k] is None else str(int(r[k])) for k in ("feasible", "strictly_feasible")]
            lines.append(
                f"{r['track_id']},{r['object_class']},{verdict[0]},{verdict[1]},{w.get('quantity', '')},"
                f"{w.get('time_s', float('nan')):.6f},{w.get('value', float('nan')):.6g},"
                f"{w.get('limit', float('nan')):.6g},"
                f"{';'.join(r['violated'])},{';'.join(r['flags'])}".replace("nan", "")
            )
        text = "\n".join(lines) + "\n"
    else:
        lines = [f"{'track_id':<24} {'class':<13} {'feasible':<8} worst (quantity time_s value/limit)"]
        for r in rows:
            w = r["worst"]
            verdict = "-" if r["feasible"] is None else str(r["feasible"])
            worst = f"{w['quantity']} {w['time_s']:.2f} {w['value']:.3g}/{w['limit']:.3g}" if w else "-"
            lines.append(
                f"{r['track_id'][:24]:<24} {r['object_class']:<13} {verdict:<8} {worst} {','.join(r['flags'])}"
            )
        sm = res.summary
        lines.append(
            f"{sm['tracks']} tracks, {sm['judged']} judged, "
            f"{sm['infeasible']} infeasible with tolerance {sm['tolerance']} "
            f"({sm['strictly_infeasible']} strictly); "
            + ", ".join(f"{q} {n}" for q, n in sm["violations_by_quantity"].items() if n)
        )
        text = "\n".join(lines) + "\n"
    _write_text(args, text)
    return 0


def _audit(args: argparse.Namespace) -> int:
    import json

    from kinprior.feasibility.review import audit_predictions
    from kinprior.io.predictions import read_predictions

    if args.tracks is not None:
        return _audit_tracks(args)
    if args.predictions is None:
        raise KinpriorInputError("audit needs PREDICTIONS (a file) or --tracks FILE", "predictions")
    preds = read_predictions(args.predictions, args.dt)
    res = audit_predictions(preds, _history_tracks(args), args.default_class, tolerance=args.tolerance or "strict")
    rows = [
        {
            "track_id": preds.track_id[m],
            "mode": int(preds.mode[m]),
            "scenario_id": preds.scenario_id[m],
            "object_class": res.object_class[m],
            "feasible": bool(res.feasible[m]),
            "worst": res.worst[m],
            "flags": res.flags[m],
        }
        for m in range(len(preds.track_id))
    ]
    if args.format == "json":
        text = json.dumps({"trajectories": rows, "summary": res.summary}, indent=1)
    elif args.format == "csv":
        lines = ["track_id,mode,object_class,feasible,worst_quantity,worst_step,worst_value,worst_limit,flags"]
        for r in rows:
            w = r["worst"]
            lines.append(
                f"{r['track_id']},{r['mode']},{r['object_class']},{int(r['feasible'])},{w['quantity']},{w['step']},"
                f"{w['value']:.6g},{w['limit']:.6g},{';'.join(r['flags'])}"
            )
        text = "\n".join(lines) + "\n"
    else:
        lines = [f"{'track_id':<24} {'mode':>4} {'class':<13} {'feasible':<8} worst (quantity step value/limit)"]
        for r in rows:
            w = r["worst"]
            lines.append(
                f"{r['track_id'][:24]:<24} {r['mode']:>4} {r['object_class']:<13} {str(r['feasible']):<8} "
                f"{w['quantity']} {w['step']} {w['value']:.3g}/{w['limit']:.3g} {','.join(r['flags'])}"
            )
        sm = res.summary
        lines.append(
            f"{sm['trajectories']} trajectories, {sm['infeasible']} infeasible ({100 * sm['infeasible_rate']:.1f} %); "
            + ", ".join(f"{q} {n}" for q, n in sm["violations_by_quantity"].items() if n)
        )
        text = "\n".join(lines) + "\n"
    if args.plot is not None:
        from kinprior.plots import plot_audit

        plot_audit(args.plot, preds.trajectories_m, res.reports, preds.dt_s)
    _write_text(args, text)
    return 0


def _project(args: argparse.Namespace) -> int:
    from kinprior.feasibility.review import project_predictions
    from kinprior.io.predictions import read_predictions, write_prediction_table

    if args.out.suffix.lower() not in (".csv", ".parquet"):
        raise KinpriorInputError(f"--out must end in .csv or .parquet, got {args.out.name}", "out")
    preds = read_predictions(args.predictions, args.dt)
    traj, cols = project_predictions(
        preds, _history_tracks(args), args.default_class, workers=args.workers, progress=not args.no_progress
    )
    write_prediction_table(args.out, preds, traj, cols)
    n_fail = int((~cols["success"]).sum())
    n_changed = int((cols["max_change_m"] > 0).sum())
    print(
        f"{len(preds.track_id)} trajectories: {n_changed} projected, {n_fail} failed; wrote {args.out}", file=sys.stderr
    )
    return 1 if n_fail else 0


def _describe(args: argparse.Namespace) -> int:
    from kinprior.io.detect import read_tracks
    from kinprior.smoothing.summary import describe_tracks, to_csv, to_json, to_table

    tracks = read_tracks(args.tracks, args.input_format, default_class=args.default_class, sort=args.sort)
    progress = not args.no_progress and len(tracks) > 2000
    noise = None
    if args.fit_noise:
        from kinprior.smoothing.kalman import fit_noise_by_class

        fitted = fit_noise_by_class(tracks)
        for cls, (nz, n) in fitted.items():
            print(
                f"kinprior: fitted noise {cls}: sigma_position {nz.sigma_position_m:.3f} m, "
                f"sigma_jerk {nz.sigma_jerk_mps3:.3f} m/s^3 ({n} tracks)",
                file=sys.stderr,
            )
        noise = {cls: nz for cls, (nz, _) in fitted.items()}
    results = describe_tracks(tracks, frame=args.frame, progress=progress, noise=noise)
    text = {"json": to_json, "csv": to_csv, "table": to_table}[args.format](results)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point. Returns the exit code (also used by ``python -m kinprior``)."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "describe":
            return _describe(args)
        if args.command == "audit":
            return _audit(args)
        if args.command == "project":
            return _project(args)
    except KinpriorInputError as exc:
        print(f"kinprior: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except (OSError, MemoryError) as exc:  # an output that cannot be written, a file too large for memory
        print(f"kinprior: error: {' '.join((str(exc) or type(exc).__name__).split())}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
