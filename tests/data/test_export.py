"""The LeRobot v3 export: its metadata, its frames against the HDF5 file, its statistics (per episode
and merged, as LeRobot computes them) against numpy, its dataset card, and Rerun's own loader.

LeRobot itself is not installed here (its pins conflict with ours): ``make lerobot-check`` runs
LeRobot 0.4.4's own code on an export (tools/lerobot_check.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader

from pipeline.cli.main import main
from pipeline.data.dataset import Dataset, DatasetError, sha256
from pipeline.data.export import export_lerobot

RERUN = Path(sys.executable).with_name("rerun")
# LeRobot's statistics (lerobot/datasets/compute_stats.py): DEFAULT_QUANTILES under their keys, read
# off a histogram of RunningQuantileStats' 5000 bins.
MOMENTS = ("min", "max", "mean", "std", "count")
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
BINS = 5000
EPS = np.finfo(np.float64).eps


@pytest.fixture(scope="module")
def exported(finger_h5, tmp_path_factory) -> tuple[Dataset, Path, dict]:
    out = tmp_path_factory.mktemp("lerobot") / "finger"
    assert main(["export", "--data", str(finger_h5), "--format", "lerobot", "--out", str(out)]) == 0
    return Dataset(finger_h5), out, json.loads((out / "meta/info.json").read_text())


def _frames(out: Path) -> dict[str, np.ndarray]:
    table = pq.read_table(sorted((out / "data").glob("chunk-*/file-*.parquet")))
    return {name: np.array(table.column(name).to_pylist()) for name in table.column_names}


def _episode_frames(out: Path, info: dict) -> list[tuple[dict, dict[str, np.ndarray]]]:
    """Each episode's meta/episodes row with its frames of every feature, (T, width) in float64."""
    frames = _frames(out)
    rows = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    return [(row, {k: frames[k][row["dataset_from_index"]:row["dataset_to_index"]].reshape(row["length"], -1)
                   .astype(np.float64) for k in info["features"]}) for row in rows]


def _quantile_tolerance(x: np.ndarray) -> np.ndarray:
    """How far LeRobot's quantile of each column of x may be from the ``ceil(q n)``-th smallest value:
    it interpolates inside the histogram bin that holds that value, so by one bin width (its span over
    BINS, with the 1e-10 margins), plus the float64 rounding of the bin edges."""
    return (x.max(0) - x.min(0) + 2e-10) / BINS + 4 * EPS * np.abs(x).max(0)


def test_info_counts_every_sample_and_names_every_column(exported):
    ds, _, info = exported
    T = len(ds.time("train"))
    assert info["codebase_version"] == "v3.0" and info["robot_type"] == "finger"
    assert info["total_frames"] == sum(ds.trajectories(s) * len(ds.time(s)) for s in ds.splits)
    assert info["total_episodes"] == sum(ds.trajectories(s) for s in ds.splits)
    assert info["fps"] == round(1 / ds.dt) == 100 and T > 1
    first = 0
    for split in ds.splits:  # whole trajectories, in split order
        assert info["splits"][split] == f"{first}:{first + ds.trajectories(split)}"
        first += ds.trajectories(split)
    state = info["features"]["observation.state"]
    joints = list(ds.attrs["joint_names"])
    assert state["names"] == [f"q.{j}" for j in joints] + [f"qdot.{j}" for j in joints]
    assert state["units"] == ["rad"] * 4 + ["rad/s"] * 4 and state["shape"] == [8]
    assert info["features"]["action"]["names"] == list(ds.attrs["actuator_names"])
    assert info["features"]["action"]["units"] == ["N"] * 4
    assert info["features"]["observation.momentum"]["units"] == ["N m s"] * 4
    assert info["features"]["observation.momentum_independent"]["shape"] == [3]
    assert info["features"]["observation.energy"]["units"] == ["J", "J"]
    assert info["source"]["sha256"] == sha256(ds.path) and info["source"]["model_sha256"] == ds.attrs["model_sha256"]


