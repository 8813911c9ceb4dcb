"""The torch learners (``pipeline.learners.LEARNERS``) as kinds: each trained by the one training loop
(``training.train``), loaded from its checkpoint's weights, rolled out by its own integrator.

A learner starts from its own state: the recorded one in its coordinates (``RolloutStart.arrays``, momenta or
velocities as its class says), or, from observations, its own map of an estimated (q, q') to that state.
Its rollout is compared in (q, p) with p MuJoCo's momenta: a velocity-state learner's q' mapped through
M(q), and from observations, whose momentum is the learner's own, M(q) times the rate of its predicted q.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import learners
from pipeline.data.dataset import sha256
from pipeline.learners.direct import Accel, NeuralODE, NextStateMLP
from pipeline.learners.hamiltonian import HNN, PHNN
from pipeline.learners.physical import Physical
from pipeline.learners.structured import Structured
from pipeline.records.run import RunRecord
from pipeline.runs.checkpoint import CHECKPOINT, DTYPES, LAST, Checkpoint, read_checkpoint
from pipeline.runs.kind import Frame, Kind, Prediction, Predictor, Progress, RolloutStart, Threshold
from pipeline.runs.predictions import learned_energy, predict, state_from_velocity, vector_field
from pipeline.training import train as training
from pipeline.training import tuning
from pipeline.training.config import AUTO, STRUCTURAL, TrainConfig

# What each torch learner is given beside the data: the knowledge ladder's rungs.
NOTHING, ENERGY, TOPOLOGY = "nothing", "energy structure", "the topology"


class LearnedPredictor(Predictor):
    """A trained learner in eval mode."""

    def __init__(self, learner: learners.Learner):
        self.learner = learner.eval()
        self.state = learner.state
        self.has_energy = learner.has_hamiltonian
        self.has_field = learner.has_vector_field
        # float32's roundoff (1e-7) needs a larger step than float64's for a Jacobian good to 1e-4
        self.difference_step = 1e-3 if next(learner.parameters()).dtype == torch.float32 else 1e-6

    def rollout(self, start: RolloutStart, steps: int, frame: Frame) -> Prediction:
        t0 = time.perf_counter()
        if start.estimate is not None:
            x0 = state_from_velocity(self.learner, *start.estimate)
        else:
            qk, sk = frame.coordinates.keys(self.state)[:2]
            x0 = np.concatenate([start.arrays[qk], start.arrays[sk]], axis=-1)
        pred = predict(self.learner, x0, start.ctrl[:, :steps], frame.dt)
        seconds = time.perf_counter() - t0
        n = pred.shape[-1] // 2
        own = learned_energy(self.learner, pred) if self.has_energy else None
        q = pred[..., :n]
        if start.estimate is not None:  # its own momentum is not MuJoCo's: M(q) times the rate of its q
            p = frame.momenta(q, np.gradient(q, frame.dt, axis=1))
        elif self.state == "velocity":
            p = frame.momenta(q, pred[..., n:])
        else:
            p = pred[..., n:]
        return Prediction(q=q, p=p, energy=own, seconds=seconds)

    def field(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return vector_field(self.learner, x, u)


def build_learner(checkpoint: Checkpoint, *, device: str = "cpu", dtype: torch.dtype | None = None) -> learners.Learner:
    """A torch learner with a checkpoint's weights.

    Args:
        checkpoint: a torch learner's ``checkpoint.pt`` (or ``last.pt``).
        device: where to build the model.
        dtype: its dtype; ``None`` keeps the one it was trained in.
    """
    cfg = TrainConfig.from_dict(dict(checkpoint.train_config))
    cls = learners.LEARNERS[cfg.kind]
    lcfg = learners.LearnerConfig.from_dict({**cls.legacy_config, **checkpoint.learner_config})
    model = learners.build(cfg.kind, lcfg, dtype=dtype or DTYPES[cfg.dtype], device=device)
    model.load_state_dict(checkpoint.weights)
    return model


def load_learner(run_dir: Path, *, device: str = "cpu", dtype: torch.dtype | None = None) -> learners.Learner:
    """The best model of a torch learner's run folder (``build_learner`` of its ``checkpoint.pt``)."""
    return build_learner(read_checkpoint(Path(run_dir) / CHECKPOINT), device=device, dtype=dtype)


