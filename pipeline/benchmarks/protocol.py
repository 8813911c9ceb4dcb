"""The benchmark protocol behind the README's headline: every learner tuned by one small search on val,
then trained with several seeds under one budget to a plateau, judged on test and test_ood.

For each dataset and kind (``pipeline.kinds.REGISTRY``; what the protocol asks of a kind is on it as data):

1. **Search** (seed 0, ``search_epochs``), for the kinds with a learning rate (``Kind.tunable``): the kind's
   default learning rate times each of ``lr_factors``; then, at the best of those, the multi-step loss with
   its horizon curriculum (``rollout_steps``, from 2 records) for the kinds with a field
   (``Kind.multi_step``). The setting with the best 1 s validation rollout wins. The same search, the same
   budget, for every learner.
2. **Seeds** (``seeds`` of them, ``epochs`` x ``steps_per_epoch`` gradient steps at most, plateau
   stopping): the chosen setting, trained again from each seed. A kind whose seeds give the same run
   (``Kind.deterministic``, a fitted MJCF) is fitted once, first, and the same run stands in every seed
   folder. With a ``prior``, a kind that fits it (``Kind.fits_prior``) does so, and the others that take a
   prior start from that fit; without such a kind, from the prior itself.
3. **Evaluation**: each seed's runs form a runs folder (``seed<k>/``) evaluated as ``make
   evaluate`` does, each rollout made once for all of them (``evaluate_seeds``); ``results.json``
   beside them holds, per learner, every seed's median q RMSE at each horizon on each split, their
   median and spread, the steps and seconds each run took, and the search that chose its setting.

Run folders are written under ``<out>/<dataset>/`` (``pipeline.benchmarks.benchmark``), and a run is found by its
key (its kind, dataset, options and code), so an interrupted benchmark resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

from pipeline.evaluation.targets import BENCHMARK_TARGET_SETS
from pipeline.kinds import REGISTRY
from pipeline.options import option, option_from
from pipeline.runs.kind import Kind
from pipeline.runs.options import OBSERVED
from pipeline.training.config import TrainConfig

SEARCHES = ("grid", "halving")
DEFAULT_SETTING = "default"  # the setting of a kind with nothing to search


def setting_name(lr_factor: float, rollout: int) -> str:
    return f"lr{lr_factor:.3g}x_roll{rollout}"


def parse_setting(name: str) -> tuple[float, int]:
    lr, roll = name.removeprefix("lr").split("x_roll")
    return float(lr), int(roll)


@dataclasses.dataclass(frozen=True)
class Protocol:
    """What every learner gets: the same search, seeds and budget.

    Every field but ``evaluate_kwargs`` and ``overrides`` is a flag of ``pipeline benchmark``; the training
    options passed on to every run are ``TrainConfig``'s own (``option_from``), with the protocol's defaults.
    """

    # The kinds benchmarked by default (Kind.benchmarked): not those that need a prior MJCF (the ladder's).
    learners: tuple[str, ...] = option(REGISTRY.where(lambda kind: kind.benchmarked),
                                       help="the learners, comma-separated (those that take a prior with --prior)")
    seeds: int = option(3, help="seeds per learner at its chosen setting")
    lr_factors: tuple[float, ...] = option((1 / 3, 1.0, 3.0), help="the search: the kind's default learning rate "
                                                                    "times these")
    # A curriculum 2 -> 4 -> 8 records: short windows first, so that an early model does not diverge.
    rollout_steps: int = option(8, help="the search's multi-step candidate, in records (0: none)")
    search_epochs: int = option(15, help="epochs of each search run")
    epochs: int = option_from(TrainConfig, "epochs", 40)
    steps_per_epoch: int = option_from(TrainConfig, "steps_per_epoch", 100)
    patience: int = option_from(TrainConfig, "patience", 8)  # under plateau stopping
    horizons_s: tuple[float, ...] = option((1.0, 5.0), help="evaluation horizons (s)", flag="horizons")
    evaluate_kwargs: tuple[tuple[str, Any], ...] = option((), help="evaluation options, e.g. "
                                                              "(('max_trajectories', 3),)", cli=False)
    # Settings a kind always trains with on this dataset, e.g. (("hnn", (("integrator", "midpoint"),)),).
    overrides: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = option((), help="LEARNER:FIELD=VALUE",
                                                                            cli=False)
    workers: int = option(0, help="local: parallel runs, each single-threaded (0: one per core); ray runs one "
                                  "per CPU of the cluster")
    # What the dataset is judged on is recorded here, never read from its name.
    judged_on: tuple[str, ...] = option((), help="the target sets the datasets are judged on, comma-separated, "
                                                 f"among {', '.join(BENCHMARK_TARGET_SETS)} (default: none)")
    # A data-efficiency sweep's size (pipeline.benchmarks.sweep); val, test and test_ood stay whole.
    train_trajectories: int = option_from(TrainConfig, "train_trajectories", 0)
    # What a real finger gives: every run trains on the observed angles alone (the multi-step output error).
    observations: str = option_from(TrainConfig, "observations", "exact")
    prior: str | None = option(None, help="the MJCF the kinds that take a prior fit or start from (a file, or a "
                                          "sysid run folder)")
    # Settings chosen elsewhere, e.g. (("nn", "lr1x_roll8"),): such a kind is not searched again (the ladder's
    # ablation trains the setting its own column chose, so that only the ablated option differs).
    settings: tuple[tuple[str, str], ...] = option((), help="LEARNER=SETTING", cli=False)
    # grid: every candidate trains its search_epochs (the lr factors, then the multi-step candidate at the best);
    # halving: every lr factor with and without the multi-step loss, the losers stopped early by successive halving
    # (pipeline.training.tuning.halving: Optuna's pruner, rungs at halving_min_epochs x 3^k), one job per kind.
    search: str = option("grid", help="the search: grid, or halving (successive halving stops the losers early)",
                         choices=SEARCHES)
    halving_min_epochs: int = option(2, help="halving: the first rung, in epochs")

    def __post_init__(self) -> None:
        unknown = [k for k in self.learners if k not in REGISTRY]
        if unknown or not self.learners:
            raise ValueError(f"unknown learners {unknown}: expected some of {tuple(REGISTRY)}")
        if self.observations == OBSERVED and not self.rollout_steps:
            raise ValueError("observations q trains on the multi-step output error: rollout_steps must be >= 1")
        if self.train_trajectories < 0:
            raise ValueError(f"train_trajectories must be >= 0, got {self.train_trajectories}")
        if self.search not in SEARCHES:
            raise ValueError(f"search must be one of {SEARCHES}, got {self.search!r}")
        if self.search == "halving" and self.halving_min_epochs >= self.search_epochs:
            raise ValueError(f"halving_min_epochs ({self.halving_min_epochs}) must be below search_epochs "
                             f"({self.search_epochs}): the first rung is where the losers stop")
        for name in ("seeds", "search_epochs", "epochs", "steps_per_epoch", "patience", "halving_min_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr_factors or min(self.lr_factors) <= 0:
            raise ValueError(f"lr_factors must be positive, got {self.lr_factors}")
        unknown = [s for s in self.judged_on if s not in BENCHMARK_TARGET_SETS]
        if unknown:
            raise ValueError(f"judged_on: unknown target set(s) {unknown}: expected some of "
                             f"{list(BENCHMARK_TARGET_SETS)}")
        for name, fields in self.overrides:  # refused here, not in a worker halfway through the search
            REGISTRY.check_options([REGISTRY[name].name], dict(fields))
        for name, setting in self.settings:
            if name not in REGISTRY or not REGISTRY[name].tunable:
                raise ValueError(f"settings: {name!r} is not a learner with a learning rate to search")
            try:
                parse_setting(setting)
            except ValueError:
                raise ValueError(f"settings: {name}={setting!r} is not a setting such as "
                                 f"{setting_name(1.0, 8)}") from None

    def to_dict(self) -> dict[str, Any]:
        out = {**dataclasses.asdict(self), "evaluate_kwargs": dict(self.evaluate_kwargs),
               "overrides": {k: dict(v) for k, v in self.overrides}, "settings": dict(self.settings)}
        # As the record of a protocol without them holds it (and as older records were written).
        grid = self.search == SEARCHES[0]
        unset = {"prior": self.prior is None, "settings": not self.settings, "search": grid,
                 "halving_min_epochs": grid}
        return {k: v for k, v in out.items() if not unset.get(k, False)}

    @property
    def max_steps(self) -> int:
        """Each seed's step cap: the budget a run that never plateaus ends on."""
        return self.epochs * self.steps_per_epoch

    @property
    def pool_size(self) -> int:
        return self.workers or os.cpu_count() or 1

    def kinds(self) -> list[Kind]:
        return [REGISTRY[k] for k in self.learners]


