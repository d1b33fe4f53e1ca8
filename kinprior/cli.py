"""``kinprior`` command line: a thin layer over :mod:`kinprior.workflows.describe` and the readers.

Exit codes: 0 success, 2 bad input (one line on stderr naming the problem); ``audit`` exits 1
when some trajectory (or judged track) is infeasible, as linters do (``--exit-zero``: 0 whenever
the input was read); ``project`` exits 1 when some projection failed (the output still holds
every trajectory with its status). Defaults the input did not settle (a class assumed, a ``--dt``
the file's own step overrides) are said once each on stderr, prefixed ``note:``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kinprior.core.errors import KinpriorInputError

__all__ = ["main"]


COLUMNS_HELP = "a tracker table's own column names for the standard ones, e.g. track_id=ID,timestamp_ms=t,x_m=X,y_m=Y"


#: ``kinprior project`` notes trajectories moved more than this: the miss-rate threshold of the
#: benchmarks (2 m), the distance at which a projected mode stops being the prediction it was.
PROJECT_WARN_CHANGE_M = 2.0


def _build_parser() -> argparse.ArgumentParser:
    from kinprior.io.detect import INPUT_FORMATS

    parser = argparse.ArgumentParser(prog="kinprior", description="Kinematics from tracked positions.")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_describe(sub, INPUT_FORMATS)
    _add_audit(sub, INPUT_FORMATS)
    _add_project(sub, INPUT_FORMATS)
    return parser


def _add_describe(sub, input_formats) -> None:
    """``kinprior describe TRACKS``: smoothed states and the descriptor."""
    d = sub.add_parser("describe", help="smoothed states and the physics descriptor of every track")
    d.add_argument(
        "tracks",
        type=Path,
        help=(
            "tracker table (.csv/.parquet/.feather), AV2 scenario parquet, AV2 sensor log folder, "
            "KITTI label .txt (any folder), ETH / UCY .txt (frame ped x y, or obsmat.txt) or INTERACTION track CSV"
        ),
    )
    d.add_argument("--format", choices=("table", "json", "csv"), default="table", help="output format (default: table)")
    d.add_argument("--frame", choices=("world", "agent"), default="world", help="frame of the descriptor's vectors")
    d.add_argument("--input-format", choices=input_formats, default="auto", help="reader (default: by file name)")
    d.add_argument(
        "--class", dest="default_class", default="vehicle", help="class of tracks in a table without object_class"
    )
    d.add_argument(
        "--sort", action="store_true", help="sort each track's rows by time instead of rejecting decreasing timestamps"
    )
    d.add_argument("--out", type=Path, default=None, help="write to this file instead of stdout")
    d.add_argument("--columns", default=None, help=COLUMNS_HELP)
    d.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    d.add_argument(
        "--fit-noise",
        action="store_true",
        help="fit the smoother's noise per class to these tracks "
        "(maximum likelihood, kinprior.smoothing.fit_noise_by_class; printed on stderr) instead of the defaults",
    )


def _add_common(sp, input_formats, optional: bool = False) -> None:
    """The arguments ``audit`` and ``project`` share: the predictions, their step and history."""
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
    sp.add_argument(
        "--input-format",
        choices=input_formats,
        default="auto",
        help="reader of --history (and of --tracks) (default: by file name)",
    )
    sp.add_argument("--columns", default=None, help=COLUMNS_HELP + " (of --history or --tracks)")


def _add_audit(sub, input_formats) -> None:
    """``kinprior audit [PREDICTIONS | --tracks TRACKS]``."""
    a = sub.add_parser(
        "audit", help="judge predicted trajectories (or smoothed tracks, --tracks) against the class limits"
    )
    _add_common(a, input_formats, optional=True)
    a.add_argument(
        "--tracks",
        type=Path,
        default=None,
        help="instead of predictions: tracks (any describe input), smoothed "
        "and judged per track (a tracker QA check: an ID switch shows up as a teleport)",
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
    a.add_argument(
        "--violations",
        action="store_true",
        help="list every violation (trajectory, limit, first and last step, worst value, limit, excess) "
        "instead of one row per trajectory",
    )
    a.add_argument("--exit-zero", action="store_true", help="exit 0 even when trajectories are infeasible")
    a.add_argument("--plot", type=Path, default=None, help="write a PNG of the trajectories and profiles")
    a.add_argument("--out", type=Path, default=None, help="write to this file instead of stdout")


def _add_project(sub, input_formats) -> None:
    """``kinprior project PREDICTIONS --out FILE``."""
    pr = sub.add_parser("project", help="replace infeasible trajectories by the nearest feasible ones")
    _add_common(pr, input_formats)
    pr.add_argument("--out", type=Path, required=True, help="output long table (.csv or .parquet)")
    pr.add_argument("--workers", type=int, default=1, help="processes (2 uses both cores)")
    pr.add_argument(
        "--warn-change-m",
        type=float,
        default=PROJECT_WARN_CHANGE_M,
        help=f"note on stderr when a trajectory moves more than this (default {PROJECT_WARN_CHANGE_M:g} m)",
    )
    pr.add_argument("--no-progress", action="store_true")


def _read_tracks(args: argparse.Namespace, path: Path, sort: bool = False):
    """Tracks from ``path`` with the command's --input-format, --class and --columns; the units
    check (kinprior.io.table.unit_warnings) said on stderr."""
    from kinprior.io.detect import read_tracks
    from kinprior.io.table import parse_column_mapping, unit_warnings

    columns = parse_column_mapping(args.columns) if args.columns else None
    tracks = read_tracks(path, args.input_format, default_class=args.default_class, sort=sort, columns=columns)
    for text in unit_warnings(tracks):
        _note(f"{path}: {text}")
    return tracks


def _history_tracks(args: argparse.Namespace):
    if args.history is None:
        return None
    return _read_tracks(args, args.history)


def _write_text(args: argparse.Namespace, text: str) -> None:
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    else:
        sys.stdout.write(text)


_NOTES: list[str] = []


def _note(text: str) -> None:
    """One line on stderr for a default the input did not settle, said when the command ends
    well (a command that fails on bad input says its one error line and nothing else)."""
    _NOTES.append(text)


def _verdict_code(args: argparse.Namespace, n_infeasible: int) -> int:
    return 0 if args.exit_zero or n_infeasible == 0 else 1


VIOLATION_COLUMNS = (
    "quantity",
    "limit",
    "first_step",
    "last_step",
    "steps",
    "worst_value",
    "limit_value",
    "excess",
)


def _violation_text(fmt: str, key_names: tuple[str, ...], rows: list[dict], by_limit: dict[str, int]) -> str:
    """``--violations`` output: one row per violation, ``key_names`` first (e.g. track_id, mode)."""
    import json

    if fmt == "json":
        return json.dumps({"violations": rows, "violations_by_limit": by_limit}, indent=1)
    cols = key_names + VIOLATION_COLUMNS
    if fmt == "csv":
        fmt_v = {float: lambda v: f"{v:.6g}"}
        lines = [",".join(cols)]
        lines += [",".join(fmt_v.get(type(r[c]), str)(r[c]) for c in cols) for r in rows]
        return "\n".join(lines) + "\n"
    lines = [" ".join(f"{c:<14}" if i < len(key_names) else c for i, c in enumerate(cols))]
    for r in rows:
        keys = " ".join(f"{str(r[c]):<14}" for c in key_names)
        lines.append(
            f"{keys} {r['quantity']} {r['limit']} {r['first_step']} {r['last_step']} {r['steps']} "
            f"{r['worst_value']:.4g} {r['limit_value']:.4g} {r['excess']:.4g}"
        )
    lines.append(f"{len(rows)} violations; by limit: " + (", ".join(f"{k} {n}" for k, n in by_limit.items()) or "none"))
    return "\n".join(lines) + "\n"


def _by_limit(rows: list[dict]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in rows:
        out[r["limit"]] = out.get(r["limit"], 0) + 1
    return out


def _audit_tracks(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from kinprior.workflows.track_review import audit_tracks

    for flag, value in (
        ("predictions", args.predictions),
        ("--history", args.history),
        ("--plot", args.plot),
        ("--dt", args.dt),
    ):
        if value is not None:
            raise KinpriorInputError(f"--tracks audits tracks alone; drop {flag}", flag.lstrip("-"))
    if args.violations:
        raise KinpriorInputError(
            "--violations lists the violations of predictions; with --tracks the 'violated' column "
            "(csv, json) names the quantities each track exceeds",
            "violations",
        )
    tracks = _read_tracks(args, args.tracks)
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
        # full ids; times relative to the earliest timestamp of the file (Unix seconds are unreadable)
        t0 = min((float(t.timestamps_s[0]) for t in tracks if len(t.timestamps_s)), default=0.0)
        w_id = max([8] + [len(r["track_id"]) for r in rows])
        lines = [f"{'track_id':<{w_id}} {'class':<13} {'feasible':<8} worst (quantity t_rel_s value/limit)"]
        for r in rows:
            w = r["worst"]
            verdict = "-" if r["feasible"] is None else str(r["feasible"])
            worst = f"{w['quantity']} {w['time_s'] - t0:.2f} {w['value']:.3g}/{w['limit']:.3g}" if w else "-"
            lines.append(f"{r['track_id']:<{w_id}} {r['object_class']:<13} {verdict:<8} {worst} {','.join(r['flags'])}")
        sm = res.summary
        lines.append(
            f"{sm['tracks']} tracks, {sm['judged']} judged, "
            f"{sm['infeasible']} infeasible with tolerance {sm['tolerance']} "
            f"({sm['strictly_infeasible']} strictly); t_rel_s from {t0:.3f} s; "
            + ", ".join(f"{q} {n}" for q, n in sm["violations_by_quantity"].items() if n)
        )
        text = "\n".join(lines) + "\n"
    _write_text(args, text)
    return _verdict_code(args, int(res.summary["infeasible"]))


def _audit(args: argparse.Namespace) -> int:
    from kinprior.io.predictions import read_predictions
    from kinprior.workflows.review import audit_predictions

    if args.tracks is not None:
        return _audit_tracks(args)
    if args.predictions is None:
        raise KinpriorInputError("audit needs PREDICTIONS (a file) or --tracks FILE", "predictions")
    preds = read_predictions(args.predictions, args.dt)
    if args.dt is not None and abs(args.dt - preds.dt_s) > 1e-12:
        _note(f"--dt {args.dt:g} ignored: {args.predictions} carries its own step ({preds.dt_s:g} s)")
    res = audit_predictions(preds, _history_tracks(args), args.default_class, tolerance=args.tolerance or "strict")
    _note_assumed_histories(args, res)
    n_bad = int((~res.feasible).sum())
    if args.violations:
        vrows = []
        for idx, rep in res.reports:
            for v in rep.violations():
                m = int(idx[v.pop("index")])
                vrows.append({"track_id": preds.track_id[m], "mode": int(preds.mode[m]), **v})
        vrows.sort(key=lambda r: (r["track_id"], r["mode"]))
        _write_text(args, _violation_text(args.format, ("track_id", "mode"), vrows, _by_limit(vrows)))
        return _verdict_code(args, n_bad)
    text = _audit_text(args.format, preds, res)
    if args.plot is not None:
        from kinprior.plots import plot_audit

        plot_audit(args.plot, preds.trajectories_m, res.reports, preds.dt_s)
    _write_text(args, text)
    return _verdict_code(args, n_bad)


def _note_assumed_histories(args: argparse.Namespace, res) -> None:
    """The note for trajectories judged without a history prefix, and why (no --history, or per reason)."""
    n_assumed = sum(h is None for h in res.history)
    if n_assumed:
        if args.history is None:
            why = f"no --history; judged as class {res.object_class[0]!r}, which --class sets"
        else:
            reasons = {
                "no_history": "no track of that id",
                "history_too_short": "fewer than 3 observed points",
                "history_dt_mismatch": "its last steps differ from dt by over 1 %",
            }
            counts = {}
            for fl in res.flags:
                for key in reasons:
                    if key in fl:
                        counts[key] = counts.get(key, 0) + 1
            why = "; ".join(f"{n}: {reasons[k]}" for k, n in counts.items())
        _note(f"{n_assumed} of {len(res.history)} trajectories judged without a history prefix ({why})")


def _audit_text(fmt: str, preds, res) -> str:
    """``audit``'s output, one row per trajectory, as json, csv or a table with a summary line."""
    import json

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
    if fmt == "json":
        return json.dumps({"trajectories": rows, "summary": res.summary}, indent=1)
    if fmt == "csv":
        lines = ["track_id,mode,object_class,feasible,worst_quantity,worst_step,worst_value,worst_limit,flags"]
        for r in rows:
            w = r["worst"]
            lines.append(
                f"{r['track_id']},{r['mode']},{r['object_class']},{int(r['feasible'])},{w['quantity']},{w['step']},"
                f"{w['value']:.6g},{w['limit']:.6g},{';'.join(r['flags'])}"
            )
        return "\n".join(lines) + "\n"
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
        + "trajectories exceeding each limit: "
        + (", ".join(f"{q} {n}" for q, n in sm["violations_by_limit"].items() if n) or "none")
    )
    return "\n".join(lines) + "\n"