class Learned(Kind):
    """One torch learner class (``TrainConfig``'s options), trained by the shared loop.

    Args:
        cls: the learner class (its own metadata: family, learning rates, the options it uses).
        given: what it is given beside the data.
        traits: what else the stages ask of it (``Kind``'s attributes of the same names: ``reference``,
            ``physics_informed``, ``first_order``, ``paper_baseline``, ``vs_plain``, ...).
    """

    options = TrainConfig

    TRAITS = frozenset({"reference", "physics_informed", "first_order", "paper_baseline", "energy_judged", "identifies",
                        "step_reference", "vs_plain"})

    def __init__(self, cls: type[learners.Learner], *, given: str, **traits: Any):
        unknown = set(traits) - self.TRAITS
        if unknown:
            raise TypeError(f"{cls.kind}: no trait(s) {sorted(unknown)}: expected some of {sorted(self.TRAITS)}")
        self.cls = cls
        self.name = cls.kind
        self.family = cls.family
        self.given = given
        for name, value in traits.items():
            setattr(self, name, value)
        self.default_lr = cls.default_lr
        self.multi_step = cls.has_vector_field  # the multi-step loss integrates a field
        self.takes_prior = cls.takes_prior
        # No prior, no MuJoCo rollouts in training, and the structural options of the other learners.
        self.unused = frozenset({"prior", "rollout_threads", *(set(STRUCTURAL) - cls.options)})

    def configure(self, options: Mapping[str, Any], *, preset: str | None = None) -> TrainConfig:
        self.check_options(options)
        return training.config(self.name, preset=preset, **options)

    def train(self, config: TrainConfig, data: Path, out: Path, *, resume: bool = False,
              progress: Progress | None = None) -> RunRecord:
        """Trains the run; with ``lr`` auto, at the learning rate a search on val chooses first
        (``training.tuning``), which its run.json records."""
        searched, key = None, self.key(config, sha256(data))
        if config.lr == AUTO:
            if resume and (Path(out) / LAST).is_file() and not (Path(out) / tuning.LR_SEARCH_JSON).is_file():
                raise ValueError(f"cannot resume {out} with --lr auto: it was trained at a learning rate of its own "
                                 f"(resume with its --lr, as its run.json records)")
            config, searched = tuning.search_lr(config, Path(data), Path(out), resume=resume)
        elif not resume:  # a fresh run at a rate of its own: an earlier run's search must not outlive it
            (Path(out) / tuning.LR_SEARCH_JSON).unlink(missing_ok=True)
        return training.train(config, Path(data), Path(out), resume=resume, progress=progress, lr_search=searched,
                              key=key)

    def load(self, checkpoint: Checkpoint, record: RunRecord, *, device: str = "cpu") -> LearnedPredictor:
        return LearnedPredictor(build_learner(checkpoint, device=device))

    def summary(self, record: RunRecord) -> str:
        reason = f"{self.name}: {record.start.reason}\n" if record.start is not None and record.start.reason else ""
        if record.lr_search is not None:
            s = record.lr_search
            pruned = sum(c.stopped.startswith("pruned") for c in s.candidates)
            reason += (f"{self.name}: lr auto chose {s.chosen:.3g} of {len(s.candidates)} candidates ({pruned} stopped "
                       f"early) in {s.seconds:.0f} s\n")
        return reason + super().summary(record)


# Every torch learner, in the order of tables: plain first, then the learned energies, then physics. Each
# structured one's benchmark targets: its median q RMSE at the reference horizon over the best plain learner's, at
# most the bound, on each split.
LEARNED = (
    Learned(NextStateMLP, given=NOTHING, reference=True, first_order=True, paper_baseline=True,
            step_reference=("one_sample",)),
    # the plain field learner, integrated as every field learner is: the multi-step steps' reference
    Learned(NeuralODE, given=NOTHING, reference=True, first_order=True, step_reference=("multi_step",)),
    Learned(Accel, given=NOTHING, reference=True),
    Learned(HNN, given=ENERGY, physics_informed=True, energy_judged=True),
    Learned(PHNN, given=ENERGY, physics_informed=True, vs_plain=(Threshold("phnn_vs_plain", "test", 2.0),)),
    Learned(Structured, given=ENERGY, physics_informed=True,
            vs_plain=(Threshold("structured_vs_plain", "test", 1.0),
                      Threshold("structured_vs_plain", "test_ood", 0.5))),
    Learned(Physical, given=TOPOLOGY, physics_informed=True, identifies=True,
            vs_plain=(Threshold("physical_vs_plain", "test", 0.2), Threshold("physical_vs_plain", "test_ood", 0.2))),
)
