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
from pipeline.records.run import LrCandidate, LrSearch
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


def search_lr(cfg: TrainConfig, data: Path, out: Path, search: SearchConfig = SearchConfig(), *,
              progress: Callable[[str], None] | None = None) -> tuple[TrainConfig, LrSearch]:
    """The config at the learning rate the search chooses, and the search's record; ``out/lr_search.json`` holds
    it (a search already written there is read back, not run again).

    Raises:
        RuntimeError: every candidate diverged.
    """
    import optuna

    if cfg.lr != AUTO:
        raise ValueError(f"search_lr chooses lr auto's rate, and this config's lr is {cfg.lr!r}")
    out = Path(out)
    written = out / LR_SEARCH_JSON
    if written.is_file():
        record = LrSearch.from_dict(json.loads(written.read_text()))
        return dataclasses.replace(cfg, lr=record.chosen), record
    base = dataclasses.replace(cfg, lr=None).lr  # the kind's own default for this config
    epochs = min(search.epochs, cfg.epochs)
    trial_cfg = dataclasses.replace(cfg, epochs=epochs, val_every=1, tensorboard=False)
    t0 = time.perf_counter()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.GridSampler(
        {"factor": list(search.factors)}, seed=0), pruner=optuna.pruners.SuccessiveHalvingPruner(
            min_resource=search.min_epochs, reduction_factor=search.reduction_factor))
    for factor in search.factors:  # in the order given, not the grid sampler's
        study.enqueue_trial({"factor": factor})
    tried: dict[float, LrCandidate] = {}

    def objective(trial: Any) -> float:
        lr = base * trial.suggest_categorical("factor", list(search.factors))
        folder = out / SCRATCH / f"lr{lr:.3g}"
        best = math.inf

        def report(record: Mapping[str, Any]) -> None:
            nonlocal best
            value = record.get("val_rollout_rmse")
            if value is None:
                return
            best = min(best, value) if math.isfinite(value) else best
            trial.report(value if math.isfinite(value) else math.inf, record["epoch"] + 1)
            if trial.should_prune():
                raise _Pruned(record["epoch"] + 1)

        try:
            run = train(dataclasses.replace(trial_cfg, lr=lr), data, folder, progress=report)
            value = run.best.val_rollout_rmse
            tried[lr] = LrCandidate(lr=lr, val_rollout_rmse=value, epochs=len(run.history), stopped=run.stopped)
        except _Pruned as stop:
            tried[lr] = LrCandidate(lr=lr, val_rollout_rmse=best if math.isfinite(best) else None, epochs=stop.epochs,
                                    stopped=f"pruned at epoch {stop.epochs}")
            _say(progress, tried[lr])
            raise optuna.TrialPruned() from None
        except RunFailed as err:  # diverged: infinitely wrong
            tried[lr] = LrCandidate(lr=lr, val_rollout_rmse=None, epochs=0, stopped=f"diverged: {err}")
            value = math.inf
        _say(progress, tried[lr])
        return value if value is not None and math.isfinite(value) else math.inf

    study.optimize(objective, n_trials=len(search.factors))
    finite = {lr: c.val_rollout_rmse for lr, c in tried.items() if c.val_rollout_rmse is not None
              and math.isfinite(c.val_rollout_rmse) and not c.stopped.startswith("pruned")}
    if not finite:
        raise RuntimeError(f"lr auto: every candidate diverged ({', '.join(f'{lr:.3g}' for lr in tried)})")
    chosen = min(finite, key=finite.get)
    record = LrSearch(candidates=tuple(tried[base * f] for f in search.factors), chosen=chosen, epochs=epochs,
                      seconds=time.perf_counter() - t0)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(written, json.dumps(record.to_dict(), indent=1))
    shutil.rmtree(out / SCRATCH, ignore_errors=True)
    return dataclasses.replace(cfg, lr=chosen), record


def _say(progress: Callable[[str], None] | None, c: LrCandidate) -> None:
    if progress is not None:
        value = "diverged" if c.val_rollout_rmse is None else f"{c.val_rollout_rmse:.3g}"
        progress(f"lr {c.lr:.3g}: {c.stopped}, best val rollout {value}")
