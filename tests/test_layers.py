"""The package's imports run one way: each module imports only from the layers below it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "pipeline"

# Bottom to top; a module may import from earlier layers only (never from its own layer).
LAYERS = [
    {"files", "models"},  # MuJoCo facts
    {"constraints"},
    {"mechanics", "tables", "schema"},  # schema: units and names of stored arrays
    {"excitation"},
    {"plan"},
    {"simulate", "dataset"},  # siblings: the schema needs no simulator
    {"data", "windows", "export"},  # the data stage; windows of a file as a torch Dataset; other formats
    {"learners"},  # pure torch
    {"runs", "curves"},  # the checkpoint format, which training writes and the evaluation and replay read
    {"train_config"},  # a run's config: read by training, the benchmark and the CLI
    {"metrics"},
    {"targets", "identification", "figures", "scene", "predictions"},
    {"report", "recording"},
    {"train", "evaluate", "replay", "bench"},  # siblings: none imports another
    {"benchmark"},  # trains and evaluates
    {"distributed"},  # the Ray backend: the data stage's chunks and the benchmark's runs as Ray tasks
    {"scaling"},  # the README's Scaling figures: both backends measured
    {"cli"},
    {"__main__"},
]
LAYER = {name: k for k, names in enumerate(LAYERS) for name in names}


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return parts[0] if parts[0] != "__init__" else "__init__"


def _imports(path: Path) -> set[str]:
    """The pipeline modules a file imports (``pipeline.x`` and ``from pipeline import x``), first level."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "pipeline":
            parts = node.module.split(".")
            if len(parts) > 1:
                out.add(parts[1])
            else:
                out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith("pipeline."))
    return out


FILES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def test_every_module_has_a_layer():
    modules = {_module(p) for p in FILES}
    assert modules <= set(LAYER), f"modules without a layer: {sorted(modules - set(LAYER))}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_come_from_lower_layers(path):
    module = _module(path)
    for imported in _imports(path) - {module}:
        assert LAYER[imported] < LAYER[module], f"{module} (layer {LAYER[module]}) imports {imported} " \
                                                f"(layer {LAYER[imported]})"


def test_the_learners_import_nothing_else_of_the_package():
    for path in (PACKAGE / "learners").glob("*.py"):
        assert _imports(path) <= {"learners"}, path.name
