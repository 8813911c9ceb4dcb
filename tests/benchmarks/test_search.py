"""A benchmark's run is found by its key: a folder that holds the finished run of the same kind, dataset, options
and code is that run, and one that holds another is trained again."""

from __future__ import annotations

from pipeline.benchmarks.search import Job, train_job
from pipeline.records.run import RUN_JSON
from pipeline.runs.checkpoint import CHECKPOINT


def test_a_finished_run_of_the_same_key_is_reused_and_another_is_trained_again(joint_h5, tmp_path, fast):
    out = tmp_path / "nn"
    first = train_job(Job(joint_h5, out, "nn", fast))
    stamp = (out / CHECKPOINT).stat().st_mtime_ns
    again = train_job(Job(joint_h5, out, "nn", dict(fast)))
    assert again == first and (out / CHECKPOINT).stat().st_mtime_ns == stamp  # not trained again
    other = train_job(Job(joint_h5, out, "nn", {**fast, "seed": 1}))
    assert other.key != first.key and other.train_config["seed"] == 1
    assert (out / RUN_JSON).is_file() and (out / CHECKPOINT).stat().st_mtime_ns != stamp
