"""Before/after snapshot of every public output (``tests/snapshot.py``), for refactors that must
change no bit.

    python -m validation.snapshot --write tests/fixtures/snapshot.json   # record today's outputs
    python -m validation.snapshot --compare 2ebfebd                      # that commit vs the tree
    python -m validation.snapshot --against tests/fixtures/snapshot.json # a stored record vs the tree

``--compare REV`` checks REV out in a temporary git worktree, runs ``tests/snapshot.py`` of this
tree there (the entry points it calls are public and kept), then here, and lists every array that
differs in any bit (SHA-256 of its bytes); exit 1 if one does. ``--parts`` picks parts
(``kinprior tracks model cli``; default all).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from tests import snapshot

ROOT = Path(__file__).resolve().parents[1]


def _run_at(code_root: Path, out_file: Path, scratch: Path, parts: list[str]) -> dict[str, dict]:
    """The fingerprints of the snapshot with ``code_root``'s packages, in a child process (the
    snapshot module is loaded from its file: tests/ on the path would shadow the packages with
    its kinprior/ and siptraj/ folders)."""
    env = dict(os.environ, PYTHONPATH=str(code_root), OMP_NUM_THREADS="1")
    prog = (
        "import sys, json, importlib.util; sys.path.insert(0, '.'); "
        "spec = importlib.util.spec_from_file_location('snapshot', sys.argv[1]); "
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); "
        "snap = m.compute_snapshot(sys.argv[3], tuple(sys.argv[4:])); "
        "open(sys.argv[2], 'w').write(json.dumps(m.fingerprints(snap), indent=0))"
    )
    cmd = [sys.executable, "-c", prog, str(ROOT / "tests" / "snapshot.py"), str(out_file), str(scratch), *parts]
    subprocess.check_call(cmd, env=env, cwd=code_root)
    return json.loads(out_file.read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", help="write the tree's fingerprints to this JSON")
    ap.add_argument("--compare", help="a git revision to compare the tree with, bit for bit")
    ap.add_argument("--against", help="stored fingerprints (JSON) to compare the tree with, bit for bit")
    ap.add_argument("--parts", nargs="+", default=list(snapshot.PARTS), choices=list(snapshot.PARTS))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        now = _run_at(ROOT, tmp / "now.json", tmp / "scratch_now", args.parts)
        if args.write:
            Path(args.write).write_text(json.dumps(now, indent=0) + "\n")
            print(f"wrote {args.write}: {len(now)} arrays")
        if args.compare:
            tree = tmp / "before"
            subprocess.check_call(["git", "worktree", "add", "--detach", str(tree), args.compare], cwd=ROOT)
            try:
                before = _run_at(tree, tmp / "before.json", tmp / "scratch_before", args.parts)
            finally:
                subprocess.call(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT)
        elif args.against:
            before = json.loads(Path(args.against).read_text())
        else:
            return 0
        bad = snapshot.differences(before, now)
        new = sorted(set(now) - set(before))
        print(f"{len(before)} arrays before, {len(now)} now ({len(new)} new); {len(bad)} differ in a bit")
        for line in bad[:50]:
            print("  " + line)
        return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
