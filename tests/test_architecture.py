"""The import contract: docs/ARCHITECTURE.md's layer table, checked over every import in ``app/``.

Every ``import``/``from … import`` is found with :mod:`ast` (module level, inside functions and
under ``TYPE_CHECKING`` alike), resolved to the module it names, and checked against the table:
a module may import its own layer and the layers its row names. There are no cycles between
modules, and PySide6 is imported only by ``app/ui/`` and the Qt display presenter.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
APP = REPO / "app"
TABLE = REPO / "docs" / "ARCHITECTURE.md"

# Where PySide6 may be imported: the kiosk, and the presenter that puts layers on the second screen.
QT_ALLOWED = ("app.ui", "app.hardware.display.qt_display")

# Known violations of the contract, each ``(importer, imported)``: none are left. (An entry here
# also excuses its import from the cycle check; the list must stay empty.)
ALLOWED_VIOLATIONS: frozenset[tuple[str, str]] = frozenset()


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def app_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(APP.rglob("*.py")) if "__pycache__" not in p.parts}


def imports_of(path: Path, modules: dict[str, Path]) -> set[str]:
    """Every module ``path`` imports (``app.*`` resolved to a module of ``modules``, others by name)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                # ``from app.shoot import calibrate`` imports the module app.shoot.calibrate.
                found.add(f"{target}.{alias.name}" if f"{target}.{alias.name}" in modules else target)
    return found


def owner(module: str, modules: dict[str, Path]) -> str:
    """The app module that ``module`` (possibly an attribute path) lives in, or ``module`` itself."""
    name = module
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or module


def import_graph() -> dict[str, set[str]]:
    modules = app_modules()
    return {name: {owner(m, modules) for m in imports_of(path, modules)} for name, path in modules.items()}


def layer_table() -> tuple[dict[str, tuple[str, ...]], dict[str, set[str]]]:
    """``(layer -> the module prefixes it holds, layer -> the layers it may import)`` from the docs."""
    prefixes: dict[str, tuple[str, ...]] = {}
    allowed: dict[str, set[str]] = {}
    for line in TABLE.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or not re.fullmatch(r"`[a-z_]+`", cells[0]):
            continue
        layer = cells[0].strip("`")
        paths = re.findall(r"`([^`]+)`", cells[1])
        prefixes[layer] = tuple(p.removesuffix("/").removesuffix(".py").removesuffix("/__init__").replace("/", ".")
                                for p in paths)
        allowed[layer] = {name.strip() for name in cells[3].split(",")} - {"–", "-", ""}
    return prefixes, allowed


def layer_of(module: str, prefixes: dict[str, tuple[str, ...]]) -> str | None:
    best, best_length = None, -1
    for layer, owned in prefixes.items():
        for prefix in owned:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_length:
                best, best_length = layer, len(prefix)
    return best


def test_the_table_is_read_and_names_only_its_own_layers():
    prefixes, allowed = layer_table()
    assert {"optics", "render", "compose", "hardware", "shoot", "gallery", "ui", "cli"} <= set(prefixes)
    for layer, names in allowed.items():
        assert names <= set(prefixes), f"{layer} may import unknown layers {sorted(names - set(prefixes))}"


def test_the_layers_themselves_form_no_cycle():
    _, allowed = layer_table()
    done: set[str] = set()

    def visit(layer: str, path: tuple[str, ...]) -> None:
        assert layer not in path, f"layer cycle: {' -> '.join(path + (layer,))}"
        if layer in done:
            return
        for lower in allowed[layer]:
            visit(lower, path + (layer,))
        done.add(layer)

    for layer in allowed:
        visit(layer, ())


def test_every_module_belongs_to_a_layer():
    prefixes, _ = layer_table()
    unowned = [m for m in app_modules() if layer_of(m, prefixes) is None]
    assert not unowned, f"modules in no layer of {TABLE.name}: {unowned}"


def violations() -> set[tuple[str, str]]:
    prefixes, allowed = layer_table()
    found = set()
    for importer, imported in import_graph().items():
        mine = layer_of(importer, prefixes)
        for target in imported:
            if target.split(".")[0] == "PySide6":
                if not any(importer == q or importer.startswith(q + ".") for q in QT_ALLOWED):
                    found.add((importer, target))
                continue
            if target.split(".")[0] != "app":
                continue
            theirs = layer_of(target, prefixes)
            if theirs is not None and theirs != mine and theirs not in allowed.get(mine, set()):
                found.add((importer, target))
    return found


def test_every_import_follows_the_layer_table():
    unexpected = violations() - ALLOWED_VIOLATIONS
    assert not unexpected, "imports against docs/ARCHITECTURE.md's table:\n" + "\n".join(
        f"  {a} imports {b}" for a, b in sorted(unexpected))


def test_the_allow_list_holds_only_violations_that_still_exist():
    graph = import_graph()
    stale = {(a, b) for a, b in ALLOWED_VIOLATIONS if b not in graph.get(a, set())}
    assert not stale, f"fixed, take them off ALLOWED_VIOLATIONS: {sorted(stale)}"


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return found


def test_no_import_cycles():
    graph = {m: {t for t in targets if t != m and (m, t) not in ALLOWED_VIOLATIONS}
             for m, targets in import_graph().items()}
    assert not cycles(graph), f"import cycles: {cycles(graph)}"


@pytest.mark.parametrize("graph, expected", [
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}, [["a", "b", "c"]]),
    ({"a": {"b"}, "b": set()}, []),
])
def test_the_cycle_finder_finds_cycles(graph, expected):
    assert cycles(graph) == expected


def test_function_level_imports_are_seen(tmp_path):
    """The contract would be hollow if an import inside a function slipped past it."""
    path = APP / "doctor.py"
    assert "app.hardware.display.qt_display" in imports_of(path, app_modules())
