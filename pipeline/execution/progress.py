"""Progress of a batch of jobs as lines: what is done, what is left, and the time to go.

``Countdown`` is a mapper's ``done`` hook (``pipeline.execution.local``): each finished job says how many of the
batch are done and, from the time spent so far, about how long the rest takes. Jobs of unequal length are
weighed by the seconds each is expected to take (its search run's, say) where those are known, otherwise
counted alike. A batch that is one phase of a longer command names what follows it, so that its time to go
does not read as the command's.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence


def duration(seconds: float) -> str:
    """"42 s", "3 min 5 s", "1 h 12 min": a time as the progress lines and the wall-time line give it."""
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes, rest = divmod(round(seconds), 60)
    if minutes < 60:
        return f"{minutes} min {rest} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes} min"


class Countdown:
    """``done(i)`` for a batch of ``len(expected)`` jobs: says ``what``, the jobs done and the time to go.

    Args:
        expected: each job's expected seconds (all positive), or anything else to count the jobs alike.
        already: the jobs finished before the batch started (a resumed benchmark's): counted as done, and left
            out of the rate, since they take no time now.
        then: what the command does after this batch, outside its time to go ("the seed runs", say).
    """

    def __init__(self, say: Callable[[str], None], what: str, expected: Sequence[float],
                 already: Sequence[bool] = (), clock: Callable[[], float] = time.perf_counter, then: str = ""):
        self.say, self.what, self.clock, self.then = say, what, clock, then
        self.already = [bool(a) for a in already] or [False] * len(expected)
        known = len(expected) > 0 and all(e > 0 for e in expected)
        self.weights = [0.0 if a else float(e) if known else 1.0 for e, a in zip(expected, self.already, strict=True)]
        self.total, self.finished, self.count = sum(self.weights), 0.0, sum(self.already)
        self.start = clock()

    def __call__(self, i: int) -> None:
        if self.already[i]:
            return
        self.count += 1
        self.finished += self.weights[i]
        n = len(self.weights)
        line = f"{self.what}: {self.count}/{n} done"
        if self.count < n and self.finished > 0:
            elapsed = self.clock() - self.start
            line += (f", {n - self.count} left, about "
                     f"{duration(elapsed * (self.total - self.finished) / self.finished)} to go")
            if self.then:
                line += f" before {self.then}"
        self.say(line)
