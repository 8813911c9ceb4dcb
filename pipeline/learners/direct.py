"""Learners without physical structure: the paper's next-state baseline, a neural ODE and a second-order MLP."""

from __future__ import annotations

from typing import ClassVar

import torch

from pipeline.learners.base import Learner
from pipeline.learners.config import LearnerConfig
from pipeline.learners.mlp import mlp


class NextStateMLP(Learner):
    """``nn``: the paper's baseline, a tanh MLP (q, p, u) -> increment of the state over one step.

    ``step`` returns x + (q_scale, p_scale) * (dt / t_scale) * mlp(normalised q, p, u). The factor
    dt / t_scale only keeps the network's output O(1) (an increment over dt is ~ dt / t_scale
    scales); the network does not see dt, so it is accurate only at the record interval it was
    trained on. It has no vector field: ``substeps`` does not apply and only the integrator
    ``"rk4"`` (the default, meaning "the model's own step") is accepted. It trains on next states
    (``next_state_loss``).
    """

    kind: ClassVar[str] = "nn"
    family: ClassVar[str] = "plain"
    objective: ClassVar[str] = "next_state"
    default_lr: ClassVar[float] = 3e-3
    has_vector_field: ClassVar[bool] = False

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config)
        if config.integrator != "rk4":
            raise ValueError(f"expected integrator 'rk4' for nn (its step is learned, there is nothing to "
                             f"integrate), got {config.integrator!r}")
        self.net = mlp(2 * config.n + config.m, 2 * config.n, config.hidden, config.activation)

    def vector_field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError("nn predicts next states directly and has no vector field; use step(x, u, dt)"
                                  " and next_state_loss, or a kind with has_vector_field = True")

    def resolve_integrator(self, integrator: str | None) -> str:
        name = super().resolve_integrator(integrator)
        if name != "rk4":
            raise ValueError(f"expected integrator None or 'rk4' for nn (it has no vector field to integrate), "
                             f"got {name!r}")
        return name

    def _step(self, x: torch.Tensor, u: torch.Tensor, dt: float, integrator: str) -> torch.Tensor:
        increment = self.net(self.normalised_inputs(x, u))
        return x + self.state_scale() * (dt / self.t_scale) * increment


class NeuralODE(Learner):
    """``node``: an MLP vector field (q, p, u) -> (q', p'), integrated like the Hamiltonian models.

    q' = net_q * q_scale / t_scale and p' = net_p * p_scale / t_scale, so the network's outputs are
    O(1) while the field is in physical units. No structure: it may create or dissipate energy.
    """

    kind: ClassVar[str] = "node"
    family: ClassVar[str] = "plain"
    default_lr: ClassVar[float] = 3e-3

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config)
        self.net = mlp(2 * config.n + config.m, 2 * config.n, config.hidden, config.activation)

    def _field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.rate_scale() * self.net(self.normalised_inputs(x, u))


class Accel(Learner):
    """``accel``: the second-order plain baseline: x = (q, q'), q' exact, q'' = MLP(q, q', u).

    Gruver et al. (2022) find that most of what Hamiltonian networks gain comes from this
    second-order structure rather than from symplecticity, so a fair comparison includes it. The
    state's second half is the velocity (``state = "velocity"``): the scales' "p" entries are
    velocity scales, and the evaluation maps q' to MuJoCo's momentum. q'' = a_scale * net, with
    a_scale = v_scale / t_scale, keeps the network's output O(1).
    """

    kind: ClassVar[str] = "accel"
    family: ClassVar[str] = "plain"
    state: ClassVar[str] = "velocity"
    default_lr: ClassVar[float] = 3e-3

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config)
        self.net = mlp(2 * config.n + config.m, config.n, config.hidden, config.activation)

    def _field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        velocity = x[..., self.n :]
        acceleration = self.rate_scale()[self.n :] * self.net(self.normalised_inputs(x, u))
        return torch.cat([velocity, acceleration], dim=-1)
