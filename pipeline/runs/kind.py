"""The one door every kind of model goes through: ``Kind`` (how a kind is configured, trained and loaded),
``Predictor`` (a loaded run: what the evaluation and the replay ask of it) and ``Registry`` (the kinds by name).

Each kind is one file in ``pipeline/kinds/`` that implements ``Kind`` and joins ``pipeline.kinds.REGISTRY``;
nothing else branches on a kind's name, and every list of kinds (the command line's choices, the benchmark's
learners, the ladder's rungs, the targets' references, the report's groups) is read from the registry. What a
caller needs to know of a kind is on it as data: its family and what it is given, whether it is a candidate for
the best plain reference or a structured model judged against it, whether its seeds give the same run, whether
the benchmark's search scales its learning rate, whether it takes a prior MJCF, which shared options it does not
use. A loaded run rolls out a batch from given states under given controls (``RolloutStart``) in its folder's
coordinates (``Frame``), and says whether it has an energy of its own and a vector field.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import hashlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from pipeline.records.run import Coordinates, Epoch, RunRecord
from pipeline.runs.checkpoint import Checkpoint
from pipeline.runs.prior import mjcf_text
from pipeline.runs.writer import run_key
from pipeline.sim import constraints
from pipeline.sim.mechanics import Mechanics


class RunFailed(RuntimeError):
    """A run that failed as a run (diverged, or never validated finitely): its run.json says why, and it competes
    as infinitely wrong; bad input raises ValueError before anything is written instead."""


@dataclasses.dataclass(frozen=True)
class Frame:
    """What a rollout is compared in: the dataset's mechanics in the folder's coordinates.

    Attributes:
        mechanics: MuJoCo's mechanics of the dataset's model in those coordinates.
        coordinates: the folder's coordinate system.
        dt: the record interval (s).
        record_every: simulation steps per record.
    """

    mechanics: Mechanics
    coordinates: Coordinates
    dt: float
    record_every: int

    @property
    def mj(self):
        return self.mechanics.mj

    def in_coordinates(self, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every joint's (..., nq) q and (..., nv) q' in the folder's coordinates (the independent joints'
        columns where it is reduced)."""
        if not self.coordinates.reduced:
            return qpos, qvel
        red = constraints.reduction(self.mj)
        return qpos[..., self.mj.jnt_qposadr[red.independent]], qvel[..., self.mj.jnt_dofadr[red.independent]]

    def momenta(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """MuJoCo's momenta of (..., n) coordinates and velocities; NaN where either is not finite."""
        n = q.shape[-1]
        flat_q, flat_v = q.reshape(-1, n), v.reshape(-1, n)
        finite = np.isfinite(flat_q).all(-1) & np.isfinite(flat_v).all(-1)
        momenta = np.full(flat_q.shape, np.nan)
        momenta[finite] = self.mechanics.momenta(flat_q[finite], flat_v[finite])
        return momenta.reshape(q.shape)


@dataclasses.dataclass(frozen=True)
class RolloutStart:
    """Where a batch of rollouts starts, and the controls that drive it.

    Attributes:
        qpos, qvel: (N, nq), (N, nv) every joint's state: recorded, or estimated from the observed angles.
        arrays: the recorded states at the start in the folder's coordinates, by dataset array (``q_ind``,
            ``p_ind``, ``qdot_ind``, ...), for a learner to read its own state from; empty when estimated.
        estimate: (q, q') in the folder's coordinates, each (N, n), estimated from the observed angles; None
            when the recorded states are known.
        ctrl: (N, steps + 1, nu) the controls, each held to the next record (the last one after the last
            record: MuJoCo's rollout takes it, a learner's does not).
        prefix: from observations, the RolloutStart of the observed prefix that ends here (the smoother's guess at its
            first record, its controls from there); the folder fits each model's own start to it.
        observed: (N, prefix records, n) the prefix's observed angles in the folder's coordinates.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    arrays: Mapping[str, np.ndarray]
    estimate: tuple[np.ndarray, np.ndarray] | None
    ctrl: np.ndarray
    prefix: RolloutStart | None = None
    observed: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class Prediction:
    """One model's rollout in its folder's coordinates.

    Attributes:
        q, p: (N, steps + 1, n) coordinates and MuJoCo's momenta of them; NaN after a rollout diverges.
        energy: (N, steps + 1) its own H along the rollout, for the models that have one.
        seconds: the rollout's wall time.
    """

    q: np.ndarray
    p: np.ndarray
    energy: np.ndarray | None
    seconds: float


class Predictor(abc.ABC):
    """A loaded run.

    Attributes:
        state: the recorded state a learner starts from when it is known (``momentum`` or ``velocity``, read
            from ``RolloutStart.arrays``), or None for a model that starts from every joint's state.
        has_energy: whether it has an energy of its own (``Prediction.energy``).
        has_field: whether it has a vector field (``field``), whose one-step error the evaluation reports.
        difference_step: the step of (q, q') by which its rollout's Jacobian is differenced (its start estimate).
    """

    state: str | None = None
    has_energy: bool = False
    has_field: bool = False
    difference_step: float = 1e-6  # of (q, q') in the finite differences of its rollout (float64 arithmetic)

    @abc.abstractmethod
    def rollout(self, start: RolloutStart, steps: int, frame: Frame) -> Prediction:
        """``steps`` records from each of a batch's starts under its controls, in ``frame``'s coordinates."""

    def field(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(S, 2n) its field (q', s') at (S, 2n) states of its own under (S, m) controls."""
        raise NotImplementedError(f"{type(self).__name__} has no vector field")


@dataclasses.dataclass(frozen=True)
class Threshold:
    """A target a kind is judged on, as data on the kind: its name, its split and the bound its value must not
    pass (a ratio against the reference)."""

    name: str
    split: str
    bound: float


Progress = Callable[[Epoch], None]  # called with every epoch's (or step's) record of a run


class Kind(abc.ABC):
    """A kind of model: how it is configured, trained and loaded.

    Attributes:
        name: its name on the command line and in run.json.
        family: the family it belongs to (``plain``, ``hamiltonian``, ...): tables group and order kinds by it, in
            the order the registry first meets each family. Families are open: a new kind may bring its own.
        given: what it is given beside the data (the knowledge ladder's rung: nothing, energy structure, ...).
        reference: a candidate for the best plain reference every structured model is judged against.
        physics_informed: a model with physical structure, judged against the best plain reference.
        first_order: a first-order plain network (a second reference beside the best plain learner).
        paper_baseline: the reference paper's baseline, which its protocol's targets and the step timings compare with.
        energy_judged: its own energy is judged on conservative data (a conservative Hamiltonian network).
        identifies: its fit identifies physical parameters, judged against the MJCF's.
        step_reference: the training objectives whose step time the others' are compared with its (``profile``).
        vs_plain: its benchmark targets against the best plain reference (``Threshold``), each on its split.
        deterministic: its seeds give the same run, so that a protocol fits it once for every seed.
        tunable: the benchmark's search scales its learning rate (``default_lr``).
        multi_step: the benchmark's search also tries the multi-step loss on it.
        benchmarked: among the benchmark's default learners (a kind that needs a prior is not: the ladder's are).
        takes_prior: it starts from, or fits, a prior MJCF (``--prior``).
        fits_prior: its run folder holds the prior fitted to the data, which the others that take a prior can
            start from (``--prior RUN_FOLDER``).
        mjcf_file: the file in its run folder that holds an MJCF of its own (a fit), which ``train --export-mjcf``
            copies out; None for a kind without one.
        default_lr: Adam's default learning rate, for the tunable kinds.
        options: the config class whose fields are its options (each a flag of ``train``), a ``RunOptions``.
        unused: the shared options (``RunOptions``' fields) it has but does not use: a run asked for one is refused.
        files: its own files in a run folder beside the checkpoints, removed with them before a fresh run.
    """

    name: ClassVar[str]
    family: ClassVar[str]
    given: ClassVar[str] = "nothing"
    reference: ClassVar[bool] = False
    physics_informed: ClassVar[bool] = False
    first_order: ClassVar[bool] = False
    paper_baseline: ClassVar[bool] = False
    energy_judged: ClassVar[bool] = False
    identifies: ClassVar[bool] = False
    step_reference: ClassVar[tuple[str, ...]] = ()
    vs_plain: ClassVar[tuple[Threshold, ...]] = ()
    deterministic: ClassVar[bool] = False
    tunable: ClassVar[bool] = True
    multi_step: ClassVar[bool] = True
    benchmarked: ClassVar[bool] = True
    takes_prior: ClassVar[bool] = False
    fits_prior: ClassVar[bool] = False
    mjcf_file: ClassVar[str | None] = None
    default_lr: ClassVar[float | None] = None
    options: ClassVar[type]
    unused: ClassVar[frozenset[str]] = frozenset()
    files: ClassVar[tuple[str, ...]] = ()

    @abc.abstractmethod
    def configure(self, options: Mapping[str, Any], *, preset: str | None = None) -> Any:
        """Its config from the options given (each one it takes; ``check_options`` refuses the rest).

        Raises:
            ValueError: an option it refuses, in one line.
        """

    @abc.abstractmethod
    def train(self, config: Any, data: Path, out: Path, *, resume: bool = False,
              progress: Progress | None = None) -> RunRecord:
        """Trains (or fits) a run into ``out`` and returns its record (``out/run.json``, written last).

        Raises:
            RunFailed: the run failed (diverged, never validated finitely); its run.json says why, and a run that
                never validated finitely leaves no checkpoint.
        """

    @abc.abstractmethod
    def load(self, checkpoint: Checkpoint, record: RunRecord, *, device: str = "cpu") -> Predictor:
        """A run's model from its ``checkpoint.pt`` and ``run.json``, ready to roll out."""

    def option_names(self) -> frozenset[str]:
        """The options it takes: its config class's fields that the command line sets, less the shared ones it does
        not use."""
        return frozenset(f.name for f in dataclasses.fields(self.options) if f.metadata.get("cli", True)) \
            - self.unused

    def check_options(self, options: Mapping[str, Any]) -> None:
        """Raises a one-line error naming every option it does not take (a misspelt one, say)."""
        unknown = sorted(set(options) - self.option_names())
        if unknown:
            raise ValueError(f"{self.name} takes no option(s) {unknown}: its options are {sorted(self.option_names())}")

    def key(self, config: Any, data_sha256: str) -> str:
        """The run's key (``runs.writer.run_key``): its kind, dataset, resolved options and code, and the text of
        the prior it names (a run folder's fit changes under the same path)."""
        prior = getattr(config, "prior", None) if self.takes_prior else None
        extra = {} if prior is None else {"prior_sha256": hashlib.sha256(mjcf_text(prior)[1].encode()).hexdigest()}
        return run_key(self.name, data_sha256, {**config.to_dict(), **extra})

    def summary(self, record: RunRecord) -> str:
        """One line on a finished run, for the command line."""
        return (f"{self.name}: {record.stopped} after {record.seconds:.0f} s; best epoch {record.best.epoch}, "
                f"val {record.val_horizon_s:g} s rollout RMSE {record.best.val_rollout_rmse:.3g} rad")


class UnknownKind(ValueError, KeyError):
    """A name no kind has: a one-line ValueError to callers that validate, a KeyError to ``Mapping.get``."""

    def __str__(self) -> str:
        return str(self.args[0])


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


class Registry(Mapping[str, Kind]):
    """The kinds by name, in the order of tables and figures: by family (in the order the kinds first bring each
    family), then as registered."""

    def __init__(self, kinds: Iterable[Kind]):
        self._kinds: dict[str, Kind] = {}
        self._set(list(kinds))

    def _set(self, kinds: Sequence[Kind]) -> None:
        families = list(dict.fromkeys(k.family for k in kinds))
        ordered = sorted(kinds, key=lambda k: families.index(k.family))
        named = {k.name: k for k in ordered}
        if len(named) != len(ordered):
            raise ValueError("two kinds share a name")
        self._kinds = named

    def __getitem__(self, name: str) -> Kind:
        if name not in self._kinds:
            raise UnknownKind(f"unknown learner {name!r}: expected one of {', '.join(self._kinds)}")
        return self._kinds[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._kinds)

    def __len__(self) -> int:
        return len(self._kinds)

    def __contains__(self, name: object) -> bool:
        return name in self._kinds

    def order(self, name: str) -> int:
        """A kind's place in tables (unknown names last)."""
        names = list(self._kinds)
        return names.index(name) if name in names else len(names)

    def families(self) -> dict[str, tuple[str, ...]]:
        """{family: its kinds}, in the registry's order."""
        out: dict[str, list[str]] = {}
        for name, kind in self._kinds.items():
            out.setdefault(kind.family, []).append(name)
        return {f: tuple(names) for f, names in out.items()}

    def where(self, test: Callable[[Kind], bool]) -> tuple[str, ...]:
        """The names of the kinds for which ``test`` holds, in the registry's order."""
        return tuple(name for name, kind in self._kinds.items() if test(kind))

    def takers(self, option: str) -> tuple[str, ...]:
        """The kinds that take an option."""
        return self.where(lambda k: option in k.option_names())

    def check_options(self, names: Sequence[str], options: Mapping[str, Any]) -> None:
        """Refuses, in one line, an option that one of the kinds ``names`` does not take: naming those that do, or,
        where no kind does (a misspelt name), the options the refusing kind takes.

        Raises:
            ValueError: the first such option.
        """
        for option in options:
            refusing = [n for n in names if option not in self[n].option_names()]
            if refusing:
                takers = self.takers(option)
                if not takers:
                    self[refusing[0]].check_options({option: None})  # raises, with the options it takes
                raise ValueError(f"{_flag(option)} is taken by {', '.join(takers)}, not by {', '.join(refusing)}"
                                 + (": train them one by one" if len(names) > 1 else ""))

    @contextlib.contextmanager
    def including(self, *kinds: Kind) -> Iterator[Registry]:
        """The registry with ``kinds`` added for the duration of a block (a kind tried out, or a test's)."""
        before = list(self._kinds.values())
        self._set([*before, *kinds])
        try:
            yield self
        finally:
            self._set(before)

