"""Learners by name."""

from __future__ import annotations

import torch

from pipeline.learners.base import Learner
from pipeline.learners.config import LearnerConfig
from pipeline.learners.direct import Accel, NeuralODE, NextStateMLP
from pipeline.learners.hamiltonian import HNN, PHNN
from pipeline.learners.physical import Physical
from pipeline.learners.structured import Structured

# Each kind once, with its metadata (family, objective, default learning rate) on its class; this
# order is the order of tables and figures: plain first, then the learned energies, then physics.
LEARNERS: dict[str, type[Learner]] = {cls.kind: cls for cls in (NextStateMLP, NeuralODE, Accel, HNN, PHNN,
                                                               Structured, Physical)}


def build(
    kind: str, config: LearnerConfig, *, dtype: torch.dtype | None = None, device: torch.device | str | None = None
) -> Learner:
    """A freshly initialised learner.

    Weights are drawn in torch's default dtype from its global generator, so ``torch.manual_seed``
    makes them reproducible and a float64 model has the same initial weights as a float32 one.
    The config's constants (scales, constraint matrix) are then created exactly in ``dtype``.

    Args:
        kind: a key of ``LEARNERS``.
        config: architecture and scales.
        dtype: parameter and buffer dtype; ``None`` keeps torch's default (float32).
        device: where the model lives; ``None`` keeps the CPU.

    Raises:
        ValueError: unknown kind, or a config that is not a ``LearnerConfig``.
    """
    if kind not in LEARNERS:
        raise ValueError(f"unknown learner kind {kind!r}; expected one of {', '.join(LEARNERS)}")
    if not isinstance(config, LearnerConfig):
        raise ValueError(f"expected a LearnerConfig, got {type(config).__name__}")
    model = LEARNERS[kind](config)
    model.to(device=device, dtype=dtype)
    model.reset_constants()
    return model
