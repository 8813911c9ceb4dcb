"""Training losses, each normalised by the model's scales so that every term is O(1).

Errors in q, p and their rates differ by orders of magnitude in physical units (rad vs 1e-2 N m s);
dividing each component by its scale weights them equally, which generalises the paper's eq. 11.
"""

from __future__ import annotations

import torch

from pipeline.learners.base import Learner
from pipeline.learners.checks import check_same_shape, check_tensor
from pipeline.learners.rollout import check_learner, rollout


def _normalised_mse(error: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return ((error / scale) ** 2).mean()


def derivative_loss(model: Learner, x: torch.Tensor, u: torch.Tensor, xdot_true: torch.Tensor) -> torch.Tensor:
    """Mean over samples and components of ((x'_pred - x'_true) / (q_scale, p_scale) * t_scale)^2.

    Args:
        model: a learner with a vector field (not ``nn``).
        x: (..., 2n) states.
        u: (..., m) controls.
        xdot_true: (..., 2n) measured (q', p') (rad/s, N m).

    Returns:
        () loss; 1 means an error of one rate scale in every component.
    """
    model = check_learner(model)
    predicted = model.vector_field(x, u)
    xdot_true = check_same_shape(xdot_true, "xdot_true", predicted, model.q_scale)
    return _normalised_mse(predicted - xdot_true, model.rate_scale())


def next_state_loss(
    model: Learner, x: torch.Tensor, u: torch.Tensor, x_next: torch.Tensor, dt: float, *, integrator: str | None = None
) -> torch.Tensor:
    """Mean of ((step(x, u, dt) - x_next) / (q_scale, p_scale))^2.

    Args:
        model: a learner.
        x: (..., 2n) states.
        u: (..., m) controls, held over the step.
        x_next: (..., 2n) states dt later.
        dt: record interval (s).
        integrator: as in ``Learner.step``.

    Returns:
        () loss in units of the state scales.
    """
    model = check_learner(model)
    predicted = model.step(x, u, dt, integrator=integrator)
    x_next = check_same_shape(x_next, "x_next", predicted, model.q_scale)
    return _normalised_mse(predicted - x_next, model.state_scale())


def rollout_loss(
    model: Learner, x_seq: torch.Tensor, u_seq: torch.Tensor, dt: float, *, integrator: str | None = None
) -> torch.Tensor:
    """Multi-step loss: integrate k steps from x_seq[:, 0] and match x_seq[:, 1:] (normalised MSE).

    Args:
        model: a learner.
        x_seq: (B, k + 1, 2n) recorded states.
        u_seq: (B, k, m) controls, ``u_seq[:, t]`` held from record t to t + 1.
        dt: record interval (s).
        integrator: as in ``rollout``.

    Returns:
        () loss in units of the state scales, averaged over all k predicted states.
    """
    model = check_learner(model)
    x_seq = check_tensor(x_seq, "x_seq", model.q_scale)
    if x_seq.ndim != 3 or x_seq.shape[1] < 2:
        raise ValueError(f"expected x_seq of shape (B, k + 1 >= 2, {2 * model.n}), got {tuple(x_seq.shape)}")
    u_seq = check_tensor(u_seq, "u_seq", model.q_scale)
    if u_seq.ndim != 3 or u_seq.shape[1] != x_seq.shape[1] - 1:
        raise ValueError(f"expected u_seq of shape ({x_seq.shape[0]}, {x_seq.shape[1] - 1}, {model.m}) "
                         f"(one control per step of x_seq), got {tuple(u_seq.shape)}")
    predicted = rollout(model, x_seq[:, 0], u_seq, dt, integrator=integrator)
    return _normalised_mse(predicted[:, 1:] - x_seq[:, 1:], model.state_scale())


def output_error_loss(model: Learner, x0: torch.Tensor, u_seq: torch.Tensor, q_seq: torch.Tensor, dt: float, *,
                      integrator: str | None = None) -> torch.Tensor:
    """Multi-step output error: integrate k steps from x0 and match the observed angles alone.

    What a learner can train on where only q is observed: no rate, momentum or exact state enters.

    Args:
        model: a learner.
        x0: (B, 2n) initial states in the model's own coordinates (``Learner.state_from_velocity``).
        u_seq: (B, k, m) controls, ``u_seq[:, t]`` held from record t to t + 1.
        q_seq: (B, k, n) the observed angles of records 1 .. k.
        dt: record interval (s).
        integrator: as in ``rollout``.

    Returns:
        () mean of ((q_pred - q_obs) / q_scale)^2 over the k predicted records.
    """
    return _output_error(model, x0, u_seq, q_seq, dt, integrator)[0]


def _output_error(model: Learner, x0: torch.Tensor, u_seq: torch.Tensor, q_seq: torch.Tensor, dt: float,
                  integrator: str | None) -> tuple[torch.Tensor, torch.Tensor, Learner]:
    """(the output error, the (B, k + 1, 2n) rollout, the checked learner) of ``output_error_loss``."""
    model = check_learner(model)
    q_seq = check_tensor(q_seq, "q_seq", model.q_scale)
    u_seq = check_tensor(u_seq, "u_seq", model.q_scale)
    if q_seq.ndim != 3 or q_seq.shape[-1] != model.n or q_seq.shape[:2] != u_seq.shape[:2]:
        raise ValueError(f"expected q_seq of shape ({u_seq.shape[0]}, {u_seq.shape[1]}, {model.n}) (one observation "
                         f"per control step), got {tuple(q_seq.shape)}")
    predicted = rollout(model, x0, u_seq, dt, integrator=integrator)
    return _normalised_mse(predicted[:, 1:, : model.n] - q_seq, model.q_scale), predicted, model


def shooting_loss(model: Learner, x0: torch.Tensor, u_seq: torch.Tensor, q_seq: torch.Tensor, dt: float,
                  x_next: torch.Tensor | None = None, *,
                  integrator: str | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Multiple shooting: the output error of windows from free starts, and their continuity with the next
    window's start.

    Each window is integrated k steps from its own start x0 (a parameter, where the caller fits it) and its
    predicted q matched to the observed angles, as in ``output_error_loss``; where the window ends at the
    next window's start ``x_next``, the state the rollout reaches there is matched to it. Where both terms
    vanish, the windows join into one trajectory of the model that passes through the observations.

    Args:
        model: a learner.
        x0: (B, 2n) the windows' starts in the model's own coordinates.
        u_seq: (B, k, m) controls, ``u_seq[:, t]`` held from record t to t + 1.
        q_seq: (B, k, n) the observed angles of records 1 .. k.
        dt: record interval (s).
        x_next: (B, 2n) the start of the window that begins where each ends (record k), in the model's
            coordinates, or None (no continuity term).
        integrator: as in ``rollout``.

    Returns:
        (output error, continuity): () mean of ((q_pred - q_obs) / q_scale)^2 over the k predicted records,
        and () mean of ((x_k - x_next) / (q_scale, p_scale))^2 over the windows and the 2n components (None
        without ``x_next``).
    """
    output, predicted, model = _output_error(model, x0, u_seq, q_seq, dt, integrator)
    if x_next is None:
        return output, None
    x_next = check_same_shape(x_next, "x_next", predicted[:, -1], model.q_scale)
    return output, _normalised_mse(predicted[:, -1] - x_next, model.state_scale())
