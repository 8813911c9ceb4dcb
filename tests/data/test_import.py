"""pipeline import: logs read from every source, mapped, resampled, cut and split into an observation-only file that
every reader takes and that refuses exact arrays; and every bad input refused in one line, with nothing written."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from pipeline import load
from pipeline.cli.main import main
from pipeline.data.check import check_file
from pipeline.data.dataset import Dataset, DatasetError, coordinates
from pipeline.data.importer import ImportConfig, assign, import_logs, resample, stretches
from pipeline.data.logs import Episode, LogError, read_log
from pipeline.sim.models import ModelError

JOINTS = ["mcp_abd", "mcp", "pip", "dip"]
ACTUATORS = ["flexor", "extensor", "abductor", "adductor"]
DT = 0.01


def _log(rng: np.random.Generator, seconds: float, t0: float = 0.0, dt: float = DT) -> dict[str, np.ndarray]:
    """A finger's log: smooth angles within every joint's range (DIP 0.7 PIP), held tensions, stamps on a grid."""
    t = t0 + dt * np.arange(int(round(seconds / dt)) + 1)
    phase = rng.uniform(0, 2 * np.pi, 4)
    pip = 0.6 + 0.4 * np.sin(2 * np.pi * 0.7 * t + phase[2])
    columns = {"timestamp": t, "mcp_abd": 0.1 * np.sin(2 * np.pi * 0.5 * t + phase[0]),
               "mcp": 0.5 + 0.3 * np.sin(2 * np.pi * 0.4 * t + phase[1]), "pip": pip, "dip": 0.7 * pip}
    for k, a in enumerate(ACTUATORS):
        columns[a] = np.repeat(rng.uniform(0, 10, len(t) // 10 + 1), 10)[: len(t)] + k
    return columns


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> Path:
    import pyarrow as pa
    import pyarrow.csv as csv

    csv.write_csv(pa.table(columns), path)
    return path


def _stretches_log(rng) -> dict[str, np.ndarray]:
    """Three stretches of 2 s, 2 s and 4.5 s, each 1 s after the last."""
    parts = [_log(rng, 2.0), _log(rng, 2.0, t0=3.0), _log(rng, 4.5, t0=6.0)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def test_resample_takes_samples_on_the_grid_exactly_and_interpolates_between():
    rng = np.random.default_rng(0)
    t = 0.25 + DT * np.arange(11)
    q, u = rng.standard_normal((11, 2)), np.arange(11.0)[:, None]
    grid, qg, ug = resample(t, q, u, DT)
    assert np.array_equal(grid, t) and np.array_equal(qg, q) and np.array_equal(ug, u)  # bit for bit
    jittered = t + rng.uniform(-0.3, 0.3, len(t)) * DT
    grid, qg, ug = resample(jittered, q, u, DT)
    np.testing.assert_array_equal(grid, jittered[0] + DT * np.arange(len(grid)))
    assert grid[-1] <= jittered[-1] < grid[-1] + DT
    for k in range(q.shape[1]):  # the naive reference: numpy's linear interpolation
        np.testing.assert_allclose(qg[:, k], np.interp(grid, jittered, q[:, k]), rtol=0, atol=1e-14)
    held = u[np.searchsorted(jittered, grid, side="right") - 1]  # the last command at or before each grid time
    np.testing.assert_array_equal(ug, held)


def test_gaps_split_a_log_and_stretches_are_cut_into_trajectories_of_one_length(tmp_path):
    src = _write_csv(tmp_path / "log.csv", _stretches_log(np.random.default_rng(1)))
    log = read_log(src)
    assert [(s.start, s.stop) for s in stretches(log.episodes[0], 0.05)] == [(0, 201), (201, 402), (402, 853)]
    out = tmp_path / "mine.h5"
    done = import_logs(load("finger"), [src], out, ImportConfig(splits=(("train", (0,)), ("val", (1,)),
                                                                         ("test", (2,)), ("test_ood", (3,)))))
    # 2 s stretches give the length; the 4.5 s one two trajectories (the second from the first one's last record)
    # and a remainder of 50 records, dropped.
    assert done.records == 201 and done.provenance["resampling"]["dropped_records"] == 50
    assert sum(done.splits.values()) == 4
    with Dataset(out) as ds:
        assert ds.observation_only and ds.dt == pytest.approx(DT) and int(ds.attrs["record_every"]) == 10
        q = ds.read("test", ["q_obs"])["q_obs"][0]
        sources = [json.loads(s) for s in ds._h5()["test"]["excitation"].asstr()[()]]
        assert sources[0]["start_s"] == pytest.approx(6.0) and sources[0]["kind"] == "logged"
        assert json.loads(ds._h5()["test_ood"]["excitation"].asstr()[0])["start_s"] == pytest.approx(8.0)
        raw = log.episodes[0].columns
        np.testing.assert_array_equal(q[:, 2], raw["pip"][402:603])  # stamps on the grid: bit for bit
        assert coordinates(ds).reduced  # the finger's DIP-PIP equality: q_obs_ind is stored
        np.testing.assert_array_equal(ds.read("test", ["q_obs_ind"])["q_obs_ind"][0], q[:, :3])
        provenance = json.loads(ds.attrs["provenance"])
        assert provenance["sources"][0]["sha256"] == log.sha256 and provenance["sources"][0]["mapping"]["pip"] == "pip"
        assert ds.model_xml == Path(load("finger").path).read_text()  # as written, comments kept
    assert "truth: none" in check_file(out).summary()


def test_an_observation_only_file_refuses_exact_arrays_in_one_line(tmp_path):
    src = _write_csv(tmp_path / "log.csv", _stretches_log(np.random.default_rng(2)))
    out = tmp_path / "mine.h5"
    import_logs(load("finger"), [src], out, ImportConfig(seconds=1.0))
    with Dataset(out) as ds:
        for keys in (["q"], ["qdot", "q_obs"], ["p_ind"]):
            with pytest.raises(DatasetError, match=r"holds observations only \(truth: none") as err:
                ds.read("train", keys)
            assert "\n" not in str(err.value)
        with pytest.raises(DatasetError, match="no exact initial_state"):
            ds.initial_state("train")
        assert not ds.conservative


def test_check_refuses_truth_in_a_file_that_declares_none_and_names_that_are_not_the_models(tmp_path):
    src = _write_csv(tmp_path / "log.csv", _stretches_log(np.random.default_rng(2)))
    out = tmp_path / "mine.h5"
    import_logs(load("finger"), [src], out, ImportConfig(seconds=1.0))
    with h5py.File(out, "a") as f:
        f["train"].create_dataset("q", data=f["train"]["q_obs"][()])
    with pytest.raises(DatasetError, match=r"split 'train' declares no truth \(truth: none\) but holds \['q'\]"):
        check_file(out)
    import_logs(load("finger"), [src], out, ImportConfig(seconds=1.0), overwrite=True)
    with h5py.File(out, "a") as f:
        f.attrs["joint_names"] = ["a", "b", "c", "d"]
    with pytest.raises(DatasetError, match=r"joint_names \['a', 'b', 'c', 'd'\] are not the model's"):
        check_file(out)


def test_every_source_format_gives_the_same_file(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = _stretches_log(np.random.default_rng(3))
    csv_path = _write_csv(tmp_path / "log.csv", columns)
    pq.write_table(pa.table(columns), tmp_path / "log.parquet")
    np.savez(tmp_path / "log.npz", **columns)
    read = {}
    for src in (csv_path, tmp_path / "log.parquet", tmp_path / "log.npz"):
        out = tmp_path / f"{src.suffix[1:]}.h5"
        import_logs(load("finger"), [src], out, ImportConfig(seconds=1.0, seed=4))
        with Dataset(out) as ds:
            read[src.suffix] = {s: ds.read(s, ["q_obs", "ctrl_obs"]) for s in ds.splits}
    for other in (".parquet", ".npz"):
        for split, arrays in read[".csv"].items():
            for key in arrays:
                np.testing.assert_array_equal(read[other][split][key], arrays[key])


def test_map_units_and_split_lists_are_obeyed(tmp_path):
    columns = _stretches_log(np.random.default_rng(5))
    renamed = {("PIP_deg" if k == "pip" else k): (np.degrees(v) if k == "pip" else v) for k, v in columns.items()}
    renamed["temperature"] = np.full(len(columns["timestamp"]), 31.0)
    src = _write_csv(tmp_path / "log.csv", renamed)
    out = tmp_path / "mine.h5"
    cfg = ImportConfig(mapping=(("pip", "PIP_deg"),), units=(("pip", "deg"),), ignore=("temperature",), seconds=1.0,
                       splits=(("test_ood", (5, 6)), ("val", (0,))))
    done = import_logs(load("finger"), [src], out, cfg)
    assert done.provenance["splits"]["test_ood"] == [5, 6] and done.provenance["splits"]["val"] == [0]
    with Dataset(out) as ds:
        q = ds.read("val", ["q_obs"])["q_obs"][0]
        np.testing.assert_allclose(q[:, 2], columns["pip"][:101], rtol=1e-14)
        assert [json.loads(e)["index"] for e in ds._h5()["test_ood"]["excitation"].asstr()[()]] == [5, 6]


def test_the_seeded_rule_deals_every_split_and_is_repeatable():
    first = assign(20, ImportConfig(seed=7))
    assert first == assign(20, ImportConfig(seed=7)) and first != assign(20, ImportConfig(seed=8))
    assert sorted(i for v in first.values() for i in v) == list(range(20))
    assert {s: len(v) for s, v in first.items()} == {"train": 12, "val": 3, "test": 3, "test_ood": 2}
    with pytest.raises(LogError, match="too few for every split"):
        assign(3, ImportConfig())


def test_a_rate_is_refused_where_it_is_not_whole_timesteps(tmp_path):
    src = _write_csv(tmp_path / "log.csv", _stretches_log(np.random.default_rng(6)))
    with pytest.raises(LogError, match="not a whole number of the model's 0.001 s timestep"):
        import_logs(load("finger"), [src], tmp_path / "mine.h5", ImportConfig(rate=0.3e3 / 0.7))
    done = import_logs(load("finger"), [src], tmp_path / "mine.h5", ImportConfig(rate=50.0, seconds=1.0))
    assert done.dt == pytest.approx(0.02) and done.records == 51


# ----------------------------------------------------------------------------- bad input: one line, nothing written


def _bad(tmp_path, columns: dict | None = None, *, text: str | None = None, extra: list[str] = (),
         model: str = "finger", name: str = "log.csv") -> str:
    """Runs the CLI on a bad log; returns its one-line error after checking nothing was written."""
    src = tmp_path / name
    if text is not None:
        src.write_text(text)
    elif columns is not None:
        _write_csv(src, columns)
    out = tmp_path / "out" / "mine.h5"
    out.parent.mkdir(exist_ok=True)
    before = set(os.listdir(out.parent))
    return_code = main(["import", "--model", model, "--from", str(src), "--out", str(out), *extra])
    assert return_code == 1
    assert set(os.listdir(out.parent)) == before  # no file, no temporary
    return src


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err
    return err


def test_timestamps_that_go_backwards_or_repeat(tmp_path, capsys):
    columns = _log(np.random.default_rng(7), 2.0)
    columns["timestamp"][5] = columns["timestamp"][3]
    src = _bad(tmp_path, columns)
    assert f"{src}: row 6, column 'timestamp': the timestamp goes backwards" in _error(capsys)
    columns["timestamp"][5] = columns["timestamp"][4]
    _bad(tmp_path, columns)
    assert "row 6, column 'timestamp': the timestamp repeats" in _error(capsys)


def test_nan_or_empty_cells(tmp_path, capsys):
    columns = _log(np.random.default_rng(8), 2.0)
    columns["pip"][9] = np.nan
    src = _bad(tmp_path, columns)
    assert f"{src}: row 10, column 'pip': the cell holds nan" in _error(capsys)
    lines = _write_csv(tmp_path / "ok.csv", _log(np.random.default_rng(8), 2.0)).read_text().splitlines()
    cells = lines[12].split(",")
    cells[3] = ""
    lines[12] = ",".join(cells)
    _bad(tmp_path, text="\n".join(lines) + "\n")
    assert "row 12, column 'pip': the cell is empty" in _error(capsys)


def test_a_column_that_maps_to_nothing(tmp_path, capsys):
    columns = _log(np.random.default_rng(9), 2.0)
    columns["thumb"] = columns["pip"]
    src = _bad(tmp_path, columns)
    err = _error(capsys)
    assert f"{src}: column(s) ['thumb'] map to nothing" in err and "--ignore" in err


def test_a_joint_or_actuator_with_no_column(tmp_path, capsys):
    columns = _log(np.random.default_rng(10), 2.0)
    del columns["dip"], columns["abductor"]
    columns["DIP"] = 0.7 * columns["pip"]
    src = _bad(tmp_path, columns)
    err = _error(capsys)
    assert (f"{src}: no column for joint(s) ['dip']; no column for actuator(s) ['abductor']; column(s) ['DIP'] map "
            f"to nothing") in err
    _bad(tmp_path, columns, extra=["--map", "dip=DIP"])
    assert "no column for actuator(s) ['abductor']" in _error(capsys)


def test_units_that_cannot_be_right(tmp_path, capsys):
    columns = _log(np.random.default_rng(11), 2.0)
    degrees = {k: (np.degrees(v) if k in JOINTS else v) for k, v in columns.items()}
    src = _bad(tmp_path, degrees)
    err = _error(capsys)
    worst = int(np.argmax(np.maximum(-0.5 - degrees["mcp"], degrees["mcp"] - 1.6)))
    assert f"{src}: row {worst + 1}, column 'mcp'" in err
    assert "by more than a turn: are they degrees? (--units deg)" in err
    assert main(["import", "--model", "finger", "--from", str(src), "--out", str(tmp_path / "ok.h5"),
                 "--units", "deg", "--seconds", "0.5"]) == 0  # the same log, in the right units


def test_an_empty_file(tmp_path, capsys):
    src = _bad(tmp_path, text="")
    assert _error(capsys) == f"error: {src}: the file is empty"
    src = _bad(tmp_path, text="timestamp,mcp_abd,mcp,pip,dip,flexor,extensor,abductor,adductor\n")
    assert _error(capsys) == f"error: {src}: the file holds no rows"


def test_a_lerobot_folder_without_info_json(tmp_path, capsys):
    folder = tmp_path / "lerobot"
    (folder / "data" / "chunk-000").mkdir(parents=True)
    src = _bad(tmp_path, name="lerobot")
    assert _error(capsys) == f"error: {src}: a folder with no .csv, .parquet or .npz logs and no meta/info.json (a " \
                             f"LeRobot dataset)"


def test_a_folder_of_logs_and_several_paths_after_one_from_are_each_file_imported(tmp_path, capsys):
    rng = np.random.default_rng(5)
    logs = tmp_path / "logs"
    logs.mkdir()
    for k in range(2):
        _write_csv(logs / f"run{k}.csv", _stretches_log(rng))
    np.savez(logs / "run2.npz", **_stretches_log(rng))
    (logs / "notes.txt").write_text("not a log")
    files = sorted(p for p in logs.iterdir() if p.suffix != ".txt")
    out = {}
    for name, sources in (("folder", [str(logs)]), ("files", [str(p) for p in files])):
        out[name] = tmp_path / f"{name}.h5"
        assert main(["import", "--model", "finger", "--from", *sources, "--out", str(out[name]), "--seconds",
                     "1"]) == 0
    with Dataset(out["folder"]) as a, Dataset(out["files"]) as b:
        assert [s["path"] for s in json.loads(a.attrs["provenance"])["sources"]] == [str(p) for p in files]
        for split in a.splits:
            np.testing.assert_array_equal(a.read(split, ["q_obs"])["q_obs"], b.read(split, ["q_obs"])["q_obs"])
    assert main(["import", "--model", "finger", "--from", str(logs), str(files[0]), "--out",
                 str(tmp_path / "twice.h5")]) == 1
    assert f"{files[0]}: given twice" in _error(capsys)


def test_two_columns_of_one_name(tmp_path, capsys):
    src = _bad(tmp_path, text="timestamp,mcp,mcp\n0,0.1,0.2\n0.01,0.1,0.2\n")
    assert _error(capsys) == f"error: {src}: two columns are named 'mcp': each signal needs a name of its own"


def test_timestamps_in_milliseconds_are_named_as_such(tmp_path, capsys):
    columns = _log(np.random.default_rng(8), 3.0)
    columns["timestamp"] = columns["timestamp"] * 1000 + 1.7e12
    _bad(tmp_path, columns)
    err = _error(capsys)
    assert "the median interval between the logs' stamps is 10 s" in err and "--time-unit ms" in err
    assert "np." not in err


def test_a_model_with_a_free_joint(tmp_path, capsys):
    xml = tmp_path / "free.xml"
    xml.write_text('<mujoco><worldbody><body name="b"><freejoint name="float"/><geom size="0.1"/></body>'
                   "</worldbody></mujoco>")
    columns = _log(np.random.default_rng(12), 2.0)
    _bad(tmp_path, columns, model=str(xml))
    assert "has a free joint 'float'" in _error(capsys)
    with pytest.raises(ModelError):
        import_logs(load(xml), [tmp_path / "log.csv"], tmp_path / "x.h5")


def test_episode_rows_count_from_one_after_the_header(tmp_path):
    src = _write_csv(tmp_path / "log.csv", _log(np.random.default_rng(13), 1.0))
    episode = read_log(src).episodes[0]
    assert isinstance(episode, Episode) and episode.rows[0] == 1 and len(episode.rows) == 101
    assert math.isclose(episode.time[-1], 1.0)
    with h5py.File(tmp_path / "x.h5", "w"):
        pass  # an .h5 is no log
    with pytest.raises(LogError, match="cannot tell its format from the suffix '.h5'"):
        read_log(tmp_path / "x.h5")


def test_every_import_flag_reaches_the_file(tmp_path):
    columns = _stretches_log(np.random.default_rng(14))
    renamed = {("clock" if k == "timestamp" else "PIP" if k == "pip" else k): v for k, v in columns.items()}
    renamed["PIP"] = np.degrees(renamed["PIP"])
    renamed["spare"] = np.zeros(len(renamed["clock"]))
    renamed["clock"] = renamed["clock"] * 1000  # in ms
    src = _write_csv(tmp_path / "log.csv", renamed)
    out = tmp_path / "mine.h5"
    assert main(["import", "--model", "finger", "--from", str(src), "--out", str(out), "--map", "pip=PIP",
                 "--units", "PIP=deg", "--ignore", "spare", "--time", "clock", "--time-unit", "ms", "--rate", "50",
                 "--max-gap", "0.5", "--seconds", "1", "--min-seconds", "0.5", "--split", "val=1,2", "--split",
                 "test=3", "--seed", "9"]) == 0
    with Dataset(out) as ds:
        cfg = json.loads(ds.attrs["config"])
        assert cfg == {"mapping": [["pip", "PIP"]], "units": [["PIP", "deg"]], "ignore": ["spare"],
                       "time_column": "clock", "time_unit": "ms", "rate": 50.0, "max_gap": 0.5, "seconds": 1.0,
                       "min_seconds": 0.5, "splits": [["val", [1, 2]], ["test", [3]]], "seed": 9}
        assert set(cfg) == {f.name for f in dataclasses.fields(ImportConfig)}, "an import option is missing here"
        assert ds.dt == pytest.approx(0.02) and ds.trajectories("val") == 2 and ds.trajectories("test") == 1
        resampling = json.loads(ds.attrs["provenance"])["resampling"]
        assert resampling["max_gap_s"] == 0.5 and resampling["records"] == 51
    assert main(["import", "--model", "finger", "--from", str(src), "--out", str(out), "--map", "pip=PIP"]) == 1
