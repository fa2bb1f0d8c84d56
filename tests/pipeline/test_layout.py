"""pipeline/'s layout (docs/DESIGN.md, "Layers"): the shared ground as flat modules, each stage and
layer a subpackage, every import pointing down the layers, and no import circle between modules."""

import ast
from pathlib import Path

from tests.conftest import REPO_ROOT

ROOT = Path(REPO_ROOT)
PIPELINE = ROOT / "pipeline"

# Bottom to top; a unit imports only units of the layers below its own (function-level imports
# count: a lazy import is still an arrow).
LAYERS = [
    {"storage"},
    {"shards", "viz", "overrides"},
    {"config", "tracking"},
    {"cluster"},
    {"checkpoint", "sources"},
    {"evaluate", "predict"},
    {"train", "teacher"},
    {"quickstart", "study", "tune"},
    {"commands"},
    {"cli"},
]
FLAT = {"cli", "config", "overrides", "storage", "viz", "checkpoint", "evaluate", "predict"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(dotted: str) -> bool:
    path = ROOT.joinpath(*dotted.split("."))
    return path.with_suffix(".py").exists() or (path / "__init__.py").exists()


def _imports() -> dict[str, set[str]]:
    """Each pipeline module -> the pipeline modules it imports (anywhere in its body)."""
    graph: dict[str, set[str]] = {}
    for path in sorted(PIPELINE.rglob("*.py")):
        module = _module_name(path)
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            found |= {n for n in names if n.startswith("pipeline.") and _is_module(n)}
        graph[module] = found - {module}
    return graph


def _unit(module: str) -> str:
    return module.split(".")[1]


def test_pipeline_holds_the_shared_ground_flat_and_everything_else_in_subpackages():
    flat = {p.stem for p in PIPELINE.glob("*.py") if p.stem != "__init__"}
    packages = {p.parent.name for p in PIPELINE.glob("*/__init__.py")}
    assert flat == FLAT
    assert packages == set().union(*LAYERS) - FLAT
    assert (PIPELINE / "__init__.py").read_text().strip() == ""


def _upward(graph: dict[str, set[str]]) -> list[str]:
    rank = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}
    return sorted(f"{module} -> {target}" for module, targets in graph.items() for target in targets
                  if _unit(target) != _unit(module) and rank[_unit(target)] >= rank[_unit(module)])


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every import circle a depth-first walk meets (each reported once, from where it closes)."""
    circles, state = [], {}  # state: 1 on the current path, 2 done

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if state.get(target) == 1:
                circles.append(path[path.index(target):] + [target])
            elif target not in state:
                visit(target, path + [target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    return circles


def test_every_import_points_down_the_layers():
    assert _upward(_imports()) == []


def test_no_import_circle_between_modules():
    assert _circles(_imports()) == []


def test_the_checks_see_an_upward_arrow_and_a_circle():
    graph = _imports()
    assert "pipeline.train.loop" in graph["pipeline.train.driver"]  # the walk finds arrows at all
    graph["pipeline.storage"] = graph["pipeline.storage"] | {"pipeline.train.loop"}
    assert _upward(graph) == ["pipeline.storage -> pipeline.train.loop"]
    assert any(c[0] == c[-1] and {"pipeline.storage", "pipeline.train.loop"} <= set(c) for c in _circles(graph))


def _wide_functions(source: str) -> list[str]:
    """Functions of more than 8 parameters (self aside), and returns of a tuple of more than 3."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            names = [p.arg for p in a.posonlyargs + a.args + a.kwonlyargs] + [p.arg for p in (a.vararg, a.kwarg) if p]
            if len([n for n in names if n not in ("self", "cls")]) > 8:
                found.append(f"{node.name}: {len(names)} parameters")
        elif isinstance(node, ast.Return) and isinstance(node.value, ast.Tuple) and len(node.value.elts) > 3:
            found.append(f"line {node.lineno}: returns a {len(node.value.elts)}-tuple")
    return found


def test_no_function_takes_more_than_8_parameters_or_returns_more_than_3():
    """Outside the synthetic renderer (its drawing code takes the scene's arrays one by one)."""
    wide = {str(p.relative_to(ROOT)): _wide_functions(p.read_text()) for p in PIPELINE.rglob("*.py")
            if not p.name.startswith("synthetic_")}
    assert {path: found for path, found in wide.items() if found} == {}
    assert _wide_functions("def f(a, b, c, d, e, f, g, h, i): return 1, 2, 3, 4") == [
        "f: 9 parameters", "line 1: returns a 4-tuple"]
