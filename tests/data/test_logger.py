"""export --strip-truth: a dataset's observations as a logger writes them, and nothing the simulator alone knows."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.csv as csv
import pyarrow.parquet as pq
import pytest

from pipeline.cli.main import main
from pipeline.data.dataset import Dataset, DatasetError
from pipeline.data.export import export_lerobot
from pipeline.data.logger import LoggerStyle, write_table


def test_a_table_holds_the_observations_in_the_loggers_units_one_trajectory_after_another(observed_finger, tmp_path):
    style = LoggerStyle(units="deg", jitter=1e-3, gap=0.5, trajectories=2, seed=4)
    out = tmp_path / "log.csv"
    done = write_table(observed_finger, out, "csv", style)
    table = csv.read_csv(out)
    with Dataset(observed_finger) as ds:
        joints, actuators = ds.attrs["joint_names"], ds.attrs["actuator_names"]
        assert table.column_names == ["timestamp", *joints, *actuators]  # no q, q', p, energy: observations only
        first = ds.read("train", ["q_obs", "ctrl_obs"], trajectories=slice(0, 1))
        records, dt = len(ds.time("train")), ds.dt
    assert done["trajectories"] == {"train": 2, "val": 2, "test": 2, "test_ood": 2}
    assert table.num_rows == 8 * records
    np.testing.assert_allclose(table.column("pip").to_numpy()[:records], np.degrees(first["q_obs"][0, :, 2]),
                               rtol=1e-15)
    np.testing.assert_array_equal(table.column("flexor").to_numpy()[:records], first["ctrl_obs"][0, :, 0])
    t = table.column("timestamp").to_numpy()
    grid = np.concatenate([k * ((records - 1) * dt + 0.5) + dt * np.arange(records) for k in range(8)])
    assert np.abs(t - grid).max() <= style.jitter + 1e-9 and np.abs(t - grid).max() > 0  # jittered, within its bound
    assert np.all(np.diff(t) > 0)
    write_table(observed_finger, tmp_path / "log.parquet", "parquet", style)
    meta = json.loads(pq.read_schema(tmp_path / "log.parquet").metadata[b"tendon_finger"])
    assert meta["units"]["pip"] == "deg" and meta["units"]["flexor"] == "N" and meta["source"]["sha256"]


def test_a_lerobot_folder_with_the_truth_stripped(observed_finger, tmp_path):
    info = export_lerobot(observed_finger, tmp_path / "lerobot", observed=LoggerStyle(units="rad"))
    assert set(info["features"]) - {"timestamp", "frame_index", "episode_index", "index", "task_index"} == \
        {"observation.state", "action"}
    with Dataset(observed_finger) as ds:
        assert info["features"]["observation.state"]["names"] == ds.attrs["joint_names"]
        assert info["features"]["observation.state"]["units"] == ["rad"] * len(ds.attrs["joint_names"])
        assert info["total_episodes"] == sum(ds.trajectories(s) for s in ds.splits)


def test_a_style_that_cannot_be_read_back_is_refused(observed_finger, tmp_path, capsys):
    with pytest.raises(DatasetError, match="below half the record interval"):
        write_table(observed_finger, tmp_path / "a.csv", "csv", LoggerStyle(jitter=0.005))
    with pytest.raises(DatasetError, match="must exceed 5 record intervals"):
        write_table(observed_finger, tmp_path / "a.csv", "csv", LoggerStyle(gap=0.03))
    assert main(["export", "--data", str(observed_finger), "--format", "csv", "--out", str(tmp_path / "a.csv")]) == 2
    assert "give --strip-truth" in capsys.readouterr().err
    assert not (tmp_path / "a.csv").exists()
