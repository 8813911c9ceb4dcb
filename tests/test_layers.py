"""The package's imports run one way: stage by stage in the order data flows, and inside a stage
each module imports only from the modules before it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "pipeline"
KIND = "<a kind>"  # every file of pipeline/kinds but its __init__ (the registry): a new kind edits nothing here

# The stages, bottom to top (a folder each), and inside each its modules bottom to top. A module may
# import from earlier stages, and from earlier modules of its own stage, never from a later one.
STAGES = [
    ("codepaths", [{"codepaths"}]),  # the CPU code paths, pinned when the package is imported
    ("files", [{"files"}]),  # atomic writes: every stage's files
    ("options", [{"options"}]),  # a config field with its help: the flags are made from these
    ("records", [{"codec"}, {"run"}, {"results", "profile"}, {"sweep", "ladder"}]),  # every JSON file as typed records
    ("sim", [{"models"}, {"constraints", "priors", "fitted_mjcf"}, {"mechanics", "tables"}, {"excitation"}, {"plan"},
             {"simulate"}, {"floors", "stepping"}]),
    ("execution", [{"local", "distributed", "progress"}]),  # where batches of jobs run, and their progress lines
    # logs are read, imported, and written as a logger would (which the LeRobot export reuses)
    ("data", [{"schema"}, {"sensors"}, {"writer"}, {"dataset"}, {"generate", "windows", "check", "logs"}, {"importer"},
              {"logger", "lerobot_stats"}, {"export"}]),
    ("learners", [{"learners"}]),  # pure torch: checked on its own below
    # run folders: written by training, read after
    ("runs", [{"curves", "options"}, {"checkpoint", "predictions", "estimate"}, {"prior", "validation"}, {"writer"},
              {"kind"}, {"folder"}]),
    # the fitting only
    ("training", [{"splits", "schedule"}, {"config", "sysid_config"}, {"start", "sysid_parameters", "shooting"},
                  {"sysid", "residual"}, {"train"}, {"tuning"}]),
    # every kind of model, one file each (KIND: any of them, none importing another); __init__: the registry
    ("kinds", [{KIND}, {"__init__"}]),
    ("evaluation", [{"metrics", "cache"}, {"identification", "figures"}, {"targets"}, {"report"}, {"compare"},
                    {"drawn"}, {"evaluate"}]),
    ("replay", [{"scene"}, {"content", "style", "stream"}, {"blueprint", "spatial", "plots"}, {"recording"},
                {"replay"}]),
    # the protocol, its search, one dataset's benchmark; what is built on it
    ("benchmarks", [{"speed", "protocol"}, {"search"}, {"benchmark"}, {"profile", "sweep", "ladder"}, {"scaling"}]),
    ("api", [{"api"}]),  # the public Python API, re-exported lazily by pipeline/__init__.py
    ("cli", [{"common"}, {"data", "learning", "evaluation", "replay", "benchmarks"}, {"main"}]),
    ("__main__", [{"__main__"}]),
]
RANK = {}
for s, (stage, layers) in enumerate(STAGES):
    for k, names in enumerate(layers):
        for name in names:
            RANK[(stage, name)] = (s, k)


def _module(path: Path) -> tuple[str, str]:
    """(stage, module) of a file: ``pipeline/sim/plan.py`` -> (sim, plan); a top-level file is its own stage."""
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    if parts[0] == "learners":
        return "learners", "learners"
    if parts[0] == "kinds" and parts[1] != "__init__":
        return "kinds", KIND
    if len(parts) == 1:
        return parts[0], parts[0]
    return parts[0], parts[1]


def _resolve(dotted: list[str]) -> tuple[str, str] | None:
    """(stage, module) that ``pipeline.<dotted>`` names; None for the package itself."""
    if not dotted:
        return None
    if dotted[0] == "learners":
        return "learners", "learners"
    if dotted[0] == "kinds" and len(dotted) > 1:
        return "kinds", KIND
    if len(dotted) == 1:
        return (dotted[0], dotted[0]) if (dotted[0], dotted[0]) in RANK else (dotted[0], "__init__")
    return dotted[0], dotted[1]


def _imports(path: Path) -> set[tuple[str, str]]:
    """The pipeline modules a file imports, as (stage, module)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "pipeline":
            dotted = node.module.split(".")[1:]
            if len(dotted) == 1 and dotted[0] != "learners" and (dotted[0], dotted[0]) not in RANK:
                # from pipeline.sim import plan: a module; from pipeline.kinds import REGISTRY: the package's own
                out.update(_resolve([dotted[0], alias.name]) if (PACKAGE / dotted[0] / f"{alias.name}.py").is_file()
                           else (dotted[0], "__init__") for alias in node.names)
            elif not dotted:  # from pipeline import sim, learners (not __version__, a constant)
                out.update(r for alias in node.names if not alias.name.startswith("__")
                           and (r := _resolve([alias.name])) is not None)
            else:
                out.add(_resolve(dotted))
        elif isinstance(node, ast.Import):
            out.update(_resolve(a.name.split(".")[1:]) for a in node.names if a.name.startswith("pipeline."))
    return out


