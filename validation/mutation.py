"""Mutation testing of the core: plausible one-token bugs planted in the code, and whether the tests
catch them.

    .venv/bin/python -m validation.mutation --mutants 80 --seed 0          # a random sample
    .venv/bin/python -m validation.mutation --list                         # the mutation points only

An AST mutator of our own (mutmut and cosmic-ray rewrite the working tree and know nothing of our
test layout): every mutation point of the target modules (:data:`TARGETS`) is one of

* a comparison flipped at its boundary or negated (``<`` -> ``<=``, ``>=`` -> ``>``, ``==`` -> ``!=``),
* an arithmetic operator swapped (``+`` <-> ``-``, ``*`` <-> ``/``, ``**`` -> ``*``),
* a unary minus dropped, ``and`` <-> ``or``, ``min`` <-> ``max``, ``True`` <-> ``False``,
* a numeric constant changed (``0`` -> ``1``, ``1`` -> ``2``, ``c`` -> ``2 c`` otherwise).

Docstrings, ``__all__``, type annotations and error messages are not mutated. ``--mutants N``
draws N points at random (``--seed``) and, for each, writes the mutated module (``ast.unparse``)
into a git worktree of HEAD, runs that module's tests (:data:`TARGETS`, ``pytest -x``) there and
calls the mutant *killed* if a test fails or the run passes its time limit (3 x the unmutated run
+ 60 s), *survived* otherwise. The unmutated, unparsed modules are checked first (they must pass).
Prints the score (killed / run) and every survivor (file, line, mutation); ``--out`` writes them as
JSON, with the commit. ``--rerun FILE`` runs an earlier run's survivors again, found by file,
mutation and the text of their line, so edits elsewhere do not move them; one whose line has
changed is reported as gone. An equivalent mutant (one that changes no behaviour) counts as a survivor: the score is a
lower bound.
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: module glob -> the pytest arguments of the tests that guard it (run with -x); the compiled
#: rollout's test is left out (each mutant would recompile the step: a minute, for a check of
#: compiled against eager that the eager tests already pin down)
TARGETS: dict[str, tuple[str, ...]] = {
    "kinprior/feasibility/*.py": (
        "tests/kinprior/feasibility",
        "tests/kinprior/core/test_class_limits.py",
        "tests/kinprior/constraints",
    ),
    "kinprior/constraints/*.py": (
        "tests/kinprior/constraints",
        "tests/kinprior/feasibility",
        "tests/kinprior/core/test_class_limits.py",
        "tests/kinprior/test_losses.py",
    ),
    "kinprior/kinematics/*.py": (
        "tests/kinprior/kinematics",
        "tests/kinprior/feasibility",
        "tests/kinprior/constraints",
    ),
    "kinprior/dynamics/rollout*.py": ("tests/kinprior/dynamics", "-k", "not compiled_rollout_step"),
    "siptraj/evaluation/metrics.py": ("tests/siptraj/evaluation",),
}

_CMP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq}
_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.Pow: ast.Mult}


@dataclass(frozen=True)
class Mutation:
    """One mutation point: the file, the index of the node in ``ast.walk`` order, what changes."""

    path: str
    node_index: int
    line: int
    what: str
    #: the text of the mutated line (stripped): what ``--rerun`` finds the point by after edits
    context: str = ""


def _skipped_nodes(tree: ast.AST) -> set[int]:
    """ids of nodes never mutated: docstrings, annotations, ``__all__``, raise statements' messages."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        first = body[0] if isinstance(body, list) and body else None
        if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
            skip |= {id(n) for n in ast.walk(body[0])}
        for ann in (getattr(node, "annotation", None), getattr(node, "returns", None)):
            if ann is not None:
                skip |= {id(n) for n in ast.walk(ann)}
        if isinstance(node, ast.Raise) or (
            isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets)
        ):
            skip |= {id(n) for n in ast.walk(node)}
    return skip


