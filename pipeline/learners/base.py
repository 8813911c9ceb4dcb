"""The interface all learners share, and the scale buffers they all carry."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import torch
from torch import nn

from pipeline.learners.checks import (
    check_control,
    check_coordinates,
    check_dt,
    check_integrator,
    check_same_shape,
    check_state,
)
from pipeline.learners.config import LearnerConfig
from pipeline.learners.integrate import midpoint_step, rk4_step


class Learner(nn.Module):
    """A learned model of joint dynamics x = (q, p) under controls u, in physical units.

    Subclasses implement ``_field`` (the vector field, unchecked) or override ``_step``. Public
    methods validate their inputs once and then call the unchecked versions, so ``rollout`` checks
    a whole sequence once and then steps exactly as ``step`` does.

    Buffers (in ``state_dict``, moved by ``.to()``): ``q_scale`` (n,) rad, ``p_scale`` (n,) N m s,
    ``u_scale`` (m,) N, ``t_scale`` () s, ``q_offset``, ``p_offset``, ``u_offset``.

    Class attributes (each kind's metadata, read by training, evaluation and the benchmarks):
        kind: the name in ``LEARNERS``.
        family: ``"plain"`` (no physical structure), ``"hamiltonian"`` (a learned energy),
            ``"physical"`` (physical parameters in a fixed port-Hamiltonian form) or ``"mjcf"`` (started
            from a prior MJCF's parameters).
        topology: whether it is handed the mechanism's topology (the couplings, the constraint
            matrix) and has physical parameters J, K, B, k, b (``init``, ``hold``, ``constant_force``).
        objective: the default one-sample training target: ``"derivative"`` matches the recorded
            (q', p') (``derivative_loss``), ``"next_state"`` the next recorded state
            (``next_state_loss``).
        default_lr: Adam's learning rate when none is given, as measured on the default data.
        observed_lr: the same from observed angles alone (``--observations q``), where it differs
            (None: ``default_lr``).
        default_options: training options (``TrainConfig`` fields) this kind uses unless told
            otherwise, each measured to help it on the default data's validation split.
        options: the structural training options it uses (``constant_g``, ``init``, ``constant_force``, ``hold``,
            ``quadratic_init``, ``separable``): the others do nothing to it, and a run asked for one is refused.
        state: the second half of x: ``"momentum"`` (x = (q, p), the Hamiltonian family's canonical
            coordinates) or ``"velocity"`` (x = (q, q'), second-order models).
        has_vector_field: whether ``vector_field`` exists (all but ``nn``).
        has_hamiltonian: whether ``hamiltonian`` exists.
        uses_control: whether u affects the dynamics (``hnn`` ignores it).
        takes_prior: whether it starts from a prior MJCF (none of the torch learners: the MuJoCo-backed kinds do).
        identifies: whether its trained parameters are the mechanism's own (J, K, B, k, b), reported against the
            MJCF's as an identification.
        legacy_config: ``LearnerConfig`` values that a checkpoint written before a field was recorded implies.
    """

    kind: ClassVar[str] = ""
    family: ClassVar[str] = "plain"
    objective: ClassVar[str] = "derivative"
    default_lr: ClassVar[float] = 3e-3
    observed_lr: ClassVar[float | None] = None
    state: ClassVar[str] = "momentum"
    topology: ClassVar[bool] = False
    default_options: ClassVar[dict[str, Any]] = {}
    options: ClassVar[frozenset[str]] = frozenset()
    has_vector_field: ClassVar[bool] = True
    has_hamiltonian: ClassVar[bool] = False
    uses_control: ClassVar[bool] = True
    takes_prior: ClassVar[bool] = False
    identifies: ClassVar[bool] = False
    legacy_config: ClassVar[dict[str, Any]] = {}

    q_scale: torch.Tensor
    p_scale: torch.Tensor
    u_scale: torch.Tensor
    t_scale: torch.Tensor
    q_offset: torch.Tensor
    p_offset: torch.Tensor
    u_offset: torch.Tensor

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__()
        self.config = config
        self.n, self.m = config.n, config.m
        self.integrator = config.integrator
        self.substeps = config.substeps
        for name, value in self._constants().items():
            self.register_buffer(name, value.to(torch.get_default_dtype()))
        self.register_load_state_dict_post_hook(lambda module, _: module._forget_derived())

    # Constants: buffers that depend on the config only.

    def _constants(self) -> dict[str, torch.Tensor]:
        """Buffers computed from the config alone, as exact float64 CPU tensors (subclasses extend)."""
        scales = self.config.scales
        names = ("q_scale", "p_scale", "u_scale", "t_scale", "q_offset", "p_offset", "u_offset")
        return {name: torch.tensor(getattr(scales, name), dtype=torch.float64) for name in names}

    def reset_constants(self) -> None:
        """Re-creates the config's buffers (scales, ...) exactly in the model's current dtype and device.

        ``build(..., dtype=torch.float64)`` calls it. After a plain ``.to(torch.float64)`` the
        buffers are float32 values widened (0.7 becomes 0.699999988); call this to make them exact.
        """
        like = self.q_scale
        for name, value in self._constants().items():
            setattr(self, name, value.to(dtype=like.dtype, device=like.device))
        self._forget_derived()

    # Scale helpers (physical units), derived from the buffers. Learned rollouts are bound by the
    # per-operation overhead of small tensors, so the derived tensors are computed once and reused
    # by every field evaluation; they are dropped whenever the buffers may change (``.to()``,
    # ``load_state_dict``, ``reset_constants``), so a loaded state_dict stays consistent.

    def _derived(self) -> dict[str, torch.Tensor]:
        cache = self.__dict__.get("_derived_cache")
        if cache is None:
            state = torch.cat([self.q_scale, self.p_scale])
            cache = {
                "state_scale": state,
                "rate_scale": state / self.t_scale,
                "energy_scale": torch.exp(torch.log(self.q_scale * self.p_scale).mean()) / self.t_scale,
                "state_offset": torch.cat([self.q_offset, self.p_offset]),
            }
            self.__dict__["_derived_cache"] = cache
        return cache

    def _forget_derived(self) -> None:
        self.__dict__.pop("_derived_cache", None)

    def _apply(self, fn, recurse=True):  # .to(), .double(), .cuda() move the buffers
        self._forget_derived()
        return super()._apply(fn, recurse)

    def state_scale(self) -> torch.Tensor:
        """(2n,) scale of x = (q, p): rad then N m s."""
        return self._derived()["state_scale"]

    def rate_scale(self) -> torch.Tensor:
        """(2n,) scale of dx/dt: rad/s then N m."""
        return self._derived()["rate_scale"]

    def energy_scale(self) -> torch.Tensor:
        """() energy scale (J): geometric mean over coordinates of q_scale * p_scale, over t_scale.

        H = energy_scale * net(...) gives q' = dH/dp ~ q_scale / t_scale with an O(1) network.
        """
        return self._derived()["energy_scale"]

    def normalised_inputs(self, x: torch.Tensor, u: torch.Tensor | None = None) -> torch.Tensor:
        """(..., 2n[+m]) network inputs ((q - q_offset) / q_scale, (p - p_offset) / p_scale[, u ...])."""
        derived = self._derived()
        z = (x - derived["state_offset"]) / derived["state_scale"]
        if u is None:
            return z
        return torch.cat([z, (u - self.u_offset) / self.u_scale], dim=-1)

    # Public, validated interface.

    def vector_field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """dx/dt = (q', p') at state x under control u.

        Args:
            x: (..., 2n) state (q rad, p N m s).
            u: (..., m) control (N or N m), same leading shape as x.

        Returns:
            (..., 2n) (q' rad/s, p' N m).
        """
        x, u = self._check_inputs(x, u)
        return self._field(x, u)

    def step(self, x: torch.Tensor, u: torch.Tensor, dt: float, *, integrator: str | None = None) -> torch.Tensor:
        """State after ``dt`` with u held constant.

        Args:
            x: (..., 2n) state.
            u: (..., m) control.
            dt: step (s).
            integrator: ``"rk4"`` or ``"midpoint"``; ``None`` uses ``self.integrator``.

        Returns:
            (..., 2n) next state.
        """
        x, u = self._check_inputs(x, u)
        return self._step(x, u, check_dt(dt), self.resolve_integrator(integrator))

    def state_from_velocity(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        """The learner's own state x = (q, s) at angles q moving at q' (where only q is observed).

        Here s = q': the state of a second-order model (``accel``), and the second coordinate of a
        black box (``nn``, ``node``), which gives it no meaning of its own. The Hamiltonian kinds map
        q' to their own momentum instead.

        Args:
            q: (..., n) joint angles (rad).
            qdot: (..., n) their rates (rad/s), e.g. estimated from observed angles.

        Returns:
            (..., 2n) a state for ``step`` and ``rollout``.
        """
        q = check_coordinates(q, self.n, self.q_scale)
        qdot = check_same_shape(qdot, "qdot", q, self.q_scale)
        return self._state_from_velocity(q, qdot)

    def _state_from_velocity(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        return torch.cat([q, qdot], dim=-1)

    def hamiltonian(self, x: torch.Tensor) -> torch.Tensor:
        """H(q, p) (J), shape (...,), for the Hamiltonian kinds."""
        raise NotImplementedError(f"{self.kind} has no Hamiltonian; only hnn, phnn and structured do")

    def resolve_integrator(self, integrator: str | None) -> str:
        """Validated integrator name, ``self.integrator`` when ``None``."""
        return check_integrator(self.integrator if integrator is None else integrator)

    # Unchecked internals.

    def _check_inputs(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = check_state(x, self.n, self.q_scale)
        return x, check_control(u, self.m, x, self.q_scale)

    def _field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _field_at(self, u: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """The vector field with u held fixed, as a function of the state alone (one step's field)."""

        def field(state: torch.Tensor) -> torch.Tensor:
            return self._field(state, u)

        return field

    def _step(self, x: torch.Tensor, u: torch.Tensor, dt: float, integrator: str) -> torch.Tensor:
        field = self._field_at(u)
        if integrator == "rk4":
            return rk4_step(field, x, dt, self.substeps)
        return midpoint_step(field, x, dt, scale=self.state_scale(), tol=self.config.midpoint_tol,
                             max_iter=self.config.midpoint_max_iter, substeps=self.substeps)

    def extra_repr(self) -> str:
        return f"kind={self.kind}, n={self.n}, m={self.m}, integrator={self.integrator}, substeps={self.substeps}"
