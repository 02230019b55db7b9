"""The layering of docs/architecture.md, checked from the source under plain pytest (``make test`` also runs the
import-linter contract of pyproject.toml, which states the same rule).

- Arrows point down only: are_ref imports nothing of tabular, proofs_check or deep; tabular imports only are_ref;
  proofs_check and deep import only are_ref and tabular (and not each other).
- No cycles inside a package: within every package, the sibling modules and subpackages (each with everything
  below it) import one another without a cycle, the rule of import-linter's ``acyclic_siblings`` contract.

Every import counts, at module level or inside a function, under ``TYPE_CHECKING`` or not, and so does
``importlib.import_module("…")`` with a literal name: a function-level import still makes an arrow.
"""

from __future__ import annotations

import ast
import tomllib
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Each top-level package's layer: a package may import its own modules and those of lower layers only.
LAYERS: dict[str, int] = {"are_ref": 0, "tabular": 1, "proofs_check": 2, "deep": 2}


@dataclass(frozen=True)
class Import:
    """One import in the source: ``importer`` (a module) imports ``target`` (a module of the project)."""

    importer: str
    target: str
    path: Path
    line: int

    def where(self, root: Path) -> str:
        return f"{self.path.relative_to(root)}:{self.line}: {self.importer} imports {self.target}"


