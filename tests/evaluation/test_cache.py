"""Rollouts kept between evaluations: read back bit for bit, made once, and kept apart whenever anything that
makes them differs."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from pipeline.evaluation.cache import FLOORS, RolloutCache, rollout_key, run_source
from pipeline.evaluation.evaluate import evaluate_runs, keep_rollouts
from pipeline.kinds import REGISTRY
from pipeline.runs import estimate
from pipeline.runs.folder import RunsFolder
from pipeline.training.train import config, train

KINDS = ("nn", "node")
ASKED = dict(horizons_s=(0.5,), max_trajectories=2, figures=False)


def _trained(h5, root, fast, **extra):
    for kind in KINDS:
        train(config(kind, **{**fast, "epochs": 2}, **extra), h5, root / kind)
    return root


def _refuse(*args, **kwargs):
    raise AssertionError("rolled out again")


@pytest.mark.parametrize("observed", [False, True], ids=["exact", "observed"])
def test_an_evaluation_read_from_the_cache_is_the_evaluation_bit_for_bit(observed, joint_h5, noisy_joint, tmp_path,
                                                                          fast, monkeypatch):
    # From observations every model and the floor first fit their start to the observed prefix: kept too.
    h5 = noisy_joint if observed else joint_h5
    runs = _trained(h5, tmp_path / "runs", fast, **({"observations": "q"} if observed else {}))
    fresh = evaluate_runs(runs, **ASKED)
    first = evaluate_runs(runs, cache=tmp_path / "cache", **ASKED)
    # test and test_ood share their horizons: one rollout per model and one for the floors
    assert len(list((tmp_path / "cache").glob("*.npz"))) == len(KINDS) + 1
    monkeypatch.setattr(RunsFolder, "_model_rollout", _refuse)
    monkeypatch.setattr(RunsFolder, "floor_rollouts", _refuse)
    again = evaluate_runs(runs, cache=tmp_path / "cache", **ASKED)
    expected = fresh.to_dict()["splits"]
    assert first.to_dict()["splits"] == expected and again.to_dict()["splits"] == expected
    assert set(next(iter(again.splits.values())).floors) == set(next(iter(fresh.splits.values())).floors)
    assert again.rollout_seconds == first.rollout_seconds  # the time each rollout took when it was made


def test_rollouts_kept_ahead_are_those_the_evaluation_reads(joint_h5, tmp_path, fast, monkeypatch):
    runs = _trained(joint_h5, tmp_path / "runs", fast)
    cache = tmp_path / "cache"
    fresh = evaluate_runs(runs, **ASKED)
    assert keep_rollouts(runs, ("node", FLOORS), cache, **ASKED) == ["node", FLOORS]
    assert keep_rollouts(runs, ("nn", "absent"), cache, **ASKED) == ["nn"]  # a run not in the folder: none
    monkeypatch.setattr(RunsFolder, "_model_rollout", _refuse)
    monkeypatch.setattr(RunsFolder, "floor_rollouts", _refuse)
    assert evaluate_runs(runs, cache=cache, **ASKED).to_dict()["splits"] == fresh.to_dict()["splits"]


def test_a_rollout_is_kept_under_everything_that_makes_it(joint_h5, tmp_path, fast, monkeypatch):
    runs = _trained(joint_h5, tmp_path / "runs", fast)
    shutil.copytree(runs / "nn", tmp_path / "copy" / "nn")
    train(config("nn", **{**fast, "epochs": 2, "seed": 1}), joint_h5, tmp_path / "other" / "nn")
    with (RunsFolder(runs, REGISTRY) as folder, RunsFolder(tmp_path / "copy", REGISTRY) as copy,
          RunsFolder(tmp_path / "other", REGISTRY) as other):
        nn = folder.runs[0]
        assert run_source(copy.runs[0]) == run_source(nn)  # a copied run is the same source
        assert run_source(other.runs[0]) != run_source(nn)  # another seed's run is not
        selection, steps = {"test": np.array([0, 1])}, 10
        key = rollout_key(folder, run_source(nn), selection, steps)
        assert rollout_key(copy, run_source(copy.runs[0]), selection, steps) == key
        assert len({key, rollout_key(folder, run_source(nn), {"test": np.array([0, 2])}, steps),
                    rollout_key(folder, run_source(nn), {"test_ood": np.array([0, 1])}, steps),
                    rollout_key(folder, run_source(nn), selection, steps + 1),
                    rollout_key(folder, FLOORS, selection, steps),
                    rollout_key(folder, run_source(folder.runs[1]), selection, steps)}) == 6
        for constant in ("PREFIX_S", "EPS", "ITERATIONS", "FTOL", "XTOL"):  # the start estimator's own
            with monkeypatch.context() as m:
                m.setattr(estimate, constant, getattr(estimate, constant) * 2)
                assert rollout_key(folder, run_source(nn), selection, steps) != key, constant


def test_an_unreadable_entry_is_made_again(tmp_path):
    from pipeline.runs.kind import Prediction

    cache = RolloutCache(tmp_path)
    pred = Prediction(q=np.ones((2, 3, 1)), p=np.zeros((2, 3, 1)), energy=None, seconds=0.5)
    cache.keep_predictions("k", {"test": pred})
    kept = cache.predictions("k")["test"]
    assert np.array_equal(kept.q, pred.q) and kept.energy is None and kept.seconds == 0.5
    (tmp_path / "k.npz").write_bytes(b"not a zip file")
    assert cache.predictions("k") is None and cache.floors("absent") is None
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary left beside the entries
