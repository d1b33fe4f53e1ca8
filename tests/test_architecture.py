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
        ("from kinprior.projection import ipm\nipm._x\n", True),
        ("import kinprior.projection.ipm as m\nm._x\n", True),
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
