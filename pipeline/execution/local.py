"""A batch of independent jobs on this machine: ``local_map`` runs them in fresh processes, and
``longest_first`` orders any mapper's batch so that the pool does not end on one long job.

A mapper is ``(fn, items, workers, done=None) -> [fn(item) for item in items]``, results in the items' order,
``done(i)`` called as item ``i`` finishes (a progress line's hook): ``local_map`` here, or
``pipeline.execution.distributed.ray_map``, which runs each item as a Ray task.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Protocol

Done = Callable[[int], None] | None


class Mapper(Protocol):
    """``fn`` over ``items`` on ``workers`` at once, results in the items' order, ``done(i)`` as item ``i`` ends."""

    def __call__(self, fn: Callable[[Any], Any], items: Sequence[Any], workers: int, done: Done = None) -> list: ...


def local_map(fn: Callable, items: Sequence, workers: int, done: Done = None) -> list:
    """``fn`` over ``items`` in ``workers`` fresh processes (spawned: nothing of this one is shared); ``done(i)``
    as item ``i`` finishes."""
    if workers == 1 or len(items) <= 1:
        out = []
        for i, item in enumerate(items):
            out.append(fn(item))
            if done is not None:
                done(i)
        return out
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=context)
    try:
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in sorted(finished, key=futures.get):
                future.result()  # a failed item raises here, as soon as it fails
                if done is not None:
                    done(futures[future])
        out = [future.result() for future in futures]
    except BaseException:  # Ctrl-C, SIGTERM or a failed run: stop the others now, not after their runs
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()  # a killed run's temporaries are removed by the next write of its files
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    return out


def longest_first(mapper: Mapper, fn: Callable, items: Sequence, workers: int, expected: Sequence[float],
                  done: Done = None) -> list:
    """``mapper(fn, items, workers, done)`` with the items started longest first (by ``expected`` seconds), so that
    the pool does not end a batch with one long run on one core and the others idle; results (and ``done``'s
    indices) in the items' order."""
    order = sorted(range(len(items)), key=lambda i: -expected[i])  # stable: ties keep their order
    finished = None if done is None else (lambda k: done(order[k]))
    results = mapper(fn, [items[i] for i in order], workers, finished)
    out: list = [None] * len(items)
    for i, result in zip(order, results, strict=True):
        out[i] = result
    return out
