"""The layering of docs/architecture.md, read from the source: no import cycles, stages never
import a later stage or the layers above them, only sim/ imports PyBullet."""

import ast
from pathlib import Path

import pytest

import manipercept

PACKAGE = Path(manipercept.__file__).parent
# The data flow: each stage may import the ones before it, never one after it.
STAGES = ["errors", "core", "io", "calibrate", "stereo", "detect", "segment", "estimate", "track", "kinematics",
          "reconstruct", "manipulation", "viz"]
ABOVE_STAGES = {"pipelines", "experiments", "bench", "eval", "commands", "cli", "train"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, module: str) -> set[str]:
    """Every manipercept module (or PyBullet) this file imports, at any depth of the file."""
    found = set()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            found.add(base)
            # ``from manipercept.x import y`` may name the module ``manipercept.x.y``.
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def _graph() -> dict[str, set[str]]:
    files = {_module_name(path): path for path in PACKAGE.rglob("*.py")}
    graph = {}
    for module, path in files.items():
        imports = _imports(path, module)
        graph[module] = {name for name in imports if name in files and name != module}
        if any(name == "pybullet" or name.startswith("pybullet") for name in imports):
            graph[module].add("pybullet")
    return graph


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


GRAPH = _graph()


def test_the_graph_is_read():
    assert "manipercept.core.se3" in GRAPH["manipercept.pipelines.rail_block"] or any(
        name.startswith("manipercept.core") for name in GRAPH["manipercept.pipelines.rail_block"])
    assert len(GRAPH) > 50


def test_no_import_cycles():
    # Tarjan's strongly connected components; any component of two or more modules is a cycle.
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for child in GRAPH.get(node, ()):
            if child not in index:
                visit(child)
                low[node] = min(low[node], low[child])
            elif child in on_stack:
                low[node] = min(low[node], index[child])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for module in GRAPH:
        if module not in index:
            visit(module)
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if _layer(m) in STAGES))
def test_a_stage_imports_no_later_stage_and_nothing_above(module):
    rank = STAGES.index(_layer(module))
    for imported in GRAPH[module]:
        if imported == "pybullet":
            raise AssertionError(f"{module} imports PyBullet; only sim/ may")
        layer = _layer(imported)
        assert layer not in ABOVE_STAGES | {"sim"}, f"{module} imports {imported}"
        if layer in STAGES:
            assert STAGES.index(layer) <= rank, f"{module} imports the later stage {imported}"


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if _layer(m) in ("pipelines", "sim", "eval")))
def test_pipelines_sim_and_eval_stay_below_experiments(module):
    allowed_pybullet = _layer(module) == "sim"
    for imported in GRAPH[module]:
        if imported == "pybullet":
            assert allowed_pybullet, f"{module} imports PyBullet; only sim/ may"
            continue
        layer = _layer(imported)
        assert layer not in {"experiments", "bench", "commands", "cli"}, f"{module} imports {imported}"
        if _layer(module) == "pipelines":
            assert layer not in {"sim", "eval"}, f"{module} imports {imported}"
        if _layer(module) == "eval":
            assert layer not in {"pipelines", "sim"}, f"{module} imports {imported}"
