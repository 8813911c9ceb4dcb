"""Validation of the learners' tensor inputs, done once at the public boundary."""

from __future__ import annotations

import math

import torch

from pipeline.learners.config import INTEGRATORS


def check_tensor(value: object, name: str, like: torch.Tensor) -> torch.Tensor:
    """A floating tensor with the dtype and device of ``like`` (the model's buffers)."""
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"expected {name} to be a torch.Tensor, got {type(value).__name__}")
    if value.dtype != like.dtype:
        raise ValueError(f"expected {name} of dtype {like.dtype} (the model's; convert one with .to()), "
                         f"got {value.dtype}")
    if value.device != like.device:
        raise ValueError(f"expected {name} on device {like.device} (the model's), got {value.device}")
    return value


def check_state(x: object, n: int, like: torch.Tensor, name: str = "x") -> torch.Tensor:
    """A state tensor (..., 2n): q then p."""
    x = check_tensor(x, name, like)
    if x.ndim < 1 or x.shape[-1] != 2 * n:
        raise ValueError(f"expected {name} of shape (..., {2 * n}) (q then p for n={n}), got {tuple(x.shape)}")
    return x


def check_control(u: object, m: int, x: torch.Tensor, like: torch.Tensor, name: str = "u") -> torch.Tensor:
    """A control tensor (..., m) with the same leading shape as the state ``x``."""
    u = check_tensor(u, name, like)
    expected = (*x.shape[:-1], m)
    if tuple(u.shape) != expected:
        raise ValueError(f"expected {name} of shape {expected} (x's leading shape, then m={m}), got {tuple(u.shape)}")
    return u


def check_same_shape(value: object, name: str, reference: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """A tensor shaped exactly like ``reference``."""
    value = check_tensor(value, name, like)
    if value.shape != reference.shape:
        raise ValueError(f"expected {name} of shape {tuple(reference.shape)}, got {tuple(value.shape)}")
    return value


def check_dt(dt: object) -> float:
    """A positive finite time step (s) as a Python float."""
    try:
        value = float(dt)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise ValueError(f"expected dt as a positive number of seconds, got {dt!r}") from err
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"expected a positive finite dt (s), got {dt!r}")
    return value


def check_integrator(name: object) -> str:
    """One of ``INTEGRATORS``."""
    if name not in INTEGRATORS:
        raise ValueError(f"expected integrator among {INTEGRATORS}, got {name!r}")
    return name  # type: ignore[return-value]


def check_coordinates(q: object, n: int, like: torch.Tensor, name: str = "q") -> torch.Tensor:
    """A joint-coordinate tensor (..., n)."""
    q = check_tensor(q, name, like)
    if q.ndim < 1 or q.shape[-1] != n:
        raise ValueError(f"expected {name} of shape (..., {n}), got {tuple(q.shape)}")
    return q
