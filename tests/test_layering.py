"""The import layering, read from the source with ``ast`` (nothing is imported).

Layers, bottom up: ``t42_env`` (physics, env) → ``agents`` and ``hardware`` (side by side, each
built only on ``t42_env``) → ``experiments`` (the CLI, which composes them). A package imports
only from below, and no project module imports itself back through others, lazily or not.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("t42_env", "agents", "hardware", "experiments")
FORBIDDEN = {
    "t42_env": {"agents", "hardware", "experiments"},
    "agents": {"hardware", "experiments"},
    "hardware": {"agents", "experiments"},
    "experiments": set(),
}
"""Package → the project packages it must not import (or name as an entry point string)."""
ENTRY_POINT = re.compile(r"^(?P<pkg>[a-z_0-9]+)(\.[A-Za-z_0-9]+)*(:[A-Za-z_0-9.]+)?$")
"""``"package.module"`` or ``"package.module:attr"``: a string that imports by name."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _type_checking_lines(tree: ast.Module) -> set[int]:
    """Lines inside ``if TYPE_CHECKING:`` blocks (imports for annotations only)."""
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            for child in node.body:
                lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def _imports(name: str, path: Path, known: set[str]) -> list[tuple[str, bool]]:
    """(imported project module, at run time) for every import in ``path``; ``from pkg import
    sub`` counts as importing ``pkg.sub`` when that is a module."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    typing_only = _type_checking_lines(tree)
    is_package = path.name == "__init__.py"
    out: list[tuple[str, bool]] = []
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                anchor = name.split(".") if is_package else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        for t in targets:
            if t.split(".")[0] in PACKAGES:
                out.append((t, node.lineno not in typing_only))
    return out


def _entry_point_strings(path: Path) -> list[str]:
    """String constants (not docstrings) that name a project module to import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, ast.Module | ast.ClassDef | ast.FunctionDef |
                                ast.AsyncFunctionDef)
                  and n.body and isinstance(n.body[0], ast.Expr)
                  and isinstance(n.body[0].value, ast.Constant)}
    found = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                and id(node) not in docstrings):
            m = ENTRY_POINT.match(node.value)
            if m and m.group("pkg") in PACKAGES and ("." in node.value or ":" in node.value):
                found.append(node.value)
    return found


MODULES = _modules()


@pytest.mark.parametrize("package", PACKAGES)
def test_packages_import_only_from_below(package):
    known = set(MODULES)
    bad = [f"{name} imports {target}"
           for name, path in MODULES.items() if name.split(".")[0] == package
           for target, _ in _imports(name, path, known)
           if target.split(".")[0] in FORBIDDEN[package]]
    bad += [f"{name} names {text!r}"
            for name, path in MODULES.items() if name.split(".")[0] == package
            for text in _entry_point_strings(path)
            if text.split(".")[0].split(":")[0] in FORBIDDEN[package]]
    assert not bad, "\n".join(bad)


def _resolve(target: str, known: set[str]) -> str | None:
    """The project module ``target`` names (a name inside a module → that module)."""
    while target and target not in known:
        target = target.rpartition(".")[0]
    return target or None


def test_no_import_cycles():
    """No module reaches itself through run-time imports (module-level or lazy). A package's
    ``__init__`` importing its own submodules is not an edge back (Python runs it first)."""
    known = set(MODULES)
    edges: dict[str, set[str]] = {m: set() for m in known}
    for name, path in MODULES.items():
        for target, runtime in _imports(name, path, known):
            dst = _resolve(target, known)
            inside = path.name == "__init__.py" and dst is not None and dst.startswith(name + ".")
            if runtime and dst is not None and dst != name and not inside:
                edges[name].add(dst)
    # Iterative DFS with colours: a grey node met again closes a cycle.
    colour = dict.fromkeys(known, 0)
    cycles: list[list[str]] = []
    for root in sorted(known):
        if colour[root]:
            continue
        stack = [(root, iter(sorted(edges[root])))]
        path = [root]
        colour[root] = 1
        while stack:
            node, children = stack[-1]
            for child in children:
                if colour[child] == 1:
                    cycles.append([*path[path.index(child):], child])
                elif colour[child] == 0:
                    colour[child] = 1
                    stack.append((child, iter(sorted(edges[child]))))
                    path.append(child)
                    break
            else:
                colour[node] = 2
                stack.pop()
                path.pop()
    assert not cycles, "\n".join(" → ".join(c) for c in cycles)


def test_the_checker_sees_imports():
    """The checks above are not vacuous: the parser finds known imports."""
    known = set(MODULES)
    found = {t for t, _ in _imports("agents.planner", MODULES["agents.planner"], known)}
    assert "agents.graph" in found and "t42_env.maps" in found
