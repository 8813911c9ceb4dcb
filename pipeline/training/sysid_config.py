"""How a prior MJCF is fitted (``training.sysid``): the trajectories, the budget, the bounds, and the extras the
prior lacks that the user declares by name (a tendon's slack, a joint's dry friction, an actuator's transmission).
"""

from __future__ import annotations

import dataclasses

from pipeline.data import sensors
from pipeline.options import option
from pipeline.runs.options import RunOptions
from pipeline.sim.plan import SPLITS


def _names(value) -> tuple[str, ...]:
    """A declared extra's names: a tuple, a list (JSON) or comma-separated text (``--set sysid:slack=a,b``)."""
    items = value.split(",") if isinstance(value, str) else value
    return tuple(str(x).strip() for x in items if str(x).strip())


EXTRAS = {"slack": "tendon", "friction": "joint", "transmission": "actuator"}  # each extra, and what it names


@dataclasses.dataclass(frozen=True)
class SysidConfig(RunOptions):
    """How the prior is fitted (beside the options every kind shares: ``RunOptions``)."""

    # Gauss-Newton's cost is rollouts x parameters: a few whole trajectories identify a dozen parameters.
    trajectories: int = option(6, help="trajectories of --sysid-split fitted, each whole",
                               flag="sysid-trajectories")
    split: str = option("train", help="the split fitted", choices=SPLITS, flag="sysid-split")
    max_iters: int = option(20, help="Gauss-Newton iterations at most", flag="sysid-iters")
    bound_factor: float = option(4.0, help="each positive parameter is fitted within [prior / f, prior * f]",
                                 flag="sysid-bound-factor")
    # The gains scale with every other parameter (see ``flags``): hold them where the tension is measured.
    gains: bool = option(True, help="fit the actuators' gears too", flag="sysid-gains")
    # Extras: what the prior lacks, declared by name (each checked against the prior before anything is read).
    slack: tuple[str, ...] = option((), help="spatial tendons without a spring in the prior whose slack is "
                                             "fitted: a spring deadband springlength lo..hi and its stiffness, "
                                             "comma-separated", flag="sysid-slack")
    # A tendon's stiffness is not something the angles tell from nothing: the user states its order.
    slack_stiffness: float = option(1000.0, help="a declared slack's stiffness start (N/m), fitted within "
                                                 "[s / f, s * f]", flag="sysid-slack-stiffness")
    friction: tuple[str, ...] = option((), help="joints without dry friction in the prior whose frictionloss "
                                                "is fitted, comma-separated", flag="sysid-friction")
    friction_max: float = option(0.1, help="a declared friction is fitted within [0, this] (N m)",
                                 flag="sysid-friction-max")
    friction_start: float = option(1e-3, help="a declared friction's start (N m)",
                                   flag="sysid-friction-start")
    transmission: tuple[str, ...] = option((), help="actuators whose gear is fitted as an efficiency of the "
                                                    "prior's, within [1 / f, 1] (also under --no-sysid-gains), "
                                                    "comma-separated", flag="sysid-transmission")
    window: int = option(sensors.STATE_WINDOW, help="records each initial state is first estimated from "
                                                    "(then fitted)", flag="sysid-window")

    def __post_init__(self) -> None:
        super().__post_init__()
        for extra in EXTRAS:
            names = _names(getattr(self, extra))
            object.__setattr__(self, extra, names)
            if len(set(names)) != len(names):
                raise ValueError(f"{extra} names each {EXTRAS[extra]} once, got {','.join(names)}")
        if not self.slack_stiffness > 0:
            raise ValueError(f"slack_stiffness must be positive, got {self.slack_stiffness:g}")
        if not 0 < self.friction_start < self.friction_max:
            raise ValueError(f"friction_start and friction_max must be 0 < start < max, got {self.friction_start:g} "
                             f"and {self.friction_max:g}")
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {self.split!r}")
        if min(self.trajectories, self.max_iters) < 1 or self.window < 3 or self.bound_factor <= 1:
            raise ValueError("trajectories and max_iters must be >= 1, window >= 3 and bound_factor > 1")

