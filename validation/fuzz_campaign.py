"""Property-based campaign (hypothesis) over kinprior's entry points, many examples each: the
properties and strategies of :mod:`tests.fuzz` (where they are documented; the test suite runs
them with a few examples each).

Run: ``nice -n 10 .venv/bin/python -m validation.fuzz_campaign --examples 10000`` (all entry
points, one process) or ``--entries audit project`` for some. Prints cases, outcomes and time
per entry point.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from hypothesis import HealthCheck, settings

from tests.fuzz import DEADLINE, TALLY, TimeUp, build

ENTRIES = ("readers", "describe", "audit", "project", "audit_api", "kinematics", "losses", "losses_nan_inputs")


def run(entry: str, examples: int, seed: int = 0, time_limit_s: float = math.inf) -> dict:
    """Run one entry point's property for ``examples`` cases (those generated after
    ``time_limit_s`` are not run); returns its tally and time."""
    from hypothesis import seed as hseed

    DEADLINE[entry] = time.perf_counter() + time_limit_s
    with tempfile.TemporaryDirectory() as tmp:
        t = build(entry, Path(tmp))
        t = settings(
            max_examples=examples,
            deadline=None,
            database=None,
            derandomize=False,
            suppress_health_check=list(HealthCheck),
        )(t)
        t = hseed(seed)(t)
        start = time.perf_counter()
        stopped = False
        try:
            t()
        except TimeUp:
            stopped = True
        elapsed = time.perf_counter() - start
    counts = TALLY.counts.get(entry, {})
    return {
        "entry": entry,
        "cases": sum(counts.values()),
        "outcomes": dict(sorted(counts.items())),
        "time_s": elapsed,
        "stopped_by_time_limit": stopped,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=10000)
    parser.add_argument("--entries", nargs="*", default=list(ENTRIES), choices=ENTRIES)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-limit-s", type=float, default=math.inf, help="per entry point; later cases are not run")
    args = parser.parse_args()
    import warnings

    warnings.simplefilter("error", RuntimeWarning)  # a numpy overflow / invalid value is a failure
    total = time.perf_counter()
    for entry in args.entries:
        r = run(entry, args.examples, args.seed, args.time_limit_s)
        outcomes = ", ".join(f"{k} {v}" for k, v in r["outcomes"].items())
        print(
            f"{entry:<17} {r['cases']:>6} cases, 0 failures, {r['time_s']:7.1f} s ({outcomes})"
            + ("; stopped by the time limit" if r["stopped_by_time_limit"] else ""),
            flush=True,
        )
    print(f"total {time.perf_counter() - total:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
