"""Property-based campaign (hypothesis) over kinprior's entry points, many examples each: the
properties and strategies of :mod:`tests.fuzz` (where they are documented; the test suite runs
them with a few examples each).

Run: ``nice -n 10 .venv/bin/python -m validation.fuzz_campaign --examples 10000`` (all entry
points, one process) or ``--entries audit project`` for some. Prints per entry point the cases,
the judged cases (an output checked, not an input rejected: :data:`tests.fuzz.JUDGED`), the
outcomes and the time; exits 1 when an entry's judged share is below
:data:`tests.fuzz.MIN_JUDGED_SHARE` (a property that saw only rejected input proves nothing).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from hypothesis import HealthCheck, settings

from tests.fuzz import DEADLINE, MIN_JUDGED_SHARE, TALLY, TimeUp, build, judged_cases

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
    cases = sum(counts.values())
    judged = judged_cases(entry, counts)
    return {
        "entry": entry,
        "cases": cases,
        "judged": judged,
        "judged_share": judged / cases if cases else 0.0,
        "enough_judged": cases > 0 and judged >= MIN_JUDGED_SHARE[entry] * cases,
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
    short = []
    for entry in args.entries:
        r = run(entry, args.examples, args.seed, args.time_limit_s)
        outcomes = ", ".join(f"{k} {v}" for k, v in r["outcomes"].items())
        print(
            f"{entry:<17} {r['cases']:>6} cases, 0 failures, {r['judged']:>6} judged ({100 * r['judged_share']:.0f} %, "
            f"at least {100 * MIN_JUDGED_SHARE[entry]:.0f} % wanted), {r['time_s']:7.1f} s ({outcomes})"
            + ("; stopped by the time limit" if r["stopped_by_time_limit"] else ""),
            flush=True,
        )
        if not r["enough_judged"]:
            short.append(entry)
    print(f"total {time.perf_counter() - total:.1f} s")
    if short:
        print(f"too few judged cases (the property mostly saw rejected input): {' '.join(short)}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
