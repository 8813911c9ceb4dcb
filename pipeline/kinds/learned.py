"""The torch learners (``pipeline.learners.LEARNERS``) as kinds: each trained by the one training loop
(``training.train``), loaded from its checkpoint's weights, rolled out by its own integrator.

A learner starts from its own state: the recorded one in its coordinates (``Start.arrays``, momenta or
velocities as its class says), or, from observations, its own map of an estimated (q, q') to that state.
Its rollout is compared in (q, p) with p MuJoCo's momenta: a velocity-state learner's q' mapped through
M(q), and from observations, whose momentum is the learner's own, M(q) times the rate of its predicted q.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import learners
from pipeline.records.run import RunRecord
from pipeline.runs.checkpoint import CHECKPOINT, DTYPES, LAST, Checkpoint, read_checkpoint
from pipeline.runs.kind import Frame, Kind, Model, Prediction, Start
from pipeline.runs.predictions import learned_energy, predict, state_from_velocity, vector_field
from pipeline.training import train as training
from pipeline.training import tuning
from pipeline.training.config import AUTO, TRAIN_FIELDS, TrainConfig


class LearnedModel(Model):
    """A trained learner in eval mode."""

    def __init__(self, learner: learners.Learner):
        self.learner = learner.eval()
        self.state = learner.state
        self.has_energy = learner.has_hamiltonian
        self.has_field = learner.has_vector_field
        # float32's roundoff (1e-7) needs a larger step than float64's for a Jacobian good to 1e-4
        self.difference_step = 1e-3 if next(learner.parameters()).dtype == torch.float32 else 1e-6

    def rollout(self, start: Start, steps: int, frame: Frame) -> Prediction:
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
    """One torch learner class (``TrainConfig``'s options), trained by the shared loop."""

    options = TrainConfig

    def __init__(self, cls: type[learners.Learner]):
        self.cls = cls
        self.name = cls.kind
        self.family = cls.family
        self.default_lr = cls.default_lr
        self.multi_step = cls.has_vector_field  # the multi-step loss integrates a field
        self.takes_prior = cls.takes_prior

    def configure(self, options: Mapping[str, Any], *, preset: str | None = None) -> TrainConfig:
        return training.config(self.name, preset=preset, **{k: v for k, v in options.items() if k in TRAIN_FIELDS})

    def train(self, config: TrainConfig, data: Path, out: Path, *, resume: bool = False,
              progress: Callable[[Mapping[str, Any]], None] | None = None) -> RunRecord:
        """Trains the run; with ``lr`` auto, at the learning rate a search on val chooses first
        (``training.tuning``), which its run.json records."""
        searched = None
        if config.lr == AUTO:
            if resume and (Path(out) / LAST).is_file() and not (Path(out) / tuning.LR_SEARCH_JSON).is_file():
                raise ValueError(f"cannot resume {out} with --lr auto: it was trained at a learning rate of its own "
                                 f"(resume with its --lr, as its run.json records)")
            config, searched = tuning.search_lr(config, Path(data), Path(out), resume=resume)
        elif not resume:  # a fresh run at a rate of its own: an earlier run's search must not outlive it
            (Path(out) / tuning.LR_SEARCH_JSON).unlink(missing_ok=True)
        return training.train(config, Path(data), Path(out), resume=resume, progress=progress, lr_search=searched)

    def load(self, checkpoint: Checkpoint, record: RunRecord, *, device: str = "cpu") -> LearnedModel:
        return LearnedModel(build_learner(checkpoint, device=device))

    def summary(self, record: RunRecord) -> str:
        reason = f"{self.name}: {record.start.reason}\n" if record.start is not None and record.start.reason else ""
        if record.lr_search is not None:
            s = record.lr_search
            pruned = sum(c.stopped.startswith("pruned") for c in s.candidates)
            reason += (f"{self.name}: lr auto chose {s.chosen:.3g} of {len(s.candidates)} candidates ({pruned} stopped "
                       f"early) in {s.seconds:.0f} s\n")
        return reason + super().summary(record)


KINDS = tuple(Learned(cls) for cls in learners.LEARNERS.values())
