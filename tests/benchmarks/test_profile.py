"""make profile: a step's phases and operators as torch's profiler counts them, the compile verdict's arithmetic,
and the stage's block and its refusals."""

from __future__ import annotations

import json
import subprocess

import pytest

from pipeline.benchmarks import profile
from pipeline.cli.common import PROFILE_BLOCK
from pipeline.cli.main import main
from pipeline.learners import LearnerConfig
from pipeline.records.profile import CompilePayoff, RunBudget, StepProfile, load_profile


def test_a_step_splits_into_phases_within_it_and_counts_the_mlps_layers():
    one, multi = profile.profile_steps(2, 1, ["nn"], steps=3, top=50, repeats=2, rounds=2)
    for p in (one, multi):
        assert p.seconds == min(p.rounds) > 0 and len(p.rounds) == 2
        assert all(0 < p.phases[phase] <= 1 for phase in profile.PHASES)
        assert sum(p.phases.values()) <= 1 + 1e-9  # nested in the step, never overlapping
        assert sum(op.share for op in p.top) <= 1 + 1e-9
        assert [op.share for op in p.top] == sorted((op.share for op in p.top), reverse=True)
    # nn is one MLP: one addmm per layer in its one-sample step's forward pass, one tanh per hidden layer, and
    # one addmm per layer and record in the multi-step loss over 8 records.
    hidden = len(LearnerConfig(n=2, m=1).hidden)
    calls = {op.name: op.calls for op in one.top}
    assert calls["addmm"] == hidden + 1 and calls["tanh"] == hidden
    assert {op.name: op.calls for op in multi.top}["addmm"] == (hidden + 1) * 8


def test_compile_times_are_what_the_first_steps_add_and_the_loss_change_the_larger(monkeypatch):
    sides = iter([  # what the worker prints: a process with an empty cache, then one with the cache it left
        {"eager": {"one_sample": 0.002, "one_sample_first": 0.01, "one_sample_loss": 1.0,
                   "multi_step": 0.02, "multi_step_first": 0.05, "multi_step_loss": 2.0},
         "compiled": {"one_sample": 0.001, "one_sample_first": 30.01, "one_sample_loss": 1.0 + 1e-7,
                      "multi_step": 0.01, "multi_step_first": 60.05, "multi_step_loss": 2.0 - 6e-7}},
        {"eager": {"one_sample": 0.003, "one_sample_first": 0.01, "one_sample_loss": 1.0,
                   "multi_step": 0.03, "multi_step_first": 0.05, "multi_step_loss": 2.0},
         "compiled": {"one_sample": 0.0015, "one_sample_first": 2.01, "one_sample_loss": 1.0,
                      "multi_step": 0.015, "multi_step_first": 3.05, "multi_step_loss": 2.0}}])

    def worker(*args, **kwargs):
        return subprocess.CompletedProcess(args, 0, stdout="a warning\n" + json.dumps(next(sides)) + "\n", stderr="")

    monkeypatch.setattr(subprocess, "run", worker)
    (payoff,) = profile.compile_payoff(2, 1, ["nn"])
    # the first compiled steps less an eager step each: (30.01 - 0.002) + (60.05 - 0.02), (2.01 - 0.003) + ...
    assert payoff.cold_s == pytest.approx(30.008 + 60.03) and payoff.warm_s == pytest.approx(2.007 + 3.02)
    assert payoff.loss_change == pytest.approx(3e-7)
    # the step times are the cached process's, the one a later run is
    assert payoff.eager_s == {"one_sample": 0.003, "multi_step": 0.03}
    assert payoff.compiled_s == {"one_sample": 0.0015, "multi_step": 0.015}


def test_a_failed_compile_says_why_in_one_line(monkeypatch):
    def worker(*args, **kwargs):
        return subprocess.CompletedProcess(args, 1, stdout="", stderr="Traceback ...\nInductorError: no compiler\n")

    monkeypatch.setattr(subprocess, "run", worker)
    with pytest.raises(RuntimeError, match="^torch.compile of nn failed: InductorError: no compiler$"):
        profile.compile_payoff(2, 1, ["nn"])


def test_a_compile_pays_when_a_runs_saving_exceeds_its_compile_time():
    payoff = CompilePayoff("nn", eager_s={"one_sample": 3e-3, "multi_step": 10e-3},
                                   compiled_s={"one_sample": 2e-3, "multi_step": 6e-3}, cold_s=30.0, warm_s=2.0,
                                   loss_change=1e-7)
    run = RunBudget(steps=4000, multi_step_every=4)
    # 4,000 one-sample steps 1 ms faster and 1,000 multi-step ones 4 ms faster.
    assert run.saved(payoff) == pytest.approx(4000 * 1e-3 + 1000 * 4e-3)
    row = profile.compile_block("finger", [payoff], run).splitlines()[-1]
    assert "| no / yes |" in row and row.startswith("| nn | 3 / 2 | 10 / 6 | 30 / 2 | 8 |")