def project_modules(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    """Dotted module name → source file, for every ``.py`` file under the given top-level packages."""
    out: dict[str, Path] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module that ``name`` (a dotted module or ``module.attribute``) lies in, if any."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def _imported_names(module: str, path: Path, modules: dict[str, Path]) -> Iterator[tuple[str, int]]:
    """Every name ``module`` imports, with its line: ``from a import b`` gives ``a.b`` where that is a module of
    the project, ``a`` otherwise."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield (sub if sub in modules else base), node.lineno
        elif isinstance(node, ast.Call):
            func = node.func
            dynamic = (isinstance(func, ast.Attribute) and func.attr == "import_module") or (
                isinstance(func, ast.Name) and func.id in ("import_module", "__import__")
            )
            if dynamic and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                yield node.args[0].value, node.lineno


def project_imports(root: Path, packages: tuple[str, ...]) -> list[Import]:
    """Every import from one project module of another (self-imports left out)."""
    modules = project_modules(root, packages)
    out: list[Import] = []
    for module, path in modules.items():
        seen: set[str] = set()
        for name, line in _imported_names(module, path, modules):
            target = _resolve(name, modules)
            if target is None or target == module or target in seen:
                continue
            seen.add(target)  # the first place a module imports a target is enough to name
            out.append(Import(module, target, path, line))
    return out


def upward_imports(imports: list[Import], layers: dict[str, int]) -> list[Import]:
    """The imports that break the layering: into another package of the same layer or of a higher one."""
    bad = []
    for imp in imports:
        src, dst = imp.importer.split(".")[0], imp.target.split(".")[0]
        if src != dst and layers[dst] >= layers[src]:
            bad.append(imp)
    return bad


def sibling_cycles(imports: list[Import], modules: dict[str, Path]) -> list[tuple[str, list[str]]]:
    """``(package, cycle)`` for each package whose children (sibling modules and subpackages, each with its
    descendants) import one another in a cycle; a cycle is a list of children, its first repeated at the end."""
    packages = sorted({m for m, p in modules.items() if p.name == "__init__.py"})
    found: list[tuple[str, list[str]]] = []
    for pkg in packages:
        prefix = pkg + "."

        def child(module: str, prefix: str = prefix) -> str | None:
            if not module.startswith(prefix):
                return None
            return prefix + module[len(prefix):].split(".")[0]

        edges: dict[str, set[str]] = defaultdict(set)
        for imp in imports:
            a, b = child(imp.importer), child(imp.target)
            if a is not None and b is not None and a != b:
                edges[a].add(b)
        cycle = _find_cycle(edges)
        if cycle:
            found.append((pkg, cycle))
    return found


def _find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of a directed graph (depth-first search), or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        stack.append(v)
        for w in sorted(edges.get(v, ())):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                cyc = visit(w)
                if cyc:
                    return cyc
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(edges):
        if v not in state:
            cyc = visit(v)
            if cyc:
                return cyc
    return None


PACKAGES = tuple(LAYERS)


def test_arrows_point_down_only() -> None:
    bad = upward_imports(project_imports(ROOT, PACKAGES), LAYERS)
    assert not bad, "imports against the layering (docs/architecture.md):\n" + "\n".join(i.where(ROOT) for i in bad)


def test_no_cycle_inside_a_package() -> None:
    modules = project_modules(ROOT, PACKAGES)
    cycles = sibling_cycles(project_imports(ROOT, PACKAGES), modules)
    assert not cycles, "import cycles:\n" + "\n".join(f"in {pkg}: {' -> '.join(c)}" for pkg, c in cycles)


def test_the_import_linter_contract_states_the_same_layers() -> None:
    """pyproject.toml's contracts (run by ``make test``) and this test's table describe one layering."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["importlinter"]
    assert sorted(config["root_packages"]) == sorted(LAYERS)
    contracts = {c["type"]: c for c in config["contracts"]}
    layers = [sorted(p.strip() for p in layer.split("|")) for layer in contracts["layers"]["layers"]]
    by_level = sorted({lvl for lvl in LAYERS.values()}, reverse=True)
    assert layers == [sorted(p for p, lvl in LAYERS.items() if lvl == level) for level in by_level]
    same_layer = [sorted(p for p, lvl in LAYERS.items() if lvl == level) for level in by_level]
    assert sorted(contracts["independence"]["modules"]) in same_layer
    assert sorted(contracts["acyclic_siblings"]["ancestors"]) == sorted(LAYERS)


def _tree(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def test_the_checker_finds_upward_imports_of_every_kind(tmp_path: Path) -> None:
    """The check can fail: a synthetic tree with one upward import of each kind is caught, line by line."""
    _tree(tmp_path, {
        "are_ref/__init__.py": "",
        "are_ref/a.py": "import tabular.t\n",
        "are_ref/b.py": "def f():\n    from tabular import t\n",
        "are_ref/c.py": "import importlib\nimportlib.import_module('deep.d')\n",
        "are_ref/ok.py": "from . import a\nfrom .b import f\nimport numpy\n",
        "tabular/__init__.py": "",
        "tabular/t.py": "from are_ref.a import x\nfrom proofs_check import p\n",
        "proofs_check/__init__.py": "",
        "proofs_check/p.py": "from tabular.t import y\nfrom deep import d\n",
        "deep/__init__.py": "",
        "deep/d.py": "from ..tabular import t\n",
    })
    bad = upward_imports(project_imports(tmp_path, PACKAGES), LAYERS)
    assert sorted(i.where(tmp_path) for i in bad) == sorted([
        "are_ref/a.py:1: are_ref.a imports tabular.t",
        "are_ref/b.py:2: are_ref.b imports tabular.t",
        "are_ref/c.py:2: are_ref.c imports deep.d",
        "tabular/t.py:2: tabular.t imports proofs_check.p",
        "proofs_check/p.py:2: proofs_check.p imports deep.d",
    ])


@pytest.mark.parametrize("closing", ["from deep.sub.one import x\n", "def f():\n    from .sub import one\n"])
def test_the_checker_finds_cycles_between_siblings(tmp_path: Path, closing: str) -> None:
    """A cycle through a subpackage (its modules counted together), closed at module or function level."""
    _tree(tmp_path, {
        "deep/__init__.py": "from deep import a\n",  # a package importing its own children is no cycle
        "deep/a.py": "from deep.sub import two\nimport deep\n",
        "deep/b.py": closing,
        "deep/sub/__init__.py": "",
        "deep/sub/one.py": "",
        "deep/sub/two.py": "from deep import b\n",
    })
    modules = project_modules(tmp_path, ("deep",))
    cycles = sibling_cycles(project_imports(tmp_path, ("deep",)), modules)
    assert len(cycles) == 1 and cycles[0][0] == "deep"
    assert set(cycles[0][1]) == {"deep.b", "deep.sub"}


def test_the_checker_accepts_a_clean_tree(tmp_path: Path) -> None:
    _tree(tmp_path, {
        "are_ref/__init__.py": "from are_ref.a import x\n",
        "are_ref/a.py": "x = 1\n",
        "tabular/__init__.py": "from are_ref import a\n",
        "deep/__init__.py": "",
        "deep/d.py": "import tabular\nfrom are_ref.a import x\nfrom . import e\n",
        "deep/e.py": "import deep\n",
        "proofs_check/__init__.py": "from tabular import *\n",
    })
    imports = project_imports(tmp_path, PACKAGES)
    assert imports and not upward_imports(imports, LAYERS)
    assert not sibling_cycles(imports, project_modules(tmp_path, PACKAGES))
