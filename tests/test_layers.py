"""The layers of bench/: a module imports only from its own layer and the layers before it (README, code layout)."""

import ast
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
LAYERS = ("model", "simulation", "loop", "tuning", "experiment", "reporting")


def runtime_imports(tree: ast.Module):
    """``(module, line)`` of every bench import, those under ``if TYPE_CHECKING:`` left out."""
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            skipped |= {id(n) for child in node.body for n in ast.walk(child)}
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("bench."):
            yield node.module, node.lineno
        elif isinstance(node, ast.Import):
            yield from ((a.name, node.lineno) for a in node.names if a.name.startswith("bench."))


@pytest.mark.parametrize("layer", LAYERS)
def test_a_layer_imports_only_itself_and_the_layers_before_it(layer):
    allowed = set(LAYERS[: LAYERS.index(layer) + 1])
    upward = [f"{path.relative_to(BENCH)}:{line} imports {module}"
              for path in sorted((BENCH / layer).glob("*.py"))
              for module, line in runtime_imports(ast.parse(path.read_text()))
              if module.split(".")[1] in LAYERS and module.split(".")[1] not in allowed]  # fmt: skip
    assert not upward, upward


def test_every_module_of_bench_is_in_a_layer_or_is_the_command_line():
    loose = sorted(p.name for p in BENCH.glob("*.py"))
    assert loose == ["__init__.py", "cli.py", "perf.py"]
    assert sorted(p.name for p in BENCH.iterdir() if p.is_dir() and p.name != "__pycache__") == sorted(LAYERS)
