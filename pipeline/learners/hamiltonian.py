"""Hamiltonian learners: a conservative HNN and a port-Hamiltonian network.

Each defines an energy H(q, p) in physical units (J) and takes q' = dH/dp and p' = -dH/dq by
autograd with respect to the physical q and p, so the Hamiltonian structure is exact in physical
coordinates however the networks' inputs are scaled. Port-Hamiltonian models add
p' += -D(q) dH/dp + G(q) u with D positive semidefinite by construction.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import torch
from torch import nn

from pipeline.learners.base import Learner
from pipeline.learners.checks import check_coordinates, check_state
from pipeline.learners.config import LearnerConfig
from pipeline.learners.mlp import Heads, mlp, mlp_forward, mlp_vjp

Energy = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def energy_gradient(energy: Energy, q: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(dH/dq, dH/dp), each (..., n), of a batched energy (..., n), (..., n) -> (...,).

    Works under ``torch.no_grad`` and ``torch.inference_mode`` too (it enables grad locally and
    returns detached results); with grad enabled it keeps the graph (``create_graph``) so that
    losses on the field can be back-propagated to the parameters and gradcheck can differentiate it
    again.
    """
    keep_graph = torch.is_grad_enabled()
    if torch.is_inference_mode_enabled():  # inference tensors cannot enter autograd: copy them out
        with torch.inference_mode(False):
            dq, dp = energy_gradient(energy, q.clone(), p.clone())
        return dq, dp
    with torch.enable_grad():
        q = q if q.requires_grad else q.detach().requires_grad_(True)
        p = p if p.requires_grad else p.detach().requires_grad_(True)
        total = energy(q, p).sum()  # samples are independent, so the sum's gradient is per sample
        dq, dp = torch.autograd.grad(total, (q, p), create_graph=keep_graph, allow_unused=True)
    dq = torch.zeros_like(q) if dq is None else dq
    dp = torch.zeros_like(p) if dp is None else dp
    return dq, dp