def _describe(node: ast.AST) -> list[str]:
    """The mutations possible at one node (an empty list: none)."""
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _CMP:
        return [f"{type(node.ops[0]).__name__} -> {_CMP[type(node.ops[0])].__name__}"]
    if isinstance(node, ast.BinOp) and type(node.op) in _BIN:
        return [f"{type(node.op).__name__} -> {_BIN[type(node.op)].__name__}"]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return ["drop unary minus"]
    if isinstance(node, ast.BoolOp):
        return ["And -> Or" if isinstance(node.op, ast.And) else "Or -> And"]
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("min", "max"):
        return [f"{node.func.id} -> {'max' if node.func.id == 'min' else 'min'}"]
    if isinstance(node, ast.Attribute) and node.attr in ("minimum", "maximum", "amin", "amax"):
        return [f".{node.attr} swapped"]
    if isinstance(node, ast.Constant) and type(node.value) is bool:
        return [f"{node.value} -> {not node.value}"]
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        return [f"constant {node.value!r} changed"]
    return []


def _apply(node: ast.AST) -> None:
    """Mutate ``node`` in place (the mutation :func:`_describe` names)."""
    swap = {"minimum": "maximum", "maximum": "minimum", "amin": "amax", "amax": "amin"}
    if isinstance(node, ast.Compare):
        node.ops = [_CMP[type(node.ops[0])]()]
    elif isinstance(node, ast.BinOp):
        node.op = _BIN[type(node.op)]()
    elif isinstance(node, ast.UnaryOp):
        node.op = ast.UAdd()
    elif isinstance(node, ast.BoolOp):
        node.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
    elif isinstance(node, ast.Call):
        node.func.id = "max" if node.func.id == "min" else "min"
    elif isinstance(node, ast.Attribute):
        node.attr = swap[node.attr]
    elif isinstance(node, ast.Constant) and type(node.value) is bool:
        node.value = not node.value
    elif isinstance(node, ast.Constant):
        v = node.value
        node.value = 1 if v == 0 else (2 if v == 1 else v * 2)


def mutation_points(path: Path) -> list[Mutation]:
    """Every mutation point of one module."""
    source = path.read_text()
    tree = ast.parse(source)
    lines = source.splitlines()
    skip = _skipped_nodes(tree)
    rel = path.relative_to(ROOT).as_posix()
    out = []
    for i, node in enumerate(ast.walk(tree)):
        if id(node) in skip:
            continue
        line = getattr(node, "lineno", 0)
        for what in _describe(node):
            out.append(Mutation(rel, i, line, what, lines[line - 1].strip() if line else ""))
    return out


def rerun_points(points: list[Mutation], earlier: dict) -> tuple[list[Mutation], list[dict]]:
    """The survivors of an earlier run (its ``--out`` JSON) among today's points, found by file,
    mutation and the text of their line (the nearest node index where several match), so that
    edits elsewhere in a module do not move them; a survivor whose line no longer exists is
    returned apart, as gone. Runs written before the line text was recorded are read at the
    commit they name (``git show``)."""
    rev = earlier.get("commit")
    picks, gone, used = [], [], set()
    for r in earlier["results"]:
        if r["killed"]:
            continue
        context = r.get("context")
        if context is None:
            if not rev:
                raise SystemExit("--rerun: this run records neither its lines nor its commit; give --rerun-at REV")
            old = subprocess.run(["git", "show", f"{rev}:{r['path']}"], cwd=ROOT, capture_output=True, text=True)
            text = old.stdout.splitlines()
            if old.returncode != 0 or not 0 < r["line"] <= len(text):
                raise SystemExit(f"--rerun: cannot read {r['path']}:{r['line']} at {rev} ({old.stderr.strip()})")
            context = text[r["line"] - 1].strip()
        same = [m for m in points if (m.path, m.what, m.context) == (r["path"], r["what"], context) and m not in used]
        if not same:
            gone.append(r)
            continue
        m = min(same, key=lambda m: abs(m.node_index - r["node_index"]))
        used.add(m)
        picks.append(m)
    return picks, gone


def mutated_source(source: str, m: Mutation | None) -> str:
    """The module's source after mutation ``m`` (None: unmutated, but unparsed the same way)."""
    tree = ast.parse(source)
    if m is not None:
        tree = copy.deepcopy(tree)
        _apply(list(ast.walk(tree))[m.node_index])
    return ast.unparse(tree) + "\n"


def tests_for(rel: str) -> tuple[str, ...]:
    """The tests of :data:`TARGETS` guarding a module."""
    for pattern, tests in TARGETS.items():
        if Path(rel).match(pattern):
            return tests
    raise KeyError(rel)


