"""The layout's rules, checked on the source: no import cycles, no upward imports.

The layers are ``rig`` (bottom) → ``shading`` → ``pipeline`` (top): a module may import
its own layer and the ones below it, never above. Inside ``pipeline`` the same holds for
its stages, in the order a shot's data passes through them (:data:`PIPELINE_STAGES`). Every ``import`` counts, also those
inside functions and under ``TYPE_CHECKING``: a cycle that only a lazy import hides is
still two modules that cannot be understood one without the other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("rig", "shading", "pipeline")  # bottom to top
#: pipeline's sub-packages (and top-level modules) in the order a shot's data passes through them
PIPELINE_STAGES = ("llvm_check", "shot", "scene", "output", "render", "farm", "review", "turntable", "lookdev",
                   "capture_shot", "scan_textures", "scan_fit", "bench", "cli")


def project_modules(root: Path, packages=LAYERS) -> dict[str, Path]:
    """Dotted module name → file, for every ``.py`` file under the top-level packages."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _imported(node: ast.AST, module: str, is_package: bool, modules: dict[str, Path]) -> list[str]:
    """The project modules one import statement loads (names resolved to submodules)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:  # relative: resolve against the importing module's package
        base = module.split(".")
        base = base if is_package else base[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    out = []
    for alias in node.names:
        sub = f"{target}.{alias.name}"
        out.append(sub if sub in modules else target)
    return out


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module → the project modules it imports anywhere in its file."""
    graph = {}
    for module, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        is_package = path.name == "__init__.py"
        edges = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for name in _imported(node, module, is_package, modules):
                    # ``import a.b.c`` loads a.b.c; the nearest project module that names it
                    while name and name not in modules:
                        name = name.rpartition(".")[0]
                    if name and name != module:
                        edges.add(name)
        graph[module] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return sorted(found)


def upward_imports(graph: dict[str, set[str]], layers=LAYERS) -> list[str]:
    """``a → b`` for every import of a higher layer by a lower one."""
    rank = {layer: i for i, layer in enumerate(layers)}
    return sorted(f"{module} → {target}" for module, targets in graph.items() for target in targets
                  if rank[target.split(".")[0]] > rank[module.split(".")[0]])


def backward_stage_imports(graph: dict[str, set[str]], stages=PIPELINE_STAGES) -> list[str]:
    """``a → b`` for every pipeline module importing a later stage than its own."""
    def stage(module: str) -> int:
        parts = module.split(".")
        if len(parts) == 1:
            return -1  # the package itself (``import rig.backend`` first, ``__version__``)
        assert parts[1] in stages, f"{module} belongs to no pipeline stage: add it to PIPELINE_STAGES"
        return stages.index(parts[1])

    return sorted(f"{module} → {target}" for module, targets in graph.items() if module.startswith("pipeline")
                  for target in targets if target.startswith("pipeline") and stage(target) > stage(module))


def test_the_checks_find_a_cycle_and_an_upward_import(tmp_path):
    """The checker itself, on a made-up tree: a lazy cycle and an upward import are found."""
    for name, text in {
        "rig/__init__.py": "",
        "rig/a.py": "def f():\n    from rig import b\n",
        "rig/b.py": "from .a import f\nfrom shading.c import g\n",
        "rig/d.py": "import rig.a\n",
        "shading/__init__.py": "",
        "shading/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pipeline.e import h\n",
        "pipeline/__init__.py": "",
        "pipeline/e.py": "from shading import c\n",
    }.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    graph = import_graph(project_modules(tmp_path))
    assert graph["rig.a"] == {"rig.b"} and graph["rig.d"] == {"rig.a"} and graph["pipeline.e"] == {"shading.c"}
    assert cycles(graph) == [["pipeline.e", "shading.c"], ["rig.a", "rig.b"]]
    assert upward_imports(graph) == ["rig.b → shading.c", "shading.c → pipeline.e"]
    (tmp_path / "pipeline" / "shot").mkdir()
    (tmp_path / "pipeline" / "shot" / "__init__.py").write_text("")
    (tmp_path / "pipeline" / "shot" / "reader.py").write_text("from pipeline.cli import main\nimport pipeline\n")
    (tmp_path / "pipeline" / "cli.py").write_text("from pipeline.shot.reader import read\n")
    graph = import_graph(project_modules(tmp_path, ("pipeline",)))
    assert backward_stage_imports(graph, ("shot", "cli")) == ["pipeline.shot.reader → pipeline.cli"]


@pytest.fixture(scope="module")
def graph():
    return import_graph(project_modules(ROOT))


def test_no_import_cycles(graph):
    found = cycles(graph)
    assert not found, "import cycles between the project's modules:\n" + "\n".join(
        " ↔ ".join(c) for c in found)


def test_no_upward_imports(graph):
    found = upward_imports(graph)
    assert not found, "a lower layer imports a higher one (rig → shading → pipeline):\n" + "\n".join(found)


def test_pipeline_stages_import_only_earlier_ones(graph):
    found = backward_stage_imports(graph)
    assert not found, ("a pipeline stage imports a later one (" + " → ".join(PIPELINE_STAGES) + "):\n"
                       + "\n".join(found))
