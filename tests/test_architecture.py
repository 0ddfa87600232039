"""The package's layering, checked from the source (``docs/architecture.md``).

* no import cycles between the modules of ``anodec``, function-local imports included;
* the library proper (everything except ``anodec.paper`` and the command line) never imports ``anodec.paper``;
* ``import anodec`` loads neither ``anodec.rig`` nor ``anodec.paper``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "anodec"
#: the application layer: may import everything
APPLICATION = {"anodec.cli", "anodec.__main__"}


def _module_name(path: Path) -> str:
    parts = ["anodec", *path.relative_to(PACKAGE).with_suffix("").parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    base = module.split(".") if is_package else module.split(".")[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join([*base, name] if name else base)


def import_graph() -> dict[str, set[str]]:
    """``module -> modules of anodec it imports`` (every ``import`` statement anywhere in the file)."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for module, path in files.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                origin = _resolve(module, is_package, node.level, node.module) if node.level else (node.module or "")
                # ``from . import x`` / ``from .pkg import mod``: the submodule if there is one, else the module
                targets = [f"{origin}.{a.name}" if f"{origin}.{a.name}" in files else origin for a in node.names]
            for target in targets:
                while target and target not in files:  # ``import anodec.rig.udp`` -> the deepest known module
                    target = target.rpartition(".")[0]
                if target.startswith("anodec") and target != module:
                    graph[module].add(target)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_graph_sees_function_local_imports():
    graph = import_graph()
    assert "anodec.integration" in graph["anodec.models"], "models imports integration inside a method"
    assert "anodec.kernels" in graph["anodec.integration"], "integration imports kernels inside functions"
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_no_import_cycles():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_library_proper_does_not_import_the_paper():
    bad = {
        module: sorted(t for t in targets if t == "anodec.paper" or t.startswith("anodec.paper."))
        for module, targets in import_graph().items()
        if not (module == "anodec.paper" or module.startswith("anodec.paper.")) and module not in APPLICATION
    }
    bad = {m: t for m, t in bad.items() if t}
    assert not bad, f"the library imports anodec.paper: {bad}"


def test_core_and_plants_do_not_import_the_rig_driver():
    bad = {
        module: sorted(t for t in targets if t.startswith("anodec.rig"))
        for module, targets in import_graph().items()
        if not module.startswith(("anodec.rig", "anodec.paper")) and module not in APPLICATION
    }
    assert not {m: t for m, t in bad.items() if t}, bad


def test_import_anodec_loads_neither_rig_nor_paper():
    code = "import sys, anodec; print(sorted(m for m in sys.modules if m.startswith(('anodec.rig', 'anodec.paper', 'anodec.plants'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=PACKAGE.parent)
    assert out.stdout.strip() == "[]", out.stdout


def test_every_module_has_one_all():
    for path in PACKAGE.rglob("*.py"):
        if path.name == "__main__.py":
            continue
        tree = ast.parse(path.read_text())
        assigns = [n for n in tree.body if isinstance(n, (ast.Assign, ast.AnnAssign, ast.AugAssign))
                   and any(isinstance(t, ast.Name) and t.id == "__all__" for t in (getattr(n, "targets", None) or [n.target]))]
        assert len(assigns) == 1 and not isinstance(assigns[0], ast.AugAssign), f"{path.name}: one plain __all__ expected"


def test_docs_architecture_names_every_module():
    """``docs/architecture.md`` has one line per module: a new module is documented where a newcomer looks."""
    doc = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    missing = [str(path.relative_to(PACKAGE.parent)) for path in sorted(PACKAGE.rglob("*.py"))
               if path.name != "__init__.py" and not any(f"`{name}`" in doc for name in
                                                         (path.name, path.stem, path.relative_to(PACKAGE).as_posix()))]
    assert not missing, f"docs/architecture.md does not name: {', '.join(missing)}"


def test_the_recipes_sit_on_the_core():
    """``anodec.recipes`` uses the pipeline and the training loops; nothing of the core below it imports it back."""
    above = {"anodec", "anodec.robust", *APPLICATION}
    bad = {module: sorted(t for t in targets if t.startswith("anodec.recipes"))
           for module, targets in import_graph().items()
           if not module.startswith(("anodec.recipes", "anodec.paper", "anodec.bench")) and module not in above}
    assert not {m: t for m, t in bad.items() if t}, f"imports anodec.recipes from below it: {bad}"


def test_the_cores_exceptions_live_in_errors():
    """One errors module: an exception or warning class of the core is defined in ``anodec/errors.py`` only."""
    bad = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel.startswith(("rig/", "paper/")) or rel in ("errors.py", "cli.py"):
            continue  # the rig driver's own, the reproduction's and the command line's ArgumentError stay with them
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                    isinstance(b, ast.Name) and (b.id.endswith(("Error", "Warning", "Exception")) or b.id == "KeyboardInterrupt")
                    for b in node.bases):
                bad.append(f"{rel}: {node.name}")
    assert not bad, f"define these in anodec/errors.py (and re-export them): {bad}"


def test_star_import_stays_light():
    """``from anodec import *`` does not load the plants (numba kernels): their lazy names are not in ``__all__``."""
    import subprocess
    import sys

    code = ("from anodec import *; import sys; assert 'anodec.plants' not in sys.modules, 'plants loaded'; "
            "import anodec; assert 'PneumaticArmTwin' in dir(anodec) and anodec.PneumaticArmTwin is not None")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)


def test_the_engine_stands_alone():
    """``anodec._engine`` (the compiled kernels and their compile scheduler) imports nothing of anodec outside itself
    and never torch (but for annotations), so its background compile process starts without either; ``kernels`` is
    its torch side."""
    graph = import_graph()
    engine = {m for m in graph if m == "anodec._engine" or m.startswith("anodec._engine.")}
    assert {"anodec._engine.entries", "anodec._engine.scheduler"} <= engine
    outside = {m: sorted(t for t in graph[m] if t not in engine) for m in engine}
    assert not {m: t for m, t in outside.items() if t}, f"the engine imports anodec outside itself: {outside}"
    torch_users = []
    for path in sorted((PACKAGE / "_engine").rglob("*.py")):
        tree = ast.parse(path.read_text())
        annotations_only = {id(n) for block in ast.walk(tree)
                            if isinstance(block, ast.If) and ast.unparse(block.test).endswith("TYPE_CHECKING")
                            for n in ast.walk(block)}
        for node in ast.walk(tree):
            if id(node) in annotations_only:
                continue
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            if any(n.split(".")[0] == "torch" for n in names):
                torch_users.append(f"{path.name}:{node.lineno}")
    assert not torch_users, f"engine modules import torch: {torch_users}"