def _project(args: argparse.Namespace) -> int:
    import numpy as np

    from kinprior.io.predictions import read_predictions, write_prediction_table
    from kinprior.workflows.review import project_predictions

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
    far = np.flatnonzero(cols["max_change_m"] > args.warn_change_m)
    if far.size:
        m = int(far[np.argmax(cols["max_change_m"][far])])
        _note(
            f"{far.size} trajectories moved more than {args.warn_change_m:g} m (the most: track {preds.track_id[m]!r} "
            f"mode {int(preds.mode[m])}, {cols['max_change_m'][m]:.2f} m): the nearest feasible trajectory is far "
            "from the prediction; the max_change_m column has each"
        )
    return 1 if n_fail else 0


def _describe(args: argparse.Namespace) -> int:
    from kinprior.workflows.describe import describe_tracks, to_csv, to_json, to_table

    tracks = _read_tracks(args, args.tracks, sort=args.sort)
    progress = not args.no_progress and len(tracks) > 2000
    noise = None
    if args.fit_noise:
        from kinprior.smoothing.fitting import fit_noise_by_class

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
    _NOTES.clear()
    try:
        run = {"describe": _describe, "audit": _audit, "project": _project}.get(args.command)
        if run is not None:
            code = run(args)
            for text in dict.fromkeys(_NOTES):  # each once, in order
                sys.stderr.write(f"note: {text}\n")
            return code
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
