"""A whole dataset file validated: its schema, every value finite, and its momenta against MuJoCo.

``pipeline check --data F.h5`` runs ``check_file``. What it checks, in order (the first failure is
a one-line ``DatasetError`` naming the file and the place):

1. the schema: the version, the root attributes, the stored model text (it compiles, and its
   sha256 is the one recorded), the record interval, and in every split each per-sample array's
   shape (trajectories, samples, columns) and its ``units`` and ``names`` as the model gives them;
2. every numeric array finite (``Dataset.check_finite``);
3. physics on a sample of records per split: p = M(q) q' with MuJoCo's own M(q) at the stored q
   (and the reduced p_ind = A^T M A q'_ind where the model has joint equalities), within a
   tolerance relative to the split's largest |p|.

An observation-only file (``truth: none``, recorded logs from ``pipeline import``) has no exact arrays and no
momenta: its schema is checked (the observations' shapes, units and the model's joint and actuator names, each
split's times evenly spaced and so increasing, no exact array present), and every value finite.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import mujoco
import numpy as np

from pipeline.data import schema, sensors
from pipeline.data.dataset import OBSERVED_ARRAYS, SPLIT_ARRAYS, Dataset, DatasetError
from pipeline.data.schema import Q_OBS_IND
from pipeline.sim import constraints
from pipeline.sim.mechanics import Mechanics
from pipeline.sim.models import ModelError, actuator_names, from_xml, joint_names
from pipeline.sim.plan import DataConfig

SAMPLES = 200  # records per split on which p = M(q) q' is recomputed: M(q) is one MuJoCo call each
# Far above the float64 round-off of M(q) q' (~1e-15 relative), far below any modelling error: a
# file whose momenta were written from another model, or edited, is off by much more.
MOMENTUM_TOLERANCE = 1e-9
ROOT_ATTRIBUTES = ("model_name", "model_sha256", "mujoco_version", "timestep", "record_every", "record_dt",
                   "integrator", "seed", "config", "joint_names", "actuator_names", "independent_joints",
                   "versions", "created_utc")
REDUCED_ARRAYS = ("q_ind", "qdot_ind", "qacc_ind", "p_ind", "pdot_ind")


@dataclasses.dataclass(frozen=True)
class CheckReport:
    """What ``check_file`` found (it raises on the first failure, so a report means every check passed)."""

    path: Path
    schema_version: int
    model_name: str
    splits: dict[str, tuple[int, int]]  # split -> (trajectories, samples)
    arrays: int  # numeric arrays checked finite
    momentum_error: dict[str, float]  # split -> max |p - M(q) q'| / max |p| on the sampled records
    samples: int
    tolerance: float

    truth: bool = True  # False: an observation-only file, whose momenta there are none to check

    def summary(self) -> str:
        sizes = ", ".join(f"{s} {n} x {t}" for s, (n, t) in self.splits.items())
        if not self.truth:
            return (f"{self.path}: ok. schema {self.schema_version} ({self.model_name}; {sizes} trajectories x "
                    f"samples); observations only (truth: none); {self.arrays} arrays finite, times evenly spaced, "
                    f"names the model's")
        worst = max(self.momentum_error.values(), default=0.0)
        return (f"{self.path}: ok. schema {self.schema_version} ({self.model_name}; {sizes} trajectories x samples); "
                f"{self.arrays} arrays finite; p = M(q) q' on {self.samples} records per split within {worst:.2g} "
                f"of max |p| (tolerance {self.tolerance:g})")


def _fail(ds: Dataset, text: str) -> DatasetError:
    return DatasetError(f"{ds.path}: {text}")


def _check_root(ds: Dataset) -> mujoco.MjModel:
    missing = [a for a in ROOT_ATTRIBUTES if a not in ds.attrs]
    if missing:
        raise _fail(ds, f"root attributes {missing} are missing")
    xml = ds.model_xml
    digest = hashlib.sha256(xml.encode()).hexdigest()
    if digest != ds.attrs["model_sha256"]:
        raise _fail(ds, f"model_xml's sha256 {digest[:12]} is not the recorded model_sha256 "
                        f"{ds.attrs['model_sha256'][:12]}")
    try:
        mj = from_xml(xml)
    except (ModelError, ValueError) as err:
        raise _fail(ds, f"model_xml does not compile: {' '.join(str(err).split())}") from None
    for attribute, names in (("joint_names", joint_names(mj)), ("actuator_names", actuator_names(mj))):
        if list(ds.attrs[attribute]) != names:
            raise _fail(ds, f"{attribute} {list(ds.attrs[attribute])} are not the model's {names}")
    try:
        if not ds.observation_only:  # recorded logs were imported, not simulated: their config is the import's
            DataConfig.from_json(ds.attrs["config"])
    except (ValueError, TypeError, KeyError) as err:
        raise _fail(ds, f"config is not a DataConfig: {' '.join(str(err).split())}") from None
    expected_dt = float(ds.attrs["timestep"]) * int(ds.attrs["record_every"])
    if not np.isclose(ds.dt, expected_dt, rtol=1e-12):
        raise _fail(ds, f"record_dt {ds.dt} is not timestep x record_every = {expected_dt}")
    return mj


def _check_split(ds: Dataset, mj: mujoco.MjModel, red: constraints.Reduction, split: str) -> tuple[int, int]:
    n, time = ds.trajectories(split), ds.time(split)
    steps = len(time)
    if steps < 1 or not np.allclose(np.diff(time), ds.dt, rtol=1e-9, atol=0):
        raise _fail(ds, f"{split}/time is not spaced by record_dt {ds.dt}")
    observed_only = [k for k in OBSERVED_ARRAYS if k != Q_OBS_IND or not red.is_trivial]
    if ds.observation_only:
        expected = observed_only
        extra = [k for k in ds.arrays_in[split] if k not in expected]
        if extra or ds.has(f"{split}/initial_state"):
            raise _fail(ds, f"split {split!r} declares no truth (truth: none) but holds "
                            f"{extra or ['initial_state']}")
    else:
        expected = list(SPLIT_ARRAYS) + ([] if red.is_trivial else list(REDUCED_ARRAYS))
        if sensors.observed(ds.config):
            expected += observed_only
    missing = [k for k in expected if k not in ds.arrays_in[split]]
    if missing:
        raise _fail(ds, f"split {split!r} lacks the arrays {missing}")
    if len(ds.excitation(split)) != n:
        raise _fail(ds, f"{split}/excitation holds {len(ds.excitation(split))} entries for {n} trajectories")
    if not ds.observation_only:  # recorded logs have no exact state to start from
        initial = ds.initial_state(split)
        if initial.shape != (n, mujoco.mj_stateSize(mj, schema.STATE_SPEC)):
            raise _fail(ds, f"{split}/initial_state has shape {initial.shape}, expected "
                            f"({n}, {mujoco.mj_stateSize(mj, schema.STATE_SPEC)})")
    return _check_arrays(ds, mj, red, split, expected, n, steps)


def _check_arrays(ds: Dataset, mj: mujoco.MjModel, red: constraints.Reduction, split: str, expected: list[str],
                  n: int, steps: int) -> tuple[int, int]:
    """Each expected array's shape, and its ``units`` and ``names`` as the model gives them."""
    for key in expected:
        attrs = ds.describe_in(split, key)
        want = schema.describe(mj, key, red)
        shape = ds.shape(split, key)
        columns = () if key.startswith("energy_") else (len(want["names"]),)
        if shape != (n, steps, *columns):
            raise _fail(ds, f"{split}/{key} has shape {shape}, expected {(n, steps, *columns)} "
                            f"(trajectories, samples{', columns' if columns else ''})")
        for name, value in want.items():
            if attrs.get(name) != value:
                raise _fail(ds, f"{split}/{key}'s {name} attribute is {attrs.get(name)!r}, the model gives {value!r}")
    return n, steps


