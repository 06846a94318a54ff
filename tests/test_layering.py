"""The layering of the house: ``kernels`` <- ``cam`` <- ``sim``; nothing reaches up.

Every ``.py`` file of the three packages is parsed with ``ast`` and every import in it (module
level and inside functions, ``import x`` and ``from x import y``, relative imports resolved) is
checked:

* ``kernels`` imports neither ``cam`` nor ``sim``;
* ``cam`` does not import ``sim``;
* only ``kernels`` imports taichi.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("kernels", "cam", "sim")
# what each layer must not import (top-level package names)
FORBIDDEN = {"kernels": {"cam", "sim"}, "cam": {"sim"}, "sim": set()}


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """(line, absolute module name) for every import statement in ``path`` (a file under
    ``root``, the repository root)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    mod = _module_name(path, root)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))  # ``from cam import x``: the top package counts
    return out


def _files(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_has_files(pkg):
    assert _files(pkg), f"{pkg}/ has no Python files"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_nothing_reaches_up(pkg):
    bad = []
    for f in _files(pkg):
        for line, name in imports_of(f):
            top = name.split(".")[0]
            if top in FORBIDDEN[pkg]:
                bad.append(f"{f.relative_to(ROOT)}:{line}: imports {name}")
    assert not bad, f"{pkg}/ must not import {sorted(FORBIDDEN[pkg])}:\n" + "\n".join(bad)


def test_only_kernels_import_taichi():
    bad = []
    for f in sorted(ROOT.rglob("*.py")):
        rel = f.relative_to(ROOT)
        if rel.parts[0] in ("kernels", ".venv", "build") or rel.parts[0].startswith("."):
            continue
        for line, name in imports_of(f):
            if name.split(".")[0] == "taichi":
                bad.append(f"{rel}:{line}: imports {name}")
    assert not bad, "taichi is imported outside kernels/:\n" + "\n".join(bad)


def test_checker_sees_function_level_and_relative_imports(tmp_path):
    """The checker itself: function-level and relative imports are both found."""
    pkg = tmp_path / "cam" / "sub"
    pkg.mkdir(parents=True)
    f = pkg / "m.py"
    f.write_text("def f():\n    from sim.gcode import parse_file\n    import taichi as ti\n"
                 "from .. import tools\nfrom ..tools import x\nfrom . import y\n")
    names = sorted(n for _, n in imports_of(f, tmp_path))
    assert names == ["cam", "cam.sub", "cam.tools", "sim.gcode", "taichi"]