def run_tests(tree: Path, tests: tuple[str, ...], timeout_s: float) -> tuple[str, float]:
    """('passed' | 'failed' | 'timeout', seconds) of ``pytest -x`` on ``tests`` in ``tree``."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    t0 = time.perf_counter()
    try:
        rc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, timeout=timeout_s).returncode
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t0
    return ("passed" if rc == 0 else "failed"), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutants", type=int, default=60, help="mutation points drawn at random")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--list", action="store_true", help="count the mutation points per module and exit")
    ap.add_argument("--out", help="write the results (every mutant and its outcome) as JSON here")
    ap.add_argument(
        "--rerun",
        help="the JSON of an earlier run (--out): run its survivors again, found by the text of their line",
    )
    ap.add_argument("--rerun-at", help="the commit an earlier run without a recorded commit mutated (its lines)")
    args = ap.parse_args(argv)
    modules = sorted({p for pattern in TARGETS for p in ROOT.glob(pattern) if p.name != "__init__.py"})
    points = [m for p in modules for m in mutation_points(p)]
    if args.list:
        for p in modules:
            n = sum(m.path == p.relative_to(ROOT).as_posix() for m in points)
            print(f"{p.relative_to(ROOT)}: {n} mutation points")
        print(f"total {len(points)}")
        return 0
    picks = random.Random(args.seed).sample(points, min(args.mutants, len(points)))
    gone: list[dict] = []
    if args.rerun:
        earlier = json.loads(Path(args.rerun).read_text())
        if args.rerun_at:
            earlier["commit"] = args.rerun_at
        picks, gone = rerun_points(points, earlier)
        for r in gone:
            print(f"gone (its line changed since): {r['path']}:{r['line']} {r['what']}")
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        add = ["git", "worktree", "add", "--detach", str(tree), "HEAD"]
        subprocess.check_call(add, cwd=ROOT, stdout=subprocess.DEVNULL)
        try:
            return _run(tree, modules, picks, args, gone)
        finally:
            subprocess.call(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT)


def _run(tree: Path, modules: list[Path], picks: list[Mutation], args, gone: list[dict]) -> int:
    """Baseline (every target unparsed, tests pass), then each mutant in turn."""
    originals = {p.relative_to(ROOT).as_posix(): p.read_text() for p in modules}
    for rel, src in originals.items():
        (tree / rel).write_text(mutated_source(src, None))
    base: dict[tuple[str, ...], float] = {}
    for tests in sorted({tests_for(m.path) for m in picks}):
        outcome, secs = run_tests(tree, tests, 1800)
        if outcome != "passed":
            print(f"the unmutated (unparsed) modules fail {' '.join(tests)}: fix that first")
            return 2
        base[tests] = secs
        print(f"baseline {' '.join(tests)}: passed in {secs:.0f} s", flush=True)
    results = []
    for i, m in enumerate(picks, 1):
        target = tree / m.path
        target.write_text(mutated_source(originals[m.path], m))
        tests = tests_for(m.path)
        outcome, secs = run_tests(tree, tests, 3 * base[tests] + 60)
        target.write_text(mutated_source(originals[m.path], None))
        killed = outcome != "passed"
        results.append({**m.__dict__, "outcome": outcome, "killed": killed, "seconds": round(secs, 1)})
        verdict = "killed" if killed else "SURVIVED"
        print(f"[{i}/{len(picks)}] {m.path}:{m.line} {m.what}: {verdict} ({outcome})", flush=True)
    killed = sum(r["killed"] for r in results)
    print(f"\nscore: {killed}/{len(results)} killed ({100 * killed / max(len(results), 1):.0f} %)")
    for r in results:
        if not r["killed"]:
            print(f"  survived: {r['path']}:{r['line']} {r['what']}")
    if args.out:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        status = ["git", "status", "--porcelain", "--", *sorted({r["path"] for r in results})]
        dirty = bool(subprocess.run(status, cwd=ROOT, capture_output=True, text=True).stdout.strip())
        # the mutants are made from the working tree's files: "dirty" says they differ from the commit
        record = {"seed": args.seed, "commit": head, "dirty": dirty, "results": results, "gone": gone}
        Path(args.out).write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