def _momentum_error(ds: Dataset, mj: mujoco.MjModel, red: constraints.Reduction, split: str, samples: int,
                    rng: np.random.Generator) -> float:
    """max |p - M(q) q'| / max |p| over ``samples`` random records of ``split`` (full and reduced)."""
    n, steps = ds.trajectories(split), len(ds.time(split))
    picks = rng.integers(0, n * steps, size=min(samples, n * steps))
    keys = ["q", "qdot", "p"] + ([] if red.is_trivial else ["qdot_ind", "p_ind"])
    rows = {k: [] for k in keys}
    for traj in np.unique(picks // steps):
        at = picks[picks // steps == traj] % steps
        a = ds.read(split, keys, trajectories=slice(int(traj), int(traj) + 1))
        for k in keys:
            rows[k].append(a[k][0, at])
    v = {k: np.concatenate(r) for k, r in rows.items()}
    mass = Mechanics(mj).masses(v["q"])  # at the stored q itself: equalities are soft, q is off the manifold
    predicted = {"p": np.einsum("sij,sj->si", mass, v["qdot"])}
    if not red.is_trivial:  # p_ind = A^T M(q) A q'_ind, with A the stored constraint matrix
        a = ds.root("constraint_matrix")
        predicted["p_ind"] = np.einsum("ji,sjk,kl,sl->si", a, mass, a, v["qdot_ind"])
    worst = 0.0
    for key, value in predicted.items():
        scale = max(float(np.abs(ds.read(split, [key])[key]).max()), np.finfo(float).tiny)
        worst = max(worst, float(np.abs(value - v[key]).max()) / scale)
    return worst


def check_file(path: Path, *, samples: int = SAMPLES, tolerance: float = MOMENTUM_TOLERANCE,
               seed: int = 0) -> CheckReport:
    """Validates a whole dataset file (the module docstring lists what).

    Args:
        path: the ``.h5`` file.
        samples: records per split on which p = M(q) q' is recomputed.
        tolerance: the largest |p - M(q) q'| relative to the split's max |p| that passes.
        seed: of the sampled records.

    Returns:
        What was checked, when every check passed.

    Raises:
        DatasetError: the first check that fails, in one line naming where.
        ValueError: ``samples`` below 1 or a tolerance that is not positive.
    """
    if samples < 1 or not tolerance > 0:
        raise ValueError(f"samples must be >= 1 and tolerance positive, got {samples} and {tolerance}")
    with Dataset(path) as ds:
        mj = _check_root(ds)
        red = constraints.reduction(mj)
        sizes = {split: _check_split(ds, mj, red, split) for split in ds.splits}
        ds.check_finite()
        count = sum(len(ds.arrays_in[s]) + 1 + (not ds.observation_only) for s in ds.splits) + \
            sum(ds.has(k) for k in ("constraint_matrix", "paper_table"))
        if ds.observation_only:  # no exact q, q' or p: nothing to hold p = M(q) q' against
            return CheckReport(path=Path(path), schema_version=int(ds.attrs["schema_version"]),
                               model_name=str(ds.attrs["model_name"]), splits=sizes, arrays=count, momentum_error={},
                               samples=0, tolerance=tolerance, truth=False)
        rng = np.random.default_rng(seed)
        errors = {split: _momentum_error(ds, mj, red, split, samples, rng) for split in ds.splits}
        for split, error in errors.items():
            if not error <= tolerance:
                raise _fail(ds, f"{split}: p differs from M(q) q' by {error:.3g} of max |p| on sampled records "
                                f"(tolerance {tolerance:g}): the momenta are not this model's")
        return CheckReport(path=Path(path), schema_version=int(ds.attrs["schema_version"]),
                           model_name=str(ds.attrs["model_name"]), splits=sizes, arrays=count,
                           momentum_error=errors, samples=samples, tolerance=tolerance)
