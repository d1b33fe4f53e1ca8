"""``kinprior`` command line: a thin layer over :mod:`kinprior.describe` and the readers.

Exit codes: 0 success, 2 bad input (one line on stderr naming the problem).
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
    d.add_argument("tracks", type=Path, help="tracker table (.csv/.parquet/.feather), AV2 scenario parquet, AV2 sensor log folder or KITTI label_02/<seq>.txt")
    d.add_argument("--format", choices=("table", "json", "csv"), default="table", help="output format (default: table)")
    d.add_argument("--frame", choices=("world", "agent"), default="world", help="frame of the descriptor's vectors")
    d.add_argument("--input-format", choices=INPUT_FORMATS, default="auto", help="reader (default: by file name)")
    d.add_argument("--class", dest="default_class", default="vehicle", help="class of tracks in a table without object_class")
    d.add_argument("--sort", action="store_true", help="sort each track's rows by time instead of rejecting decreasing timestamps")
    d.add_argument("--out", type=Path, default=None, help="write to this file instead of stdout")
    d.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return parser


def _describe(args: argparse.Namespace) -> int:
    from kinprior.describe import describe_tracks, to_csv, to_json, to_table
    from kinprior.io.detect import read_tracks

    tracks = read_tracks(args.tracks, args.input_format, default_class=args.default_class, sort=args.sort)
    progress = not args.no_progress and len(tracks) > 2000
    results = describe_tracks(tracks, frame=args.frame, progress=progress)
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
    except KinpriorInputError as exc:
        print(f"kinprior: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    parser.error(f"unknown command {args.command}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
