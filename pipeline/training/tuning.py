"""``--lr auto``: the learning rate chosen on val by a search that stops losers early.

Every candidate (the kind's own default learning rate times each of ``factors``) trains with the run's own
config for ``epochs`` epochs, and reports its validation rollout RMSE after every epoch to Optuna's
successive-halving pruner: at each rung (``min_epochs``, then ``reduction_factor`` times as many, ...) a
candidate that is not among the best ``1 / reduction_factor`` of those that reached the rung stops there. The
candidate with the best validation rollout wins, and the run itself is then trained at it with its own budget.

The candidates are tried in a fixed order (the default first, then outward), one after another in this process,
so a search is a function of the config and the data, like the run it chooses for. A diverged candidate counts
as infinitely wrong.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pipeline.files import atomic_write_text
from pipeline.options import option
from pipeline.records.codec import Record
from pipeline.records.run import Epoch, LrCandidate, LrSearch
from pipeline.runs.kind import RunFailed
from pipeline.training.config import AUTO, TrainConfig
from pipeline.training.train import train

LR_SEARCH_JSON = "lr_search.json"  # beside the run: a resumed run trains at the rate its search chose
SCRATCH = "lr-search"  # the candidates' run folders, removed once the search is written


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """The search's candidates and budget."""

    factors: tuple[float, ...] = option((1.0, 1 / 3, 3.0, 1 / 9, 9.0), help="the kind's default learning rate "
                                        "times these, tried in this order")
    epochs: int = option(10, help="each candidate's epochs at most (at most the run's own)")
    # The first rung after a few epochs: a candidate's first validation rollouts rank it poorly.
    min_epochs: int = option(2, help="the first rung: epochs before a candidate can be stopped")
    reduction_factor: int = option(3, help="the share of candidates each rung keeps is 1 over this")

    def __post_init__(self) -> None:
        if not self.factors or min(self.factors) <= 0 or len(set(self.factors)) != len(self.factors):
            raise ValueError(f"factors must be distinct and positive, got {self.factors}")
        if self.epochs < 1 or self.min_epochs < 1 or self.reduction_factor < 2:
            raise ValueError("epochs and min_epochs must be >= 1 and reduction_factor >= 2")


class _Pruned(Exception):
    def __init__(self, epochs: int):
        self.epochs = epochs


@dataclasses.dataclass(frozen=True)
class Tried(Record):
    """What one candidate of a search did."""

    val_rollout_rmse: float | None  # its best validation rollout over the epochs it trained; None: diverged
    epochs: int
    stopped: str  # the run's own reason (completed, plateau, ...), pruned at epoch k, or diverged
    seconds: float

    @property
    def pruned(self) -> bool:
        return self.stopped.startswith("pruned")

    @property
    def finite(self) -> bool:
        return self.val_rollout_rmse is not None and math.isfinite(self.val_rollout_rmse)


def halving(candidates: Mapping[str, TrainConfig], data: Path, scratch: Path, *, min_epochs: int,
            reduction_factor: int, progress: Callable[[str], None] | None = None) -> dict[str, Tried]:
    """Each candidate config trained, in the order given, into ``scratch/<name>``, reporting its validation
    rollout RMSE after every epoch to Optuna's successive-halving pruner, which stops it at a rung (``min_epochs``
    epochs, then ``reduction_factor`` times as many, ...) unless it is among the best ``1 / reduction_factor``
    of the candidates that reached the rung. Returns what each did, in the candidates' order."""
    import optuna

    names = list(candidates)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # Every trial is enqueued with its candidate: the sampler never chooses (a grid sampler would want its own ids).
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.RandomSampler(seed=0),
                                pruner=optuna.pruners.SuccessiveHalvingPruner(min_resource=min_epochs,
                                                                              reduction_factor=reduction_factor))
    for name in names:  # in the order given
        study.enqueue_trial({"name": name})
    tried: dict[str, Tried] = {}

    def objective(trial: Any) -> float:
        name = trial.suggest_categorical("name", names)
        cfg = dataclasses.replace(candidates[name], val_every=1, tensorboard=False)
        best, t0 = math.inf, time.perf_counter()

        def report(record: Epoch) -> None:
            nonlocal best
            value = record.val_rollout_rmse
            if value is None:
                return
            value = value if math.isfinite(value) else math.inf
            best = min(best, value)
            trial.report(value, record.epoch + 1)
            if trial.should_prune():
                raise _Pruned(record.epoch + 1)

        try:
            run = train(cfg, data, Path(scratch) / name, progress=report)
            tried[name] = Tried(run.best.val_rollout_rmse, len(run.history), run.stopped, time.perf_counter() - t0)
        except _Pruned as stop:
            tried[name] = Tried(best if math.isfinite(best) else None, stop.epochs, f"pruned at epoch {stop.epochs}",
                                time.perf_counter() - t0)
            _say(progress, name, tried[name])
            raise optuna.TrialPruned() from None
        except RunFailed as err:  # diverged: infinitely wrong
            tried[name] = Tried(None, 0, f"diverged: {err}", time.perf_counter() - t0)
        _say(progress, name, tried[name])
        return tried[name].val_rollout_rmse if tried[name].finite else math.inf

    study.optimize(objective, n_trials=len(names))
    return {name: tried[name] for name in names}


