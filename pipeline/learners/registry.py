"""Learners by name."""

from __future__ import annotations

import torch

from pipeline.learners.base import Learner
from pipeline.learners.config import LearnerConfig
from pipeline.learners.direct import NeuralODE, NextStateMLP
from pipeline.learners.hamiltonian import HNN, PHNN
from pipeline.learners.structured import Structured

LEARNERS: dict[str, type[Learner]] = {
    "nn": NextStateMLP,
    "node": NeuralODE,
    "hnn": HNN,
    "phnn": PHNN,
    "structured": Structured,
}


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
        ValueError: unknown kind, a config that is not a ``LearnerConfig``, or ``physical=True``
            for a kind other than ``structured``.
    """
    if kind not in LEARNERS:
        raise ValueError(f"unknown learner kind {kind!r}; expected one of {', '.join(LEARNERS)}")
    if not isinstance(config, LearnerConfig):
        raise ValueError(f"expected a LearnerConfig, got {type(config).__name__}")
    if config.physical and kind != "structured":
        raise ValueError(f"expected physical=True only with kind 'structured', got kind {kind!r}")
    model = LEARNERS[kind](config)
    model.to(device=device, dtype=dtype)
    model.reset_constants()
    return model