def matvec(matrix: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
    """(..., a, b) @ (..., b) -> (..., a), as a product and a sum: a batch of small matrices goes through
    a batched matrix product several times slower, forward and back."""
    return (matrix * vector.unsqueeze(-2)).sum(-1)


def constant_input(config: LearnerConfig) -> nn.Parameter:
    """A trainable constant G (n, m) in scaled units, from a random (seeded) start, as for a linear layer:
    zero would make the loss's gradient the same for every entry's sign and hides whether u is wired at all."""
    return nn.Parameter(torch.randn(config.n, config.m) / config.m**0.5)


def dissipation(r: torch.Tensor, n: int, eps: float) -> torch.Tensor:
    """D = R R^T + eps I (..., n, n) from R's entries (..., n * n): positive semidefinite by construction."""
    r = r.unflatten(-1, (n, n))
    d = r @ r.transpose(-1, -2)
    if eps > 0:
        d = d + eps * torch.eye(n, dtype=d.dtype, device=d.device)
    return d


# Xavier gain of D's factor R: a small start (D ~ 1e-2) is a model that starts nearly conservative,
# rather than with random damping rates several times 1 / t_scale, which makes the untrained field
# stiff at the record interval (and implicit midpoint's fixed point diverge).
DISSIPATION_GAIN = 0.1


class InputMatrix(nn.Module):
    """G in scaled units, (..., n, m): an MLP of the scaled q, or a trainable constant.

    The physical input force is G_phys u = (p_scale / t_scale) * (G (u / u_scale)): linear in u, so
    zero control gives zero force.
    """

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__()
        self.n, self.m = config.n, config.m
        if config.constant_g:
            self.constant = constant_input(config)
            self.net = None
        else:
            self.constant = None
            self.net = mlp(config.n, config.n * config.m, config.hidden, config.activation)

    def forward(self, q_scaled: torch.Tensor) -> torch.Tensor:
        if self.net is None:
            return self.constant.expand(*q_scaled.shape[:-1], self.n, self.m)
        return self.net(q_scaled).unflatten(-1, (self.n, self.m))


class QuadraticForm(nn.Module):
    """1/2 z^T S z over (..., d) normalised coordinates, S = C C^T positive semidefinite, C starting at I."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.factor = nn.Parameter(torch.eye(dim))

    def matrix(self) -> torch.Tensor:
        lower = torch.tril(self.factor)
        return lower @ lower.transpose(-1, -2)

    def value_and_gradient(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(1/2 z^T S z (...,), S z (..., d))."""
        sz = matvec(self.matrix(), z)
        return 0.5 * (z * sz).sum(-1), sz


def energy_gain(config: LearnerConfig) -> float:
    """Xavier gain of a learned energy's output layer: a small residual beside the quadratic form with
    ``quadratic_init``."""
    return 0.1 if config.quadratic_init else 1.0


def energy_mlp(n_in: int, config: LearnerConfig) -> nn.Sequential:
    """A learned energy's MLP (``energy_gain``)."""
    return mlp(n_in, 1, config.hidden, config.activation, out_gain=energy_gain(config))


def energy_heads(config: LearnerConfig, first: dict[str, tuple[int, float]],
                 spread: dict[str, torch.Tensor] | None = None) -> Heads:
    """The q-dependent terms of a learned energy (``first``, then V(q)) as heads of one trunk of q."""
    return Heads(config.n, config.hidden, config.activation, {**first, "potential": (1, energy_gain(config))},
                 spread)


def port_heads(config: LearnerConfig) -> Heads:
    """The ports of a port-Hamiltonian model, R(q) of D = R R^T and G(q) (unless G is a constant), as heads
    of one trunk of q: a trunk of their own, so that the energy's features are not the ports'."""
    heads = {"dissipation": (config.n * config.n, DISSIPATION_GAIN)}
    if not config.constant_g:
        heads["input"] = (config.n * config.m, 1.0)
    return Heads(config.n, config.hidden, config.activation, heads)


def mlp_energy(net: nn.Sequential, quadratic: QuadraticForm | None,
               z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """An MLP energy of z (plus the quadratic form, if any) and its gradient in z: ((...,), (..., d))."""
    out, tape = mlp_forward(net, z)
    grad = mlp_vjp(net, tape, torch.ones_like(out))
    value = out.squeeze(-1)
    if quadratic is not None:
        q_value, q_grad = quadratic.value_and_gradient(z)
        value, grad = value + q_value, grad + q_grad
    return value, grad


class HamiltonianLearner(Learner):
    """Shared machinery: q' = dH/dp, p' = -dH/dq - D(q) dH/dp + G(q) u, all in physical units.

    Subclasses define ``_energy`` and optionally ``_damping`` and ``_input`` (``None``: absent), and
    may write out ``_energy_gradient`` (by default autograd of ``_energy``) or the whole field.
    """

    has_hamiltonian: ClassVar[bool] = True
    family: ClassVar[str] = "hamiltonian"
    # The fields are gradients of one energy: a step moves every field component at once through H,
    # and at the plain models' rate they learn several times slower.
    default_lr: ClassVar[float] = 1e-2

    def hamiltonian(self, x: torch.Tensor) -> torch.Tensor:
        """H(q, p) (J).

        Args:
            x: (..., 2n) state.

        Returns:
            (...,) energy.
        """
        x = check_state(x, self.n, self.q_scale)
        return self._energy(x[..., : self.n], x[..., self.n :])

    def dissipation_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """D(q) (N m s/rad), (..., n, n), positive semidefinite; zeros for a conservative model."""
        q = check_coordinates(q, self.n, self.q_scale)
        d = self._damping(q)
        return torch.zeros(*q.shape, self.n, dtype=q.dtype, device=q.device) if d is None else d

    def input_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """G(q) (N m per unit control), (..., n, m); zeros for a model without inputs."""
        q = check_coordinates(q, self.n, self.q_scale)
        g = self._input(q)
        return torch.zeros(*q.shape, self.m, dtype=q.dtype, device=q.device) if g is None else g

    def scaled_q(self, q: torch.Tensor) -> torch.Tensor:
        """(q - q_offset) / q_scale, the input of the q-dependent networks."""
        return (q - self.q_offset) / self.q_scale

    def _state_from_velocity(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        # p = M(q) q' with the model's own mass matrix (structured, physical): the momentum its H means.
        p = torch.linalg.solve(self.inverse_mass_matrix(q), qdot.unsqueeze(-1)).squeeze(-1)
        return torch.cat([q, p], dim=-1)

    def _energy(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _energy_gradient(self, q: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(dH/dq, dH/dp), each (..., n), in physical units."""
        return energy_gradient(self._energy, q, p)

    def _damping(self, q: torch.Tensor) -> torch.Tensor | None:
        return None

    def _input(self, q: torch.Tensor) -> torch.Tensor | None:
        return None

    def _field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        q, p = x[..., : self.n], x[..., self.n :]
        dh_dq, dh_dp = self._energy_gradient(q, p)
        qdot, pdot = dh_dp, -dh_dq
        damping = self._damping(q)
        if damping is not None:
            pdot = pdot - matvec(damping, qdot)
        gain = self._input(q)
        if gain is not None:
            pdot = pdot + matvec(gain, u)
        return torch.cat([qdot, pdot], dim=-1)

    # Scaled -> physical conversions that keep PSD-ness and linearity (congruence, diagonal scaling).

    def _physical_damping(self, d_scaled: torch.Tensor) -> torch.Tensor:
        """S D S with S = diag(sqrt(p_scale / q_scale)): D q' then scales like p_scale / t_scale."""
        derived = self._derived()
        if "damping_scale" not in derived:
            s = torch.sqrt(self.p_scale / self.q_scale)
            derived["damping_scale"] = s.unsqueeze(-1) * s
        return d_scaled * derived["damping_scale"]

    def _physical_input(self, g_scaled: torch.Tensor) -> torch.Tensor:
        """diag(p_scale / t_scale) G diag(1 / u_scale)."""
        derived = self._derived()
        if "force_scale" not in derived:
            derived["force_scale"] = (self.p_scale / self.t_scale).unsqueeze(-1)
        return g_scaled * derived["force_scale"] / self.u_scale


class HNN(HamiltonianLearner):
    """``hnn``: H(q, p) = energy_scale * MLP(scaled q, scaled p); conservative by construction.

    It ignores u (``uses_control = False``): a conservative model has no input port, so it can
    only fit unforced, undamped motion; the control argument is accepted (and shape-checked) so
    that all learners share one interface.
    """

    kind: ClassVar[str] = "hnn"
    uses_control: ClassVar[bool] = False
    # A free-form H(q, p) starts as a random surface with random minima, whose rollouts wander off:
    # T(p) + V(q) started near a quadratic starts as an oscillator at the data's own time scale, and
    # it is what lets phnn learn the finger at all (docs/training.md, training methods).
    default_options: ClassVar[dict] = {"quadratic_init": True, "separable": True}
    options: ClassVar[frozenset[str]] = frozenset({"quadratic_init", "separable"})

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config)
        n = config.n
        if config.separable:  # H = T(p) + V(q)
            self.kinetic_net, self.potential_net = energy_mlp(n, config), energy_mlp(n, config)
            quadratics = (QuadraticForm(n), QuadraticForm(n)) if config.quadratic_init else (None, None)
            self.kinetic_quadratic, self.potential_quadratic = quadratics
        else:
            self.energy_net = energy_mlp(2 * n, config)
            self.energy_quadratic = QuadraticForm(2 * n) if config.quadratic_init else None
        self._momentum_map(config)

    def _momentum_map(self, config: LearnerConfig) -> None:
        """``momentum_map``: P in p = diag(p_scale) P_s diag(t_scale / q_scale) q', with P_s trained from I."""
        self.momentum_map = nn.Parameter(torch.eye(config.n)) if config.momentum_map else None

    def _state_from_velocity(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        if self.momentum_map is None:
            raise ValueError(f"this {self.kind} learned on recorded momenta and has no map from q' to its own "
                             f"momentum: train it with --observations q")
        scaled = qdot * self.t_scale / self.q_scale
        p = self.p_scale * (scaled @ self.momentum_map.transpose(0, 1))
        return torch.cat([q, p], dim=-1)

    def _scaled_energy(self, q: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """H / energy_scale and its gradient in z = ((q - q_offset) / q_scale, (p - p_offset) / p_scale)."""
        z = self.normalised_inputs(torch.cat([q, p], dim=-1))
        if not self.config.separable:
            return mlp_energy(self.energy_net, self.energy_quadratic, z)
        t_value, t_grad = mlp_energy(self.kinetic_net, self.kinetic_quadratic, z[..., self.n :])
        v_value, v_grad = mlp_energy(self.potential_net, self.potential_quadratic, z[..., : self.n])
        return t_value + v_value, torch.cat([v_grad, t_grad], dim=-1)

    def _energy(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return self.energy_scale() * self._scaled_energy(q, p)[0]

    def _energy_gradient(self, q: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # H = E h(z): dH/dq = E dh/dz_q / q_scale, dH/dp = E dh/dz_p / p_scale.
        grad = self.energy_scale() * self._scaled_energy(q, p)[1] / self.state_scale()
        return grad[..., : self.n], grad[..., self.n :]


class PHNN(HNN):
    """``phnn``: the HNN's free-form H plus learned dissipation D(q) = R R^T and input matrix G(q).

    With a separable H = T(p) + V(q), T(p) and V(q) are MLPs of p and q; otherwise H(q, p) is one
    MLP. R(q) and G(q) are heads of one trunk of q (``port_heads``).
    """

    kind: ClassVar[str] = "phnn"
    uses_control: ClassVar[bool] = True
    options: ClassVar[frozenset[str]] = frozenset({"quadratic_init", "separable", "constant_g"})
    # As structured's (structured.py): from observed angles its dissipation grew as fast at 1e-2.
    observed_lr: ClassVar[float] = 3e-3

    def __init__(self, config: LearnerConfig) -> None:
        HamiltonianLearner.__init__(self, config)
        n = config.n
        if config.separable:  # H = T(p) + V(q)
            self.kinetic_net = energy_mlp(n, config)
            self.potential_net = energy_heads(config, {})
            quadratics = (QuadraticForm(n), QuadraticForm(n)) if config.quadratic_init else (None, None)
            self.kinetic_quadratic, self.potential_quadratic = quadratics
        else:
            self.energy_net = energy_mlp(2 * n, config)
            self.energy_quadratic = QuadraticForm(2 * n) if config.quadratic_init else None
        self.port_net = port_heads(config)
        self.input_constant = constant_input(config) if config.constant_g else None
        self._momentum_map(config)

    def _scaled_energy(self, q: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.normalised_inputs(torch.cat([q, p], dim=-1))
        if not self.config.separable:
            return mlp_energy(self.energy_net, self.energy_quadratic, z)
        return self._separable_energy(z, *self.potential_net(z[..., : self.n]))

    def _separable_energy(self, z: torch.Tensor, heads: dict[str, torch.Tensor],
                          tape: list) -> tuple[torch.Tensor, torch.Tensor]:
        """h(z) = T(z_p) + V(z_q) and its gradient in z, V from the trunk's heads already evaluated."""
        t_value, t_grad = mlp_energy(self.kinetic_net, self.kinetic_quadratic, z[..., self.n :])
        v = heads["potential"]
        v_value, v_grad = v.squeeze(-1), self.potential_net.vjp(tape, {"potential": torch.ones_like(v)})
        if self.potential_quadratic is not None:
            quad_value, quad_grad = self.potential_quadratic.value_and_gradient(z[..., : self.n])
            v_value, v_grad = v_value + quad_value, v_grad + quad_grad
        return t_value + v_value, torch.cat([v_grad, t_grad], dim=-1)

    def _gradient_and_heads(self, q: torch.Tensor,
                            p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """(dH/dq, dH/dp) in physical units and the ports' heads."""
        z = self.normalised_inputs(torch.cat([q, p], dim=-1))
        z_q = z[..., : self.n]  # the same as scaled_q(q): q_offset, q_scale
        if self.config.separable:
            grad = self._separable_energy(z, *self.potential_net(z_q))[1]
        else:
            grad = mlp_energy(self.energy_net, self.energy_quadratic, z)[1]
        grad = self.energy_scale() * grad / self.state_scale()
        return grad[..., : self.n], grad[..., self.n :], self.port_net(z_q)[0]

    def _field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return port_field(self, x, u)

    def _damping(self, q: torch.Tensor) -> torch.Tensor:
        return port_damping(self, self.port_net(self.scaled_q(q), ("dissipation",))[0])

    def _input(self, q: torch.Tensor) -> torch.Tensor:
        heads = {} if self.input_constant is not None else self.port_net(self.scaled_q(q), ("input",))[0]
        return port_input(self, heads, self.input_constant, q.shape[:-1])


def port_field(model: HamiltonianLearner, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """q' = dH/dp, p' = -dH/dq - D(q) q' + G(q) u of a model whose ports are heads of one trunk
    (``port_heads``; ``model._gradient_and_heads``, ``model.input_constant``), without forming D or G:
    D q' = S (R (R^T (S q')) + d_eps S q') with S = diag(sqrt(p_scale / q_scale)) (``_physical_damping``)."""
    n, m = model.n, model.m
    dh_dq, qdot, heads = model._gradient_and_heads(x[..., :n], x[..., n:])
    derived = model._derived()
    if "sqrt_damping_scale" not in derived:
        derived["sqrt_damping_scale"] = torch.sqrt(model.p_scale / model.q_scale)
    s = derived["sqrt_damping_scale"]
    r = heads["dissipation"].unflatten(-1, (n, n))
    v = s * qdot
    damped = (r * (r * v.unsqueeze(-1)).sum(-2).unsqueeze(-2)).sum(-1)  # R (R^T v)
    if model.config.d_eps > 0:
        damped = damped + model.config.d_eps * v
    u_scaled = u / model.u_scale
    if model.input_constant is not None:
        forced = u_scaled @ model.input_constant.transpose(-1, -2)
    else:
        forced = matvec(heads["input"].unflatten(-1, (n, m)), u_scaled)
    pdot = -dh_dq - s * damped + (model.p_scale / model.t_scale) * forced
    return torch.cat([qdot, pdot], dim=-1)


def port_damping(model: HamiltonianLearner, heads: dict[str, torch.Tensor]) -> torch.Tensor:
    """D(q) (physical units) from the ``dissipation`` head of ``port_heads``."""
    return model._physical_damping(dissipation(heads["dissipation"], model.n, model.config.d_eps))


def port_input(model: HamiltonianLearner, heads: dict[str, torch.Tensor], constant: torch.Tensor | None,
               lead: torch.Size) -> torch.Tensor:
    """G(q) (physical units), (*lead, n, m): the ``input`` head of ``port_heads``, or the constant G."""
    if constant is not None:
        return model._physical_input(constant.expand(*lead, model.n, model.m))
    return model._physical_input(heads["input"].unflatten(-1, (model.n, model.m)))