def test_frames_are_the_files_values_and_stats_are_theirs(exported):
    ds, out, info = exported
    frames = _frames(out)
    assert len(frames["index"]) == info["total_frames"]
    assert np.array_equal(frames["index"], np.arange(info["total_frames"]))
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pylist()
    kinds = {t["task_index"]: t["task"] for t in tasks}
    e = 0
    for split in ds.splits:
        a = ds.read(split, ["q", "qdot", "ctrl", "p", "p_ind", "energy_kinetic", "energy_potential"])
        for k, kind in enumerate(ds.excitation(split)):
            rows = slice(episodes[e]["dataset_from_index"], episodes[e]["dataset_to_index"])
            assert episodes[e]["length"] == rows.stop - rows.start == len(ds.time(split))
            assert np.array_equal(frames["episode_index"][rows], np.full(rows.stop - rows.start, e))
            expected = np.concatenate([a["q"][k], a["qdot"][k]], -1).astype(np.float32)
            assert np.array_equal(frames["observation.state"][rows], expected), (split, k)
            assert np.array_equal(frames["action"][rows], a["ctrl"][k].astype(np.float32))
            assert np.array_equal(frames["observation.momentum_independent"][rows], a["p_ind"][k].astype(np.float32))
            energy = np.stack([a["energy_kinetic"][k], a["energy_potential"][k]], -1).astype(np.float32)
            assert np.array_equal(frames["observation.energy"][rows], energy)
            assert {kinds[t] for t in frames["task_index"][rows]} == {kind["kind"]} == set(episodes[e]["tasks"])
            assert np.allclose(frames["timestamp"][rows], ds.time(split), atol=1e-5)
            e += 1
    stats = json.loads((out / "meta/stats.json").read_text())
    state = frames["observation.state"].astype(np.float64)
    assert np.allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-12, atol=1e-12)
    assert np.allclose(stats["observation.state"]["std"], state.std(0), rtol=1e-9, atol=1e-12)
    assert stats["action"]["min"] == frames["action"].min(0).astype(np.float64).tolist()
    assert stats["observation.state"]["count"] == [info["total_frames"]]


def test_float64_keeps_every_value_exactly(finger_h5, tmp_path):
    out = tmp_path / "exact"
    export_lerobot(finger_h5, out, dtype="float64")
    frames, ds = _frames(out), Dataset(finger_h5)
    n = ds.trajectories("train") * len(ds.time("train"))
    q = ds.read("train", ["q"])["q"].reshape(n, -1)
    assert np.array_equal(frames["observation.state"][:n, :4], q)