def test_the_stage_writes_its_record_and_block_with_the_step_ratios(tmp_path, capsys):
    page, record = tmp_path / "speed.md", tmp_path / "profile.json"
    page.write_text(f"before\n{PROFILE_BLOCK.begin}\nOLD BLOCK TEXT\n{PROFILE_BLOCK.end}\nafter\n")
    assert main(["profile", "joint", "--learners", "nn,node", "--compile", "", "--out", str(record),
                 "--readme", str(page)]) == 0
    text = page.read_text()
    loaded = load_profile(record)
    assert loaded.compile_model is None and [m.model for m in loaded.models] == ["joint"]
    assert profile.profile_markdown(loaded) + PROFILE_BLOCK.end in text  # the block is the record's
    page.write_text(f"{PROFILE_BLOCK.begin}\n{PROFILE_BLOCK.end}\n")
    assert main(["profile", "--record", str(record), "--readme", str(page)]) == 0
    assert profile.profile_markdown(loaded) in page.read_text()
    assert text.startswith("before\n") and text.endswith("after\n") and "OLD BLOCK TEXT" not in text
    rows = [line for line in text.splitlines() if line.startswith("| nn |") or line.startswith("| node |")]
    # the references' own ratios are 1 in every round
    assert len(rows) == 4 and "| nn | one-sample |" in rows[0] and rows[0].split(" | ")[3] == "1.00 (1.00-1.00)"
    assert "| node | multi-step |" in rows[3] and rows[3].split(" | ")[3] == "1.00 (1.00-1.00)"


def test_the_stage_refuses_unknown_learners_and_missing_references(capsys):
    assert main(["profile", "joint", "--learners", "nn,nope", "--compile", ""]) == 2
    assert "unknown nope" in capsys.readouterr().err
    assert main(["profile", "joint", "--learners", "nn,hnn", "--compile", ""]) == 2
    assert "must include nn and node" in capsys.readouterr().err
    assert main(["profile", "joint", "--record", "x.json"]) == 2
    assert "measures nothing" in capsys.readouterr().err


def test_a_file_that_is_not_a_profile_is_refused_in_one_line(tmp_path):
    path = tmp_path / "profile.json"
    path.write_text('{"schema_version": 2, "models": [{"model": "joint"}]}')
    with pytest.raises(ValueError, match="profile.json: ProfileRecord: lacks") as err:
        load_profile(path)
    assert "\n" not in str(err.value)
    path.write_text('{"cells": []}')
    with pytest.raises(ValueError, match="not a profile record"):
        load_profile(path)


def test_the_speed_targets_judge_the_hamiltonian_one_sample_steps_and_every_fields_multi_step():
    seconds = {("nn", "one_sample"): 1.0, ("nn", "multi_step"): 1.0, ("node", "one_sample"): 5.0,
               ("node", "multi_step"): 3.0, ("hnn", "one_sample"): 1.5, ("hnn", "multi_step"): 7.0,
               ("phnn", "one_sample"): 3.0, ("phnn", "multi_step"): 6.0}
    phases = dict.fromkeys(profile.PHASES, 0.3)
    line = profile.targets_line([StepProfile(k, o, s, (s, s), phases, ()) for (k, o), s in seconds.items()])
    # node's one-sample step is not judged (only the Hamiltonian family's is), nor nn's multi-step (no field).
    assert line == ("Targets: one-sample step <= 2x nn's: hnn 1.50 (1.50-1.50), phnn 3.00 (3.00-3.00) "
                    "(missed: phnn); multi-step step <= 2x node's: hnn 2.33 (2.33-2.33), phnn 2.00 (2.00-2.00) "
                    "(missed: hnn).\n")


def test_a_target_is_judged_round_by_round_and_unsettled_where_the_rounds_disagree():
    phases = dict.fromkeys(profile.PHASES, 0.3)
    nn = StepProfile("nn", "one_sample", 1.0, (1.0, 2.0, 1.5), phases, ())
    # a load on the second round doubles both steps: their ratio in it is the others'
    steady = StepProfile("hnn", "one_sample", 1.9, (1.9, 3.8, 2.85), phases, ())
    # the best times' ratio (2.1 / 1.0) is over 2, but not in the second round's
    mixed = StepProfile("phnn", "one_sample", 2.1, (2.1, 3.9, 3.2), phases, ())
    beyond = StepProfile("structured", "one_sample", 2.2, (2.2, 4.5, 3.6), phases, ())
    assert steady.ratios(nn) == pytest.approx((1.9, 1.9, 1.9))
    assert [profile.verdict(p, nn) for p in (steady, mixed, beyond)] == ["met", "unsettled", "missed"]
    line = profile.targets_line([nn, steady, mixed, beyond])
    assert line == ("Targets: one-sample step <= 2x nn's: hnn 1.90 (1.90-1.90), phnn 2.10 (1.95-2.13), "
                    "structured 2.20 (2.20-2.40) (missed: structured; unsettled: phnn).\n")
    with pytest.raises(ValueError, match="not the same rounds"):
        StepProfile("hnn", "one_sample", 1.0, (1.0,), phases, ()).ratios(nn)


def test_the_rounds_interleave_every_step_once_per_round():
    calls = []
    steps = {key: (lambda key=key: calls.append(key)) for key in ("a", "b")}
    times = profile.timed_rounds(steps, repeats=2, rounds=3)
    assert calls == ["a", "b"] + ["a", "a", "b", "b"] * 3  # a warm-up call each, then round by round
    assert {key: len(t) for key, t in times.items()} == {"a": 3, "b": 3}
    assert all(s > 0 for t in times.values() for s in t)
