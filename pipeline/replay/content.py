"""What one recording shows: MuJoCo's trajectory and each learned model's prediction of it, checked.

Also the names every part of a recording shares: the timeline and the entity roots of the ground
truth and the plots.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np
import rerun as rr

TIMELINE = "sim_time"
TRUTH = "truth"  # the ground truth's entity root; no learned model may take this name
PLOTS = "plots"
RESERVED_NAMES = frozenset({TRUTH, PLOTS})


def entity_root(name: str) -> str:
    """The entity path under which one copy (``truth`` or a model's name) is logged."""
    return "/" + rr.escape_entity_path_part(name)


def time_index(time: np.ndarray) -> list[rr.TimeColumn]:
    """The index of a column sent on the timeline: (T,) times (s), logged as durations."""
    return [rr.TimeColumn(TIMELINE, duration=time)]


@dataclasses.dataclass(frozen=True)
class RecordingContent:
    """What one recording shows: the ground truth's trajectory and every learned model's prediction.

    Built from array-likes; every field is checked once on construction (one-line messages) and
    held as float64 arrays, so that nothing is written from inputs of the wrong shape.

    Attributes:
        mj: the compiled model the trajectory belongs to (``pipeline.load(name).mj``).
        time: (T,) strictly increasing simulation times (s), the ``sim_time`` timeline.
        truth_qpos: (T, nq) MuJoCo's recorded joint positions (rad for hinges); finite.
        predictions: model name -> (T, nq) predicted joint positions. Non-finite rows (a diverged
            rollout) are plotted as gaps and drawn frozen at the last finite pose. The names
            ``truth`` and ``plots`` are reserved.
        truth_qvel: (T, nv) recorded joint velocities (rad/s), or None: enables kinetic and total energy.
        predicted_qvel: model name -> (T, nv) predicted joint velocities, for that model's
            kinetic and total energy. Without velocities a model has potential energy only.
        title: the recording's name shown in the viewer (none if empty).
        properties: recording properties, name -> {field: value}: what the recording was made from
            (the dataset's sha256, each model's checkpoint and config); shown in the viewer's
            recording panel. Values that are not str, int, float or bool are stored as JSON.
        measured: the reference is a real finger's observed angles (recorded logs, no simulator truth), not
            MuJoCo's: plotted as measured points, named ``observed``.

    Raises:
        ValueError: inputs of the wrong shape or kind, or a reserved or clashing model name.
    """

    mj: mujoco.MjModel
    time: np.ndarray
    truth_qpos: np.ndarray
    predictions: Mapping[str, np.ndarray]
    truth_qvel: np.ndarray | None = None
    predicted_qvel: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    title: str = ""
    properties: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    measured: bool = False

    @property
    def reference(self) -> str:
        """The reference copy's name in plots and views: MuJoCo's truth, or the observed angles."""
        return "observed" if self.measured else "MuJoCo"

    def __post_init__(self) -> None:
        mj = self.mj
        time = _time(self.time)
        steps = len(time)
        truth = _as_float("truth_qpos", self.truth_qpos)
        if truth.shape != (steps, mj.nq):
            raise ValueError(f"expected truth_qpos of shape (T={steps}, nq={mj.nq}), got {_shape(truth)}")
        if not np.all(np.isfinite(truth)):
            raise ValueError("expected finite truth_qpos, got NaN or inf")
        predictions = _predictions(self.predictions, steps, mj.nq)
        truth_qvel = None
        if self.truth_qvel is not None:
            truth_qvel = _as_float("truth_qvel", self.truth_qvel)
            if truth_qvel.shape != (steps, mj.nv):
                raise ValueError(f"expected truth_qvel of shape (T={steps}, nv={mj.nv}), got {_shape(truth_qvel)}")
        predicted_qvel = _predicted_qvel(self.predicted_qvel or {}, predictions, steps, mj.nv)
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "truth_qpos", truth)
        object.__setattr__(self, "predictions", predictions)
        object.__setattr__(self, "truth_qvel", truth_qvel)
        object.__setattr__(self, "predicted_qvel", predicted_qvel)
        object.__setattr__(self, "properties", dict(self.properties or {}))


def _shape(value: np.ndarray) -> str:
    return str(tuple(np.shape(value)))


def _as_float(name: str, value: object) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"expected {name} to be a numeric array, got {type(value).__name__}") from None


def _time(time: object) -> np.ndarray:
    """(T,) finite, strictly increasing times (s)."""
    t = _as_float("time", time)
    if t.ndim != 1 or len(t) < 1:
        raise ValueError(f"expected time of shape (T,) with T >= 1, got {_shape(t)}")
    if not np.all(np.isfinite(t)):
        raise ValueError("expected finite time values (s), got NaN or inf")
    if np.any(np.diff(t) <= 0):
        raise ValueError("expected strictly increasing time values (s): one recorded step per time")
    return t


def _predictions(predictions: object, steps: int, nq: int) -> dict[str, np.ndarray]:
    """Model name -> (T, nq) array; every name a distinct entity path of its own."""
    if not isinstance(predictions, Mapping):
        raise ValueError(f"expected predictions as a mapping {{model name: (T, nq) array}}, got {type(predictions)}")
    preds: dict[str, np.ndarray] = {}
    seen: dict[str, str] = {}
    for name, value in predictions.items():
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"expected non-empty string model names, got {name!r}")
        if name in RESERVED_NAMES:
            raise ValueError(f"model name {name!r} is reserved: choose another than {sorted(RESERVED_NAMES)}")
        part = rr.escape_entity_path_part(name)
        if part in seen:
            raise ValueError(f"model names {seen[part]!r} and {name!r} map to the same entity path")
        seen[part] = name
        p = _as_float(f"predictions[{name!r}]", value)
        # Non-finite predictions are allowed: a diverged rollout is a result worth showing.
        if p.shape != (steps, nq):
            raise ValueError(f"expected predictions[{name!r}] of shape (T={steps}, nq={nq}), got {_shape(p)}")
        preds[name] = p
    return preds


def _predicted_qvel(
    predicted_qvel: Mapping[str, object], predictions: Mapping[str, np.ndarray], steps: int, nv: int
) -> dict[str, np.ndarray]:
    """Model name -> (T, nv) array, for models that ``predictions`` has."""
    pred_v: dict[str, np.ndarray] = {}
    for name, value in predicted_qvel.items():
        if name not in predictions:
            raise ValueError(f"predicted_qvel has model {name!r} that predictions lacks: {sorted(predictions)}")
        pv = _as_float(f"predicted_qvel[{name!r}]", value)
        if pv.shape != (steps, nv):
            raise ValueError(f"expected predicted_qvel[{name!r}] of shape (T={steps}, nv={nv}), got {_shape(pv)}")
        pred_v[name] = pv
    return pred_v
