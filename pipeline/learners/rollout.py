"""Batched multi-step prediction under piecewise-constant controls."""

from __future__ import annotations

import torch

from pipeline.learners.base import Learner
from pipeline.learners.checks import check_dt, check_tensor


def check_learner(model: object) -> Learner:
    """A ``Learner`` instance."""
    if not isinstance(model, Learner):
        raise ValueError(f"expected a Learner (from pipeline.learners.build), got {type(model).__name__}")
    return model


def rollout(
    model: Learner, x0: torch.Tensor, controls: torch.Tensor, dt: float, *, integrator: str | None = None
) -> torch.Tensor:
    """States from x0 under controls, each held constant over its step.

    The loop calls the same unchecked step as ``model.step`` (inputs are validated once here), so
    the result equals repeated ``step`` calls exactly. Under ``torch.no_grad`` it is an evaluation
    rollout; with grad enabled it back-propagates through every step (multi-step training losses).

    Args:
        model: a learner.
        x0: (B, 2n) initial states (q rad, p N m s).
        controls: (B, T, m) controls; ``controls[:, t]`` acts from state t to state t + 1.
        dt: step (s), the record interval.
        integrator: ``"rk4"`` or ``"midpoint"``; ``None`` uses ``model.integrator``.

    Returns:
        (B, T + 1, 2n) states, ``states[:, 0] == x0``.
    """
    model = check_learner(model)
    x0 = check_tensor(x0, "x0", model.q_scale)
    controls = check_tensor(controls, "controls", model.q_scale)
    if x0.ndim != 2 or x0.shape[1] != 2 * model.n:
        raise ValueError(f"expected x0 of shape (B, {2 * model.n}), got {tuple(x0.shape)}")
    if controls.ndim != 3 or controls.shape[0] != x0.shape[0] or controls.shape[2] != model.m:
        raise ValueError(f"expected controls of shape ({x0.shape[0]}, T, {model.m}) (B from x0), "
                         f"got {tuple(controls.shape)}")
    dt, integrator = check_dt(dt), model.resolve_integrator(integrator)
    states, x = [x0], x0
    for t in range(controls.shape[1]):
        x = model._step(x, controls[:, t], dt, integrator)
        states.append(x)
    return torch.stack(states, dim=1)
