"""The replay stage: every run of a folder rolled out on one held-out trajectory, recorded with the truth.

Runs and their dataset come from ``pipeline.training.runs`` (as for the evaluation, and checked the same
way), each learner's (q, p) is mapped to MuJoCo's qpos and qvel by ``pipeline.sim.mechanics``, and
``pipeline.replay.recording`` writes the Rerun file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.data.dataset import Dataset, sha256, state_keys
from pipeline.replay.recording import write_recording
from pipeline.sim.mechanics import Mechanics
from pipeline.sim.models import from_xml
from pipeline.training.checkpoint import CHECKPOINT, load_learner
from pipeline.training.predictions import predict
from pipeline.training.runs import common_dataset, discover_runs


def replay_runs(runs_dir: Path, trajectory: int, out: Path | None, *, models: list[str] | None = None,
                split: str = "test", horizon_s: float = 5.0, spawn: bool = False) -> Path | None:
    """Rolls every run of a folder out on one held-out trajectory and records them with the truth.

    Args:
        runs_dir: ``runs/<dataset>``, one subfolder per trained model.
        trajectory: index within ``split``.
        out: the ``.rrd`` file, or None with ``spawn``.
        models: subfolder names (default: all).
        split: dataset split of the trajectory.
        horizon_s: rollout length (s), clipped to the trajectory.
        spawn: also stream to a live viewer.

    Raises:
        ValueError: no runs, runs of different or changed datasets, or a trajectory out of range.
    """
    runs = discover_runs(runs_dir, models)
    path, provenance = common_dataset(runs, Path(runs_dir))
    with Dataset(path) as ds:
        n_traj = ds.trajectories(split)
        if not 0 <= trajectory < n_traj:
            raise ValueError(f"trajectory must be in [0, {n_traj}) for split {split!r}, got {trajectory}")
        q_key = provenance["coordinates"][0]
        mechanics = Mechanics(from_xml(ds.model_xml), reduced=q_key == "q_ind")
        steps = min(max(1, round(horizon_s / ds.dt)), len(ds.time(split)) - 1)
        second = {state_keys(q_key, state)[1] for state in ("momentum", "velocity")}
        a = ds.read(split, ["q", "qdot", "ctrl", q_key, *sorted(second)],
                    trajectories=slice(trajectory, trajectory + 1))
        time, dt = ds.time(split)[: steps + 1], ds.dt
    predictions, velocities = {}, {}
    for run in runs:
        model, _ = load_learner(run.path)
        x0 = np.concatenate([a[q_key][:, 0], a[state_keys(q_key, model.state)[1]][:, 0]], axis=-1)
        x = predict(model, x0, a["ctrl"][:, :steps], dt)[0]
        to_mujoco = mechanics.velocity_state if model.state == "velocity" else mechanics.full_state
        predictions[run.name], velocities[run.name] = to_mujoco(x[:, : model.n], x[:, model.n :])
    title = f"{Path(runs_dir).name}: {split} trajectory {trajectory}"
    # What the recording was made from, so that a .rrd handed on says which data and weights it shows.
    properties = {"dataset": {**provenance, "resolved_path": str(path), "split": split, "trajectory": trajectory,
                              "horizon_s": steps * dt}}
    for run in runs:
        checkpoint = run.path / CHECKPOINT
        properties[f"model_{run.name}"] = {"kind": run.kind, "checkpoint": str(checkpoint),
                                           "checkpoint_sha256": sha256(checkpoint), "train_config": run.train_config}
    return write_recording(mechanics.mj, time, a["q"][0, : steps + 1], predictions, out,
                           truth_qvel=a["qdot"][0, : steps + 1], predicted_qvel=velocities, spawn=spawn, title=title,
                           properties=properties)
