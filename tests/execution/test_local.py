"""The local backend: a batch of jobs in fresh processes, results in the items' order."""

from __future__ import annotations

import os

from pipeline.execution.local import local_map, longest_first


def test_a_batch_runs_in_other_processes_and_comes_back_in_order():
    assert local_map(_pid_and_square, [3], 2) == [(os.getpid(), 9)]  # one item: no pool to start
    finished = []
    pids = local_map(_pid_and_square, [1, 2, 3, 4], 2, finished.append)
    assert [square for _, square in pids] == [1, 4, 9, 16]
    assert os.getpid() not in {pid for pid, _ in pids}
    assert sorted(finished) == [0, 1, 2, 3]  # each item reported once as it finished
    alone = []
    assert local_map(_pid_and_square, [5, 6], 1, alone.append) == [(os.getpid(), 25), (os.getpid(), 36)]
    assert alone == [0, 1]


def _pid_and_square(x: int) -> tuple[int, int]:
    return os.getpid(), x * x


def test_runs_start_longest_first_and_come_back_in_order():
    started = []

    def mapper(fn, items, workers, done=None):
        started.extend(items)
        out = []
        for k, item in enumerate(items):
            out.append(fn(item))
            done(k)
        return out

    finished = []
    out = longest_first(mapper, lambda x: x * 10, ["a", "b", "c", "d"], 2, [1.0, 5.0, 1.0, 3.0], finished.append)
    assert started == ["b", "d", "a", "c"]  # the longest first; ties keep their order
    assert out == ["a" * 10, "b" * 10, "c" * 10, "d" * 10]
    assert finished == [1, 3, 0, 2]  # reported by the items' own indices