# A stage package's __init__ holds nothing but its docstring, except the learners' (re-exports, checked
# below) and the kinds' (the registry, placed above its kinds).
FILES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent.name == "kinds")


def test_every_module_has_a_place():
    modules = {_module(p) for p in FILES}
    assert modules <= set(RANK), f"modules without a place: {sorted(modules - set(RANK))}"


def test_every_stage_is_a_folder():
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    assert folders == {stage for stage, layers in STAGES if layers != [{stage}] or stage == "learners"}


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_come_from_earlier_stages_and_modules(path):
    module = _module(path)
    for imported in _imports(path) - {module}:
        assert imported in RANK, f"{module} imports {imported}, which has no place"
        assert RANK[imported] < RANK[module], f"{'.'.join(module)} {RANK[module]} imports " \
                                              f"{'.'.join(imported)} {RANK[imported]}: a later module"


def _kind_imports(path: Path) -> set[str]:
    """The kind files of pipeline/kinds a file imports, by name."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pipeline.kinds"):
            dotted = node.module.split(".")[2:]
            out.update(dotted[:1] if dotted else
                       {a.name for a in node.names if (PACKAGE / "kinds" / f"{a.name}.py").is_file()})
    return out


@pytest.mark.parametrize("path", sorted(p for p in (PACKAGE / "kinds").glob("*.py") if p.name != "__init__.py"),
                         ids=lambda p: p.stem)
def test_a_kind_imports_no_other_kind(path):
    assert _kind_imports(path) <= {path.stem}, f"{path.stem} imports the kind(s) {_kind_imports(path) - {path.stem}}"


def test_the_kind_check_finds_a_kind_importing_another(tmp_path):
    """The check above can fail: a kind file importing another kind is found."""
    path = tmp_path / "toy.py"
    path.write_text("from pipeline.kinds.sysid import rollout\nfrom pipeline.kinds import learned\n")
    assert _kind_imports(path) == {"sysid", "learned"}


def test_the_learners_import_nothing_else_of_the_package():
    for path in (PACKAGE / "learners").glob("*.py"):
        assert _imports(path) <= {("learners", "learners")}, path.name


def _navigation_keys() -> set[str]:
    """Every key that leads into a results.json, a benchmark's, a sweep's, a ladder's or a run.json: the fields of
    their records that hold records, mappings or tuples of them (a string-key walk goes through one of them)."""
    import dataclasses
    import typing
    from collections.abc import Mapping

    from pipeline.records import codec, ladder, results, run, sweep

    def leads_in(tp) -> bool:
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            return True
        origin = typing.get_origin(tp)
        return origin is Mapping or (origin is not None and any(leads_in(a) for a in typing.get_args(tp)))

    keys = set()
    for module in (results, run, sweep, ladder):
        for obj in vars(module).values():
            if isinstance(obj, type) and issubclass(obj, codec.Record) and dataclasses.is_dataclass(obj):
                hints = typing.get_type_hints(obj)
                keys |= {f.name for f in dataclasses.fields(obj) if leads_in(hints[f.name])}
    return keys


def _string_key_walks(path: Path, keys: set[str], root: Path = PACKAGE) -> list[str]:
    """``x["models"]``, ``x.get("best")``, ... in a file, except on a target's ``details`` (a mapping whose keys
    are the target's own, by design)."""
    tree = ast.parse(path.read_text())
    details = {t.id for node in ast.walk(tree) if isinstance(node, ast.Assign)
               and isinstance(node.value, ast.Attribute) and node.value.attr == "details"
               for t in node.targets if isinstance(t, ast.Name)}

    def on_details(target: ast.expr) -> bool:
        return (isinstance(target, ast.Attribute) and target.attr == "details") or \
            (isinstance(target, ast.Name) and target.id in details)

    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant):
            key, target = node.slice.value, node.value
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.args \
                and node.func.attr in ("get", "pop", "setdefault") and isinstance(node.args[0], ast.Constant):
            key, target = node.args[0].value, node.func.value
        else:
            continue
        if isinstance(key, str) and key in keys and not on_details(target):
            found.append(f"{path.relative_to(root)}:{node.lineno}: {ast.unparse(node)[:80]}")
    return found


def test_results_and_run_records_are_read_through_their_records_alone():
    """Code that can meet a results.json or a run.json (every stage from the runs folder on) reads them through
    the records in pipeline/records, never by walking their dicts by string keys."""
    keys = _navigation_keys()
    assert {"models", "splits", "horizons", "best", "history", "train_config", "cells"} <= keys
    first = RANK[("runs", "checkpoint")]
    readers = [p for p in FILES if RANK.get(_module(p), (-1,)) >= first]
    found = [walk for p in readers for walk in _string_key_walks(p, keys)]
    assert not found, "string-key walks of a results or run.json dict:\n" + "\n".join(found)


def test_the_walk_check_finds_a_walk(tmp_path):
    """The check above can fail: a walk like the ones the records replaced is found."""
    path = tmp_path / "walk.py"
    path.write_text('def f(r, t):\n    d = t.details\n    return r["models"]["nn"]["stopped"], d["models"]\n')
    assert _string_key_walks(path, _navigation_keys(), root=tmp_path) == ["walk.py:3: r['models']"]
