"""The README and docs/: every generated block is what its command writes now, and every link resolves."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pipeline.cli.common import (
    BENCHMARK_BLOCK,
    HEADLINE_BLOCK,
    LADDER_ABLATION_BLOCK,
    LADDER_BLOCK,
    LADDER_CONCLUSION_BLOCK,
    LADDER_OOD_BLOCK,
    LADDER_TARGETS_BLOCK,
    MODELS_BLOCK,
    PROFILE_BLOCK,
    RESULTS_BLOCK,
    SCALING_BLOCK,
    SWEEP_BLOCK,
    Block,
)

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCKS = {b.name: b for b in (MODELS_BLOCK, RESULTS_BLOCK, BENCHMARK_BLOCK, HEADLINE_BLOCK, SCALING_BLOCK,
                               PROFILE_BLOCK, SWEEP_BLOCK, LADDER_BLOCK, LADDER_OOD_BLOCK, LADDER_TARGETS_BLOCK,
                               LADDER_CONCLUSION_BLOCK, LADDER_ABLATION_BLOCK)}
# The benchmark's records the docs quote (make benchmark copies each dataset's results.json here).
BENCHMARK_RECORDS = sorted((ROOT / "docs" / "benchmark").glob("*.json"))
# The sweep's (make sweep copies each dataset's results.json and sweep.png here).
SWEEP_RECORDS = sorted((ROOT / "docs" / "sweep").glob("*.json"))


def _block(path: Path, block: Block) -> str:
    text = path.read_text()
    assert text.count(block.begin) == 1 and text.count(block.end) == 1, f"{path.name}: {block.name} markers"
    return text.split(block.begin + "\n", 1)[1].split(block.end, 1)[0]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_block_is_one_of_the_generated_ones(page):
    for name, command in re.findall(r"<!-- (\w+):begin \((.*?)\) -->", page.read_text()):
        assert name in BLOCKS and BLOCKS[name].command == command, f"{page.name}: unknown block {name!r}"
        _block(page, BLOCKS[name])


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_resolves(page):
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
        if "://" not in target:
            assert (page.parent / target).exists(), f"{page.name} links to {target}, which does not exist"


def test_the_model_tables_are_the_generated_ones():
    from pipeline.sim.models import load, model_names
    from pipeline.sim.tables import parameter_tables

    tables = "\n".join(parameter_tables(load(name)) for name in model_names())
    assert _block(ROOT / "docs" / "models.md", MODELS_BLOCK) == tables, \
        "stale: tendon-finger models --readme docs/models.md"


def test_the_benchmark_blocks_are_generated_from_the_records_in_docs():
    from pipeline.evaluation import report
    from pipeline.records import results

    assert BENCHMARK_RECORDS, "docs/benchmark/ holds no benchmark records"
    loaded = [results.load(p) for p in BENCHMARK_RECORDS]
    full = "\n".join(report.benchmark_summary(r) for r in loaded) + "\n" + report.benchmark_targets_summary(loaded)
    assert _block(ROOT / "docs" / "benchmark.md", BENCHMARK_BLOCK) == full, "stale: rerun the results step of " \
                                                                               "make benchmark"
    assert _block(ROOT / "README.md", HEADLINE_BLOCK) == report.benchmark_headline(loaded), "stale headline"


def test_the_sweep_block_is_generated_from_the_records_in_docs():
    from pipeline.benchmarks.sweep import sweep_block
    from pipeline.records.sweep import load_sweep

    assert SWEEP_RECORDS, "docs/sweep/ holds no sweep records"
    block = sweep_block([load_sweep(p) for p in SWEEP_RECORDS])
    assert _block(ROOT / "README.md", SWEEP_BLOCK) == block, "stale: rerun the README step of make sweep"
    for record in SWEEP_RECORDS:
        assert record.with_suffix(".png").is_file(), f"{record.name} has no figure beside it"


def test_the_ladder_blocks_are_generated_from_the_record_in_docs():
    from pipeline.benchmarks.ladder import ablation_block, conclusion_block, ladder_block, targets_block
    from pipeline.records.ladder import load_ladder

    record = load_ladder(ROOT / "docs" / "ladder" / "ladder.json")
    assert _block(ROOT / "README.md", LADDER_BLOCK) == ladder_block(record, "test"), "stale: rerun make ladder"
    page = ROOT / "docs" / "ladder.md"
    assert _block(page, LADDER_BLOCK) == ladder_block(record, "test")
    assert _block(page, LADDER_OOD_BLOCK) == ladder_block(record, "test_ood")
    assert _block(page, LADDER_TARGETS_BLOCK) == targets_block(record)
    assert _block(page, LADDER_CONCLUSION_BLOCK) == conclusion_block(record)
    assert _block(page, LADDER_ABLATION_BLOCK) == ablation_block(record)


def test_the_profile_block_is_generated_from_the_record_in_docs():
    from pipeline.benchmarks.profile import profile_markdown
    from pipeline.records.profile import load_profile

    record = load_profile(ROOT / "docs" / "speed" / "profile.json")
    assert _block(ROOT / "docs" / "speed.md", PROFILE_BLOCK) == profile_markdown(record), \
        "stale: python -m pipeline profile --record docs/speed/profile.json --readme docs/speed.md"
