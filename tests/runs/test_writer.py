"""A run's key: what determines a run, the code that trains it among it, and nothing that only reads runs."""

from __future__ import annotations

import shutil

import pytest

from pipeline.runs import writer
from test_layers import STAGES


def test_the_code_version_covers_every_stage_a_run_trains_with_and_none_that_reads_runs():
    stages = [stage for stage, _ in STAGES]
    training = stages[: stages.index("kinds") + 1]  # everything the kinds import, and the kinds
    assert {part.removesuffix(".py") for part in writer.TRAINING_CODE} == {*training, "__init__"}


@pytest.fixture
def package(tmp_path, monkeypatch):
    copy = tmp_path / "pipeline"
    shutil.copytree(writer.PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(writer, "PACKAGE", copy)
    writer.code_version.cache_clear()
    yield copy
    writer.code_version.cache_clear()


def test_an_edit_to_the_training_code_changes_the_key_and_one_to_the_report_does_not(package):
    key = writer.run_key("nn", "data", {"seed": 0})
    assert writer.run_key("nn", "data", {"seed": 1}) != key and writer.run_key("node", "data", {"seed": 0}) != key
    (package / "evaluation" / "report.py").write_text("# an edit to what reads runs\n", encoding="utf-8")
    writer.code_version.cache_clear()
    assert writer.run_key("nn", "data", {"seed": 0}) == key
    (package / "training" / "schedule.py").write_text("# an edit to what trains\n", encoding="utf-8")
    writer.code_version.cache_clear()
    assert writer.run_key("nn", "data", {"seed": 0}) != key
