"""The import graph of the product: no circle between modules, and the packages import one way.

An ``ast`` scan of every module of the product packages (``PACKAGES``), counting every import
statement wherever it stands: at the top, inside functions (lazy imports) and under
``TYPE_CHECKING``, absolute and relative. ``from a.b import c`` is an arrow to the module
``a.b.c`` when that is a module, else to ``a.b``. A new package or module is covered as soon as
it exists (``identify/`` and ``replay/`` are scanned empty today).
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: product packages, lowest first
PACKAGES = ("nav", "daq", "sim", "identify", "replay", "hilnav")
#: which product packages each one may import (besides itself): nav, daq → sim → identify → replay → hilnav,
#: where replay serves recordings and runs render/identify jobs as CLI subprocesses
ALLOWED = {
    "nav": set(),
    "daq": {"nav"},
    "sim": {"nav", "daq"},
    "identify": {"nav", "daq", "sim"},
    "replay": {"nav", "daq"},
    "hilnav": {"nav", "daq", "sim", "identify", "replay"},
}


def product_modules() -> dict[str, Path]:
    """Dotted module name → file, for every .py file of the product packages."""
    mods: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = path
    return mods


def _target(name: str, mods: dict[str, Path]) -> str | None:
    """The product module a dotted name lands in (its longest product-module prefix)."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in mods:
            return ".".join(parts)
        parts.pop()
    return None


def import_graph() -> dict[str, set[str]]:
    """Module → the product modules it imports (anywhere in its body)."""
    mods = product_modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    up = base[: len(base) - (node.level - 1)]
                    src = ".".join(up + ([node.module] if node.module else []))
                else:
                    src = node.module or ""
                names = [f"{src}.{a.name}" if f"{src}.{a.name}" in mods else src for a in node.names]
            for n in names:
                t = _target(n, mods)
                if t is not None and t != mod:
                    graph[mod].add(t)
    return graph


def test_the_scan_sees_top_level_lazy_and_relative_imports() -> None:
    g = import_graph()
    assert "nav.exceptions" in g["sim.scene"]  # top-level
    assert "daq.recording" in g["sim.render"]  # lazy, inside render_scene
    assert len(g) > 60 and all(m.split(".")[0] in PACKAGES for m in g)


def test_no_import_circle_between_product_modules() -> None:
    g = import_graph()
    try:
        list(graphlib.TopologicalSorter(g).static_order())
    except graphlib.CycleError as exc:
        raise AssertionError(f"import circle: {' → '.join(exc.args[1])}") from None


def test_packages_import_one_way() -> None:
    wrong = sorted(
        f"{mod} imports {dep}"
        for mod, deps in import_graph().items()
        for dep in deps
        if dep.split(".")[0] not in ALLOWED[mod.split(".")[0]] | {mod.split(".")[0]}
    )
    assert not wrong, "imports against nav, daq → sim → identify → replay → hilnav:\n" + "\n".join(wrong)