def test_rerun_opens_the_export_as_lerobot_episodes(exported, tmp_path):
    ds, out, info = exported
    saved = tmp_path / "check.rrd"
    run = subprocess.run([str(RERUN), str(out), "--save", str(saved), "--port", "0"], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    reader = RrdReader(saved)
    recordings = {r.recording_id: r for r in reader.recordings()}
    assert len(recordings) == info["total_episodes"]
    frames = _frames(out)
    T = len(ds.time("train"))
    got = [np.asarray(row) for chunk in reader.stream(store=recordings["episode_1"])
           if chunk.entity_path == "/observation.state"
           for batch in [chunk.to_record_batch()] if "Scalars:scalars" in batch.schema.names
           for row in batch.column("Scalars:scalars").to_pylist()]
    assert np.array_equal(np.array(got, dtype=np.float32), frames["observation.state"][T : 2 * T])


def test_export_refuses_bad_requests_and_leaves_nothing(finger_h5, joint_h5, tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    assert main(["export", "--data", str(finger_h5), "--format", "lerobot", "--out", str(taken)]) == 1
    assert "exists: pass --overwrite" in capsys.readouterr().err
    assert (taken / "keep.txt").read_text() == "mine"
    assert main(["export", "--data", str(tmp_path / "none.h5"), "--format", "lerobot", "--out",
                 str(tmp_path / "x")]) == 1
    assert "dataset not found" in capsys.readouterr().err
    with pytest.raises(DatasetError, match="unknown dtype"):
        export_lerobot(finger_h5, tmp_path / "y", dtype="float16")
    # --overwrite replaces the folder whole; a joint (no equality) has no independent momenta
    info = export_lerobot(joint_h5, taken, overwrite=True)
    assert not (taken / "keep.txt").exists() and "observation.momentum_independent" not in info["features"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]  # no temporaries, nothing half-written


def test_a_failed_export_leaves_no_folder(finger_h5, tmp_path, monkeypatch):
    import pipeline.data.export as export

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(export, "_tasks_table", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        export_lerobot(finger_h5, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_a_killed_exports_leftover_folder_is_removed_by_the_next_export(finger_h5, tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    leftover = tmp_path / f".out.{int(dead.stdout)}.abcd.tmp"  # what a SIGKILLed writer leaves
    (leftover / "data").mkdir(parents=True)
    export_lerobot(finger_h5, tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_quantiles_are_lerobots_histogram_estimates_of_the_frames(exported):
    _, out, info = exported
    stats = json.loads((out / "meta/stats.json").read_text())
    episodes = _episode_frames(out, info)
    for feature in info["features"]:
        centre, tolerance, total = 0.0, 0.0, 0
        for row, frames in episodes:
            x = np.sort(frames[feature], axis=0)
            n, tol = len(x), _quantile_tolerance(x)
            for key, q in QUANTILES.items():
                kth = x[int(np.ceil(q * n)) - 1]  # the ceil(q n)-th smallest, as LeRobot's target count q n
                got = np.asarray(row[f"stats/{feature}/{key}"])
                assert np.all(np.abs(got - kth) <= tol), (row["episode_index"], feature, key, got - kth, tol)
            centre = centre + n * x[np.ceil(np.array(list(QUANTILES.values())) * n).astype(int) - 1]
            tolerance, total = tolerance + n * tol, total + n
        # Dataset-wide, LeRobot averages the episodes' quantiles weighted by their frame counts
        # (aggregate_feature_stats), so stats.json is within the same average of the bin widths.
        got = np.array([stats[feature][key] for key in QUANTILES])
        assert np.all(np.abs(got - centre / total) <= tolerance / total), feature


def test_every_episode_carries_lerobots_stats_columns(exported):
    _, out, info = exported
    schema = pq.read_schema(out / "meta/episodes/chunk-000/file-000.parquet")
    for feature, spec in info["features"].items():
        integer = spec["dtype"] == "int64"
        for stat in (*MOMENTS, *QUANTILES):
            # As LeRobot's writer stores them: lists of doubles, of int64 for count and for an integer
            # feature's min and max (pyarrow's types for numpy's tolist()).
            whole = stat == "count" or (integer and stat in ("min", "max"))
            assert schema.field(f"stats/{feature}/{stat}").type == pa.list_(pa.int64() if whole else pa.float64())
    for row, frames in _episode_frames(out, info):
        for feature, x in frames.items():
            s = {stat: np.asarray(row[f"stats/{feature}/{stat}"]) for stat in (*MOMENTS, *QUANTILES)}
            width = info["features"][feature]["shape"][0]
            assert all(v.shape == (width,) for k, v in s.items() if k != "count"), feature
            assert s["count"].tolist() == [row["length"]] == [len(x)]
            assert np.array_equal(s["min"], x.min(0)) and np.array_equal(s["max"], x.max(0)), feature
            scale = np.abs(x).max(0)
            assert np.all(np.abs(s["mean"] - x.mean(0)) <= 1e-12 * scale), feature
            assert np.all(np.abs(s["std"] - x.std(0)) <= 1e-12 * scale), feature


def test_per_episode_stats_merge_into_stats_json(exported):
    _, out, info = exported
    stats = json.loads((out / "meta/stats.json").read_text())
    episodes = _episode_frames(out, info)
    everything = {k: np.concatenate([frames[k] for _, frames in episodes]) for k in info["features"]}
    for feature in info["features"]:
        col = {stat: np.array([row[f"stats/{feature}/{stat}"] for row, _ in episodes], dtype=np.float64)
               for stat in (*MOMENTS, *QUANTILES)}
        n = col["count"]  # (episodes, 1): each episode's weight
        total = n.sum()
        mean = (col["mean"] * n).sum(0) / total
        # The parallel variance: within-episode variance plus the spread of the episode means.
        std = np.sqrt(((col["std"] ** 2 + (col["mean"] - mean) ** 2) * n).sum(0) / total)
        s = {k: np.asarray(v, dtype=np.float64) for k, v in stats[feature].items()}
        x = everything[feature]
        scale = np.abs(x).max(0)
        assert s["count"].tolist() == [total] == [len(x)] == [info["total_frames"]]
        assert np.array_equal(s["min"], col["min"].min(0)) and np.array_equal(s["max"], col["max"].max(0))
        assert np.array_equal(s["min"], x.min(0)) and np.array_equal(s["max"], x.max(0)), feature
        for name, merged, direct in (("mean", mean, x.mean(0)), ("std", std, x.std(0))):
            assert np.all(np.abs(s[name] - merged) <= 1e-12 * scale), (feature, name)
            assert np.all(np.abs(s[name] - direct) <= 1e-12 * scale), (feature, name)
        for key in QUANTILES:
            assert np.all(np.abs(s[key] - (col[key] * n).sum(0) / total) <= 1e-12 * scale), (feature, key)


def test_an_episode_of_one_frame_takes_its_mean_for_every_quantile():
    from pipeline.data.lerobot_stats import feature_stats as _feature_stats

    s = _feature_stats(np.array([[1.5, -2.0]], dtype=np.float32))  # LeRobot's _compute_basic_stats
    assert s["count"].tolist() == [1] and s["std"].tolist() == [0.0, 0.0]
    assert all(s[key].tolist() == [1.5, -2.0] for key in QUANTILES)


def test_the_dataset_card_names_the_source_and_reads_as_lerobots(exported):
    ds, out, info = exported
    card = (out / "README.md").read_text()
    front, body = card.split("\n---\n", 1)
    assert front.startswith("---\n")
    front = front.splitlines()
    for block in (["task_categories:", "- robotics"], ["tags:", "- LeRobot"],
                  ["configs:", "- config_name: default", "  data_files: data/*/*.parquet"]):
        i = front.index(block[0])
        assert front[i : i + len(block)] == block
    assert "license: unknown" in front  # none chosen unless the exporter says
    assert sorted(out.glob("data/*/*.parquet")) == sorted((out / "data").glob("chunk-*/file-*.parquet"))
    assert sha256(ds.path) in body and ds.attrs["model_sha256"] in body and str(ds.path) in body
    for split, span in info["splits"].items():
        assert f"| {split} | {span} |" in body
    assert "| rad, rad, rad, rad, rad/s, rad/s, rad/s, rad/s |" in body  # observation.state's units


def test_the_cards_license_is_the_exporters_choice(joint_h5, tmp_path):
    assert main(["export", "--data", str(joint_h5), "--format", "lerobot", "--out", str(tmp_path / "j"),
                 "--license", "cc-by-4.0"]) == 0
    card = (tmp_path / "j" / "README.md").read_text()
    assert "\nlicense: cc-by-4.0\n" in card.split("\n---\n", 1)[0] + "\n" and "**License:** cc-by-4.0" in card


def test_a_feature_of_width_one_is_a_plain_value_per_frame(joint_h5, tmp_path):
    # LeRobot's reader (get_hf_features_from_features) declares a shape-[1] feature a scalar, and
    # cannot cast a one-element list to it: the joint's single actuator and momentum are plain floats.
    info = export_lerobot(joint_h5, tmp_path / "joint")
    assert info["features"]["action"]["shape"] == info["features"]["observation.momentum"]["shape"] == [1]
    schema = pq.read_schema(tmp_path / "joint/data/chunk-000/file-000.parquet")
    for feature, spec in info["features"].items():
        if spec["dtype"] == "float32":
            width = spec["shape"][0]
            assert schema.field(feature).type == (pa.list_(pa.float32(), width) if width > 1 else pa.float32())
    ds = Dataset(joint_h5)
    n = ds.trajectories("train") * len(ds.time("train"))
    ctrl = ds.read("train", ["ctrl"])["ctrl"].reshape(n)
    assert np.array_equal(_frames(tmp_path / "joint")["action"][:n], ctrl.astype(np.float32))
