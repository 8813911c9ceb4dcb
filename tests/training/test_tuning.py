"""--lr auto: a search on val that stops losers early, recorded in run.json, the same on every call."""

from __future__ import annotations

import dataclasses
import json

import pytest

from pipeline.training.config import TrainConfig
from pipeline.training.tuning import LR_SEARCH_JSON, SCRATCH, SearchConfig, search_lr


def test_the_search_keeps_the_best_candidate_and_stops_a_hopeless_one_at_the_first_rung(joint_h5, fast, tmp_path):
    cfg = TrainConfig(kind="nn", lr="auto", **fast)
    search = SearchConfig(factors=(1.0, 1e-4, 3.0), epochs=3, min_epochs=1, reduction_factor=3)
    chosen, record = search_lr(cfg, joint_h5, tmp_path / "run", search)
    base = TrainConfig(kind="nn", **fast).lr
    assert [c.lr for c in record.candidates] == [base, base * 1e-4, base * 3.0]  # in the order given
    first, hopeless, third = record.candidates
    assert first.epochs == 3 and not first.stopped.startswith("pruned")  # the first has nothing to lose to
    assert hopeless.stopped == "pruned at epoch 1" and hopeless.epochs == 1  # barely moved from its random start
    finished = [c for c in record.candidates if not c.stopped.startswith("pruned")]
    assert record.chosen == min(finished, key=lambda c: c.val_rollout_rmse).lr and chosen.lr == record.chosen
    assert dataclasses.replace(chosen, lr=cfg.lr) == cfg  # nothing else of the config changed
    assert not (tmp_path / "run" / SCRATCH).exists()  # the candidates' folders are gone
    written = tmp_path / "run" / LR_SEARCH_JSON
    assert json.loads(written.read_text())["chosen"] == record.chosen
    again = search_lr(cfg, joint_h5, tmp_path / "run", search, resume=True)  # read back, not run again
    assert again == (chosen, record)
    fresh = search_lr(cfg, joint_h5, tmp_path / "other", search)[1]  # and a fresh search finds the same
    assert dataclasses.replace(fresh, seconds=0.0) == dataclasses.replace(record, seconds=0.0)


def test_train_lr_auto_records_its_search_and_trains_at_the_rate_chosen(joint_h5, fast, tmp_path, capsys):
    from pipeline.cli.main import main
    from pipeline.records.run import read_run

    flags = [f"--{k.replace('_', '-')}={','.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in fast.items()]
    assert main(["train", "--data", str(joint_h5), "--out", str(tmp_path / "nn"), "--learner", "nn", "--lr", "auto",
                 "--quiet", *flags]) == 0
    run = read_run(tmp_path / "nn")
    assert run.lr_search is not None and run.train_config["lr"] == run.lr_search.chosen
    assert len(run.lr_search.candidates) == len(SearchConfig().factors)
    assert f"nn: lr auto chose {run.lr_search.chosen:.3g} of 5 candidates" in capsys.readouterr().out


def test_one_candidate_is_its_own_winner_and_a_diverged_first_candidate_leaves_the_best_stopped_one():
    from pipeline.training.tuning import Tried, winner

    done = Tried(0.2, 3, "completed", 1.0)
    assert winner({"a": done}) == "a"
    diverged = Tried(None, 3, "diverged: NaN", 1.0)
    assert winner({"a": diverged, "b": Tried(0.5, 1, "pruned at epoch 1", 1.0),
                   "c": Tried(0.4, 1, "pruned at epoch 1", 1.0)}) == "c"
    assert winner({"a": diverged, "b": Tried(0.5, 3, "completed", 1.0), "c": Tried(0.4, 1, "pruned at epoch 1",
                                                                                    1.0)}) == "b"
    assert winner({"a": diverged}) is None


def test_a_search_of_one_candidate_runs(joint_h5, fast, tmp_path):
    cfg = TrainConfig(kind="nn", lr="auto", **{**fast, "epochs": 1})
    _, record = search_lr(cfg, joint_h5, tmp_path / "one", SearchConfig(factors=(1.0,), epochs=1, min_epochs=1))
    assert [c.stopped for c in record.candidates] == ["completed"] and record.chosen == record.candidates[0].lr


def test_a_fresh_run_searches_again_and_a_resumed_one_reads_its_search(joint_h5, fast, tmp_path):
    from pipeline.kinds import REGISTRY

    kind = REGISTRY["nn"]
    cfg = kind.configure({**fast, "lr": "auto", "epochs": 2})
    search = tmp_path / "nn" / LR_SEARCH_JSON
    first = kind.train(cfg, joint_h5, tmp_path / "nn")
    stamp = search.stat().st_mtime_ns
    again = kind.train(cfg, joint_h5, tmp_path / "nn", resume=True)  # finished: read back, trained no further
    assert search.stat().st_mtime_ns == stamp and again.lr_search == first.lr_search
    kind.train(cfg, joint_h5, tmp_path / "nn")  # a fresh run into the folder: its own search
    assert search.stat().st_mtime_ns > stamp
    fixed = kind.configure({**fast, "epochs": 1})
    kind.train(fixed, joint_h5, tmp_path / "nn")  # a fresh run at a rate of its own: the search goes with the old run
    assert not search.exists()
    kind.train(fixed, joint_h5, tmp_path / "fixed")
    with pytest.raises(ValueError, match="cannot resume .* with --lr auto: it was trained at a learning rate of its"):
        kind.train(cfg, joint_h5, tmp_path / "fixed", resume=True)  # refused before any search
    assert not (tmp_path / "fixed" / LR_SEARCH_JSON).exists()


def test_a_learning_rate_is_a_positive_number_or_auto(capsys):
    from pipeline.cli.main import main

    with pytest.raises(ValueError, match="lr must be positive or 'auto', got 0.0"):
        TrainConfig(kind="nn", lr=0.0)
    with pytest.raises(SystemExit):
        main(["train", "--data", "x.h5", "--out", "x", "--learner", "nn", "--lr", "fast"])
    assert "invalid float or auto value: 'fast'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="factors must be distinct and positive"):
        SearchConfig(factors=(1.0, 1.0))
