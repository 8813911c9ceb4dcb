"""Learners of joint dynamics x = (q, p) under controls u: the pure PyTorch core.

Seven classes share one interface (``Learner``): the paper's next-state MLP, a neural ODE, a second-order MLP on
(q, q'), a conservative Hamiltonian network, a port-Hamiltonian one, H = 1/2 p^T Minv(q) p + V(q) with neural
terms, and the same form with physical parameters J, K, B, k, b. Each class's metadata (its kind's name, family,
objective, learning rate) lives on it; ``LEARNERS`` holds them by name, and ``pipeline.kinds`` makes each a kind
of model beside those that are not torch learners. All work in physical units on the outside and in scaled units
inside (``Scales``, ``fit_scales``).
"""

from pipeline.learners.base import Learner
from pipeline.learners.config import (
    ACTIVATION_NAMES,
    INTEGRATORS,
    PASSIVE,
    PASSIVE_PARAMETERS,
    PER_JOINT,
    PHYSICAL_NAMES,
    LearnerConfig,
    physical_values,
)
from pipeline.learners.least_squares import (
    least_squares_init,
    stable_substeps,
    unforced_shortfall,
    weak_form_least_squares_init,
    weak_form_shortfall,
)
from pipeline.learners.losses import (
    derivative_loss,
    next_state_loss,
    output_error_loss,
    rollout_loss,
    shooting_loss,
)
from pipeline.learners.registry import LEARNERS, build
from pipeline.learners.rollout import rollout
from pipeline.learners.scales import Scales, fit_scales

__all__ = [
    "ACTIVATION_NAMES",
    "INTEGRATORS",
    "LEARNERS",
    "Learner",
    "LearnerConfig",
    "PASSIVE",
    "PASSIVE_PARAMETERS",
    "PER_JOINT",
    "PHYSICAL_NAMES",
    "Scales",
    "build",
    "derivative_loss",
    "fit_scales",
    "least_squares_init",
    "next_state_loss",
    "output_error_loss",
    "physical_values",
    "rollout",
    "rollout_loss",
    "shooting_loss",
    "stable_substeps",
    "unforced_shortfall",
    "weak_form_least_squares_init",
    "weak_form_shortfall",
]
