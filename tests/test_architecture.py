"""The house rules of the code base, checked on its source (``docs/architecture.md``):

* no import cycle among the project's modules, counting imports inside functions too (a lazy
  import still ties the two modules together);
* no name with a leading underscore imported from another module, or read as an attribute of
  an imported project module (``ipm._x``): what another module needs is public, with a docstring.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("kinprior", "siptraj", "validation", "tests", "examples")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


MODULES = _modules()


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _resolve(module: str, level: int, current: str, is_package: bool) -> str:
    if not level:
        return module
    base = current.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def _imports(name: str, path: Path):
    """Yield (kind, target module, imported name or None, line) for every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield "import", alias.name, alias.asname, node.lineno
        elif isinstance(node, ast.ImportFrom):
            mod = _resolve(node.module or "", node.level, name, is_package)
            for alias in node.names:
                yield "from", mod, alias.name, node.lineno


def _edges() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for name, path in MODULES.items():
        for kind, mod, what, _ in _imports(name, path):
            if kind == "from" and f"{mod}.{what}" in MODULES:
                graph[name].add(f"{mod}.{what}")  # `from pkg import submodule`
            elif mod in MODULES:
                graph[name].add(mod)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every cycle a depth-first search meets, as module lists (first == last)."""
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if n == m:
                continue
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n) :] + [n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    return cycles


def test_no_import_cycle():
    cycles = find_cycles(_edges())
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def private_uses(modules: dict[str, Path]) -> list[str]:
    """``file:line: what`` for every private name taken from another project module."""
    bad = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        aliases = {}
        for kind, mod, what, line in _imports(name, path):
            project = mod.split(".")[0] in PACKAGES
            if kind == "from" and project and _is_private(what):
                bad.append(f"{path.name}:{line}: from {mod} import {what}")
            if kind == "from" and f"{mod}.{what}" in MODULES:
                aliases[what] = f"{mod}.{what}"
            elif kind == "import" and project:
                aliases[what or mod.split(".")[0]] = mod
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and _is_private(node.attr)
            ):
                bad.append(f"{path.name}:{node.lineno}: {node.value.id}.{node.attr}")
    return bad


def test_no_private_name_crosses_a_module_boundary():
    bad = private_uses(MODULES)
    assert not bad, "private names used across modules:\n" + "\n".join(bad)


@pytest.mark.parametrize(
    "source, flagged",
    [
        ("from kinprior.feasibility.audit import _x\n", True),
        ("from kinprior.projection import loop\nloop._x\n", True),
        ("import kinprior.projection.loop as m\nm._x\n", True),
        ("from kinprior.feasibility.audit import audit\nfrom numpy import _NoValue\n", False),
        ("class A:\n    def f(self):\n        return self._x\n", False),
    ],
    ids=["from-import", "module-attribute", "import-as", "public-and-third-party", "own-attribute"],
)
def test_the_private_name_check_can_fail(tmp_path, source, flagged):
    """The checker flags what it should and nothing else (a check that cannot fail proves nothing)."""
    f = tmp_path / "probe.py"
    f.write_text(source)
    assert bool(private_uses({"kinprior.probe": f})) == flagged


def test_the_cycle_check_can_fail():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []


# -- floors: which room may import which (docs/architecture.md draws them) ---------------------------
#: kinprior's rooms by floor: a module may import its own room and the rooms of lower floors only.
KINPRIOR_FLOORS: dict[str, int] = {
    "core": 0,
    "kinematics": 0,
    "constraints": 1,
    "io": 1,
    "smoothing": 2,
    "projection": 2,
    "dynamics": 2,
    "losses": 2,
    "feasibility": 3,
    "workflows": 4,
    "plots": 4,
    "cli": 5,
}
#: siptraj's rooms by floor (kinprior is below all of them).
SIPTRAJ_FLOORS: dict[str, int] = {
    "config": 0,
    "data": 1,
    "model": 2,
    "training": 3,
    "evaluation": 3,
    "demo": 4,
    "cli": 5,
}
MAX_KINPRIOR_FLOORS = 6
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80


def room_of(module: str) -> tuple[str, str] | None:
    """(package, room) of a module of kinprior or siptraj: the first name below the package
    (``kinprior.projection.loop`` -> ``("kinprior", "projection")``); None for the package's front
    door (its ``__init__`` and ``__main__``), which may import every room."""
    parts = module.split(".")
    if parts[0] not in ("kinprior", "siptraj") or len(parts) == 1 or parts[1] == "__main__":
        return None
    return parts[0], parts[1]


def upward_imports(graph: dict[str, set[str]], floors: dict[str, dict[str, int]]) -> list[str]:
    """``module -> target`` for every import from a room to a room on the same or a higher floor
    (side by side or up), and every import of a room that has no floor, or of the front door."""
    bad = []
    for m, targets in sorted(graph.items()):
        r = room_of(m)
        if r is None:
            continue
        pkg, room = r
        if room not in floors[pkg]:
            bad.append(f"{m}: room {room!r} has no floor")
            continue
        for t in sorted(targets):
            if t == pkg:
                bad.append(f"{m} -> {t} (the front door)")
                continue
            rt = room_of(t)
            if rt is None or rt[0] != pkg or rt[1] == room:
                continue  # another package (siptraj -> kinprior), or the same room
            if rt[1] not in floors[pkg] or floors[pkg][rt[1]] >= floors[pkg][room]:
                bad.append(f"{m} -> {t} ({room} floor {floors[pkg][room]} -> {rt[1]} floor {floors[pkg].get(rt[1])})")
    return bad


def test_rooms_import_only_downward():
    """kinprior on at most 6 floors; no import goes up or sideways between rooms."""
    assert len(set(KINPRIOR_FLOORS.values())) <= MAX_KINPRIOR_FLOORS
    rooms = {
        p.stem if p.is_file() else p.name for p in (ROOT / "kinprior").iterdir() if not p.name.startswith(("_", "."))
    }
    assert rooms - {"__pycache__", "__main__"} == set(KINPRIOR_FLOORS), "kinprior's rooms and the floors table differ"
    bad = upward_imports(_edges(), {"kinprior": KINPRIOR_FLOORS, "siptraj": SIPTRAJ_FLOORS})
    assert not bad, "imports that go up or sideways:\n" + "\n".join(bad)


def test_the_floor_check_can_fail():
    graph = {
        "kinprior.core.limits": {"kinprior.feasibility.audit"},
        "kinprior.feasibility.audit": {"kinprior.core.limits"},
    }
    floors = {"kinprior": {"core": 0, "feasibility": 3}, "siptraj": {}}
    assert upward_imports(graph, floors) == [
        "kinprior.core.limits -> kinprior.feasibility.audit (core floor 0 -> feasibility floor 3)"
    ]
    assert upward_imports({"kinprior.io.x": {"kinprior.constraints.y"}}, {"kinprior": KINPRIOR_FLOORS})  # sideways
    assert upward_imports({"kinprior.io.x": {"kinprior"}}, {"kinprior": KINPRIOR_FLOORS})  # the front door


def oversized(paths) -> list[str]:
    """Modules over :data:`MAX_MODULE_LINES` lines and functions (methods included) over
    :data:`MAX_FUNCTION_LINES` lines, from the ``def`` to the last line."""
    bad = []
    for path in paths:
        text = path.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            bad.append(f"{path.relative_to(ROOT)}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.name} {n} lines")
    return bad


def test_no_big_room():
    paths = [p for pkg in ("kinprior", "siptraj") for p in sorted((ROOT / pkg).rglob("*.py"))]
    bad = oversized(paths)
    assert not bad, "over the size limits:\n" + "\n".join(bad)


def test_the_size_check_can_fail(tmp_path):
    f = tmp_path / "big.py"
    f.write_text("def f():\n" + "    x = 1\n" * 80 + "\n" * 430)
    assert len(oversized_rel(f)) == 2


def oversized_rel(f: Path) -> list[str]:
    """:func:`oversized` for a file outside the repository (the probe of the check)."""
    global ROOT
    saved, ROOT = ROOT, f.parent
    try:
        return oversized([f])
    finally:
        ROOT = saved


#: Where a limit field of AgentLimits may be spelled: the limits table and the constraints.
LIMIT_HOMES = ("kinprior/core/limits.py", "kinprior/constraints/")


def limit_field_spellings(paths) -> list[str]:
    """``file:line: field`` for every limit field name of :class:`AgentLimits` (not the vehicle's
    geometry: ``wheelbase_m``, ``rear_axle_offset_m``) spelled in a file outside
    :data:`LIMIT_HOMES`, in code, strings or comments."""
    import dataclasses

    from kinprior.core.limits import AgentLimits

    names = [f.name for f in dataclasses.fields(AgentLimits) if f.name not in ("wheelbase_m", "rear_axle_offset_m")]
    bad = []
    for path in paths:
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(LIMIT_HOMES):
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            bad += [f"{rel}:{i}: {n}" for n in names if n in line]
    return bad


def test_the_feasible_set_is_written_once():
    """The limits are read through the feasible set: no other module of kinprior or siptraj names a
    limit field (a consumer that spells one keeps its own copy of the set)."""
    paths = [p for pkg in ("kinprior", "siptraj") for p in sorted((ROOT / pkg).rglob("*.py"))]
    bad = limit_field_spellings(paths)
    assert not bad, "limit fields spelled outside the limits table and the constraints:\n" + "\n".join(bad)
