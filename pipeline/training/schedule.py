"""The learning-rate schedule every trained kind uses: a cosine decay from the starting rate to a final one."""

from __future__ import annotations

import math

import torch


def cosine_lr(step: int, *, total_steps: int, lr: float, lr_final: float) -> float:
    """The learning rate after ``step`` optimiser steps: cosine decay from ``lr`` to ``lr_final``
    over ``total_steps``, then ``lr_final``."""
    return lr_final + (lr - lr_final) * 0.5 * (1 + math.cos(math.pi * min(step, total_steps) / total_steps))


def cosine_schedule(opt: torch.optim.Optimizer, *, total_steps: int, lr: float,
                    lr_final: float) -> torch.optim.lr_scheduler.LambdaLR:
    """Every parameter group's rate scaled as ``cosine_lr`` scales ``lr`` (a group of its own rate keeps its ratio
    to the first)."""
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: cosine_lr(s, total_steps=total_steps, lr=lr, lr_final=lr_final) / lr)