def winner(tried: Mapping[str, Tried]) -> str | None:
    """The candidate with the best validation rollout among those run to the end; where none of those is finite
    (the first diverged after setting the bar the others were stopped at), the best of those stopped early;
    None if every one diverged."""
    for pool in ([n for n, t in tried.items() if not t.pruned], list(tried)):
        finite = {n: tried[n].val_rollout_rmse for n in pool if tried[n].finite}
        if finite:
            return min(finite, key=finite.get)
    return None


def search_lr(cfg: TrainConfig, data: Path, out: Path, search: SearchConfig = SearchConfig(), *,
              resume: bool = False, progress: Callable[[str], None] | None = None) -> tuple[TrainConfig, LrSearch]:
    """The config at the learning rate the search chooses, and the search's record, which ``out/lr_search.json``
    holds; with ``resume``, a search already written there is read back (the resumed run then checks that its
    config and data are its checkpoint's), otherwise it is run again.

    Raises:
        RuntimeError: every candidate diverged.
    """
    if cfg.lr != AUTO:
        raise ValueError(f"search_lr chooses lr auto's rate, and this config's lr is {cfg.lr!r}")
    out = Path(out)
    written = out / LR_SEARCH_JSON
    if resume and written.is_file():
        record = LrSearch.from_dict(json.loads(written.read_text()))
        return dataclasses.replace(cfg, lr=record.chosen), record
    base = dataclasses.replace(cfg, lr=None).lr  # the kind's own default for this config
    epochs = min(search.epochs, cfg.epochs)
    rates = {f"lr{base * f:.3g}": base * f for f in search.factors}
    if len(rates) < len(search.factors):
        raise ValueError(f"factors {search.factors} give learning rates that print alike: choose distinct ones")
    t0 = time.perf_counter()
    tried = halving({name: dataclasses.replace(cfg, lr=lr, epochs=epochs) for name, lr in rates.items()}, data,
                    out / SCRATCH, min_epochs=search.min_epochs, reduction_factor=search.reduction_factor,
                    progress=progress)
    best = winner(tried)
    if best is None:
        raise RuntimeError(f"lr auto: every candidate diverged ({', '.join(rates)})")
    record = LrSearch(candidates=tuple(LrCandidate(lr=rates[name], val_rollout_rmse=t.val_rollout_rmse,
                                                   epochs=t.epochs, stopped=t.stopped) for name, t in tried.items()),
                      chosen=rates[best], epochs=epochs, seconds=time.perf_counter() - t0)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(written, json.dumps(record.to_dict(), indent=1))
    shutil.rmtree(out / SCRATCH, ignore_errors=True)
    return dataclasses.replace(cfg, lr=record.chosen), record


def _say(progress: Callable[[str], None] | None, name: str, t: Tried) -> None:
    if progress is not None:
        value = "diverged" if t.val_rollout_rmse is None else f"{t.val_rollout_rmse:.3g}"
        progress(f"{name}: {t.stopped}, best val rollout {value}")
