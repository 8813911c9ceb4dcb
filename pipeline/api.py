"""The public Python API, for a notebook: each stage as a function, and a trained run as an object.

    import pipeline as tf

    tf.generate("finger", "finger.h5", trajectories=24, seconds=2)           # MuJoCo ground truth
    tf.train("finger.h5", "runs/finger/physical", learner="physical")         # a run folder
    run = tf.load_run("runs/finger/physical")
    test = run.states("finger.h5", "test")   # the run's own state: (q_ind, p_ind) on the finger
    predicted = run.predict(test.x[:, 0], test.u)                            # (N, T, 2n)
    results = tf.evaluate("runs/finger")                                      # results.json as a record

A learner's state is (q, s) in its coordinates: on a model with joint equalities (the finger's
DIP follows its PIP) those are the independent joints, ``q_ind``, with the reduced momentum
``p_ind`` (or the velocities ``qdot_ind`` for a velocity-state learner), not the file's ``q`` and
``p`` over every joint. ``States`` and ``Run.states`` read exactly what the run learned in.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.dataset import Coordinates, Dataset
from pipeline.data.dataset import coordinates as resolve_coordinates
from pipeline.records.results import EvaluationResults
from pipeline.records.run import RunRecord
from pipeline.sim.models import load

__all__ = ["Run", "States", "evaluate", "generate", "load_run", "load_states", "train"]


@dataclasses.dataclass(frozen=True)
class States:
    """One split of a dataset in the state a learner uses.

    Attributes:
        x: (N, T, 2n) states (q, s): coordinates, then momenta (or velocities).
        u: (N, T - 1, m) the recorded controls, ``u[:, t]`` held from record t to t + 1.
        dt: the record interval (s).
        time: (T,) s.
        coordinates: the coordinate system and its joints' names.
        keys: the dataset arrays x is made of (q, s).
    """

    x: np.ndarray
    u: np.ndarray
    dt: float
    time: np.ndarray
    coordinates: Coordinates
    keys: tuple[str, str]


def load_states(data: str | Path, split: str = "test", *, coordinates: str = "auto", state: str = "momentum",
                trajectories: slice | np.ndarray | None = None) -> States:
    """A dataset split in a learner's state.

    Args:
        data: the ``.h5`` file.
        split: ``train``, ``val``, ``test`` or ``test_ood``.
        coordinates: ``auto`` (independent where the model has joint equalities), ``independent`` or ``full``.
        state: ``momentum`` (s = p) or ``velocity`` (s = q').
        trajectories: a slice or index array of trajectories (default: all).
    """
    with Dataset(data) as ds:
        coords = resolve_coordinates(ds, coordinates)
        qk, sk = coords.keys(state)[:2]
        a = ds.read(split, [qk, sk, "ctrl"], trajectories=trajectories)
        return States(x=np.concatenate([a[qk], a[sk]], axis=-1), u=a["ctrl"][:, :-1], dt=ds.dt,
                      time=ds.time(split), coordinates=coords, keys=(qk, sk))


def generate(model: str | Path, out: str | Path, *, overwrite: bool = False, conservative: bool = False,
             **config: Any) -> Path:
    """Simulates a dataset (``pipeline data``): ``model`` by name or MJCF path, ``config`` any
    ``DataConfig`` fields (trajectories, seconds, seed, mix, ...). Returns the written file."""
    from pipeline.data import generate as data

    sim, cfg = data.prepare(load(model), conservative_protocol=conservative, **config)
    return data.generate_file(Path(out), sim, cfg, overwrite=overwrite)


def train(data: str | Path, out: str | Path, *, learner: str, preset: str | None = None,
          resume: bool = False, **options: Any) -> RunRecord:
    """Trains one learner of any kind into a run folder (``pipeline train``); ``options`` are its config's
    fields (``TrainConfig``'s: epochs, lr, hidden, rollout_steps, ...; sysid's ``SysidConfig``). Returns the
    run record (run.json).

    Raises:
        ValueError: an unknown learner, or an option its config does not have.
    """
    from pipeline.kinds import REGISTRY

    kind = REGISTRY[learner]
    REGISTRY.check_options([kind.name], options)
    return kind.train(kind.configure(options, preset=preset), Path(data), Path(out), resume=resume)


class Run:
    """A torch learner's trained run folder, loaded: its learner, the state it learned in, and its predictions.

    Args:
        path: the run folder (``checkpoint.pt`` and ``run.json``).
        device: torch device of the learner.

    Raises:
        ValueError: a folder that is not a finished run, or a run of a kind with no torch learner (a fitted
            MJCF is rolled out by ``evaluate`` and ``replay``).
    """

    def __init__(self, path: str | Path, *, device: str = "cpu"):
        from pipeline.kinds import REGISTRY, learned
        from pipeline.records.run import read_run

        self.path = Path(path)
        self.record = read_run(self.path)
        self.kind: str = self.record.kind
        if not isinstance(REGISTRY[self.kind], learned.Learned):
            raise ValueError(f"{self.path}: a {self.kind} run has no torch learner to load; evaluate or replay its "
                             f"folder instead")
        self.learner = learned.load_learner(self.path, device=device).eval()
        self.state: str = self.learner.state
        self.system: str = self.record.coordinate_system
        self.dt: float = self.record.dataset.dt

    def states(self, data: str | Path, split: str = "test", *,
               trajectories: slice | np.ndarray | None = None) -> States:
        """A split of ``data`` in this run's own coordinates and state."""
        return load_states(data, split, coordinates=self.system, state=self.state, trajectories=trajectories)

    def predict(self, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The learner rolled out from (N, 2n) states under (N, T, m) controls -> (N, T + 1, 2n).

        Raises:
            ValueError: states or controls of the wrong shape, with the shapes expected.
        """
        from pipeline.runs.predictions import predict

        x0, controls = np.asarray(x0, dtype=float), np.asarray(controls, dtype=float)
        n, m = self.learner.n, self.learner.m
        if x0.ndim != 2 or x0.shape[1] != 2 * n:
            raise ValueError(f"expected x0 of shape (N, {2 * n}): (q, s) in this run's {self.system} coordinates "
                             f"(Run.states reads them), got {x0.shape}")
        if controls.ndim != 3 or controls.shape[0] != x0.shape[0] or controls.shape[2] != m:
            raise ValueError(f"expected controls of shape ({x0.shape[0]}, T, {m}), got {controls.shape}")
        return predict(self.learner, x0, controls, self.dt)


def load_run(path: str | Path, *, device: str = "cpu") -> Run:
    """A trained run folder, loaded (``Run``)."""
    return Run(path, device=device)


def evaluate(runs: str | Path, **options: Any) -> EvaluationResults:
    """Evaluates every run of a folder against MuJoCo (``pipeline evaluate``) and writes its report;
    ``options``: models, horizons_s, splits, excitation, max_trajectories, device. Returns results.json's
    record (``pipeline.records.results.EvaluationResults``)."""
    from pipeline.evaluation.evaluate import evaluate_runs

    return evaluate_runs(Path(runs), **options)
