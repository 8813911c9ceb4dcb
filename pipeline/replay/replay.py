"""The replay stage: every run of a folder rolled out on one held-out trajectory, recorded with the truth.

On a file of recorded logs (no truth) the reference is the observed angles, shown as measured points beside each
model's rollout; a sysid run's copy is its fitted MJCF rolled out by MuJoCo (the fit changes no geometry).

The folder is read as the evaluation reads it (``pipeline.runs.folder.RunsFolder``: the runs, their
dataset checked, each run's model loaded through its kind and checked, their rollouts), each model's
(q, p) mapped to MuJoCo's qpos and qvel, and ``pipeline.replay.recording`` writes the Rerun file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipeline.kinds import open_runs
from pipeline.replay.content import RecordingContent
from pipeline.replay.recording import write_recording


def replay_runs(runs_dir: Path, trajectory: int, out: Path | None, *, models: list[str] | None = None,
                split: str = "test", horizon_s: float = 5.0, spawn: bool = False,
                skipped: Callable[[str, str], None] | None = None) -> Path | None:
    """Rolls every run of a folder out on one held-out trajectory and records them with the truth.

    Args:
        runs_dir: ``runs/<dataset>``, one subfolder per trained model.
        trajectory: index within ``split``.
        out: the ``.rrd`` file, or None with ``spawn``.
        models: subfolder names (default: all).
        split: dataset split of the trajectory.
        horizon_s: rollout length (s), clipped to the trajectory.
        spawn: also stream to a live viewer.
        skipped: called with (run folder, why) for each run the folder holds but cannot judge (a failed run).

    Raises:
        ValueError: no runs, runs of different or changed datasets, or a trajectory out of range.
    """
    with open_runs(runs_dir, models=models) as folder:
        for name, why in folder.skipped.items():
            (skipped or (lambda *_: None))(name, why)
        ds = folder.ds
        n_traj = ds.trajectories(split)
        if not 0 <= trajectory < n_traj:
            raise ValueError(f"trajectory must be in [0, {n_traj}) for split {split!r}, got {trajectory}")
        t0 = folder.start_record  # rollouts from observations start after the records they are estimated from
        steps = min(max(1, round(horizon_s / ds.dt)), len(ds.time(split)) - 1 - t0)
        if ds.observation_only:  # recorded logs: the reference is what the encoders measured
            truth = folder.observed_truth(split, np.array([trajectory]))
            truth = {k: truth[k][:, : steps + 1] for k in ("q", "qdot")}
        else:
            truth = ds.read(split, ["q", "qdot"], trajectories=slice(trajectory, trajectory + 1),
                            samples=slice(t0, t0 + steps + 1))
        time = ds.time(split)[t0 : t0 + steps + 1]
        predicted = folder.rollout(split, np.array([trajectory]), steps)
        states = {name: folder.mujoco_states(prediction) for name, prediction in predicted.items()}
        data, runs = folder.dataset_provenance(), folder.run_provenance()
        mj = folder.mj
    title = f"{Path(runs_dir).name}: {split} trajectory {trajectory}"
    # What the recording was made from, so that a .rrd handed on says which data and weights it shows.
    properties = {"dataset": {**data, "split": split, "trajectory": trajectory, "horizon_s": steps * ds.dt}}
    properties |= {f"model_{name}": run for name, run in runs.items()}
    properties |= {f"left_out_{name}": {"reason": why} for name, why in folder.skipped.items()}
    content = RecordingContent(mj, time, truth["q"][0], {name: qpos[0] for name, (qpos, _) in states.items()},
                               truth_qvel=truth["qdot"][0],
                               predicted_qvel={name: qvel[0] for name, (_, qvel) in states.items()},
                               title=title, properties=properties, measured=ds.observation_only)
    return write_recording(content, out, spawn=spawn)
