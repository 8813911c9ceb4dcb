"""The Ray backend: the same bits as in process, bounded in flight, resumable, clean on interrupt, clear errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import torch

from pipeline import load
from pipeline.benchmarks.benchmark import run_dataset
from pipeline.benchmarks.protocol import Protocol
from pipeline.cli.main import main
from pipeline.data import generate as data
from pipeline.execution import distributed
from pipeline.records.run import RUN_JSON
from pipeline.sim.plan import DataConfig, plan

# make test installs the ray extra and CI must test this backend: skip only outside CI.
ray = pytest.importorskip("ray") if not os.environ.get("CI") else __import__("ray")

TIMING = {"seconds", "created_utc"}  # wall-clock fields: the only ones allowed to differ between backends


@pytest.fixture(scope="module", autouse=True)
def ray_instance():
    """One local instance for the module: starting Ray costs seconds."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    yield
    ray.shutdown()


def _same_files(a, b) -> None:
    """Every array and attribute of two dataset files equal (bit for bit), apart from the creation time."""
    with h5py.File(a) as fa, h5py.File(b) as fb:
        names_a, names_b = [], []
        fa.visit(names_a.append)
        fb.visit(names_b.append)
        assert names_a == names_b
        for name in names_a:
            if isinstance(fa[name], h5py.Dataset):
                assert fa[name].dtype == fb[name].dtype, name
                assert np.array_equal(fa[name][()], fb[name][()]), name
            assert {k: str(v) for k, v in fa[name].attrs.items()} == {k: str(v) for k, v in fb[name].attrs.items()}
        differ = {k for k in fa.attrs if not np.array_equal(fa.attrs[k], fb.attrs[k])}
        assert differ <= {"created_utc"} and set(fa.attrs) == set(fb.attrs)


@pytest.mark.parametrize("name, cfg", [
    ("finger", DataConfig(trajectories=10, seconds=0.5, seed=3)),  # a joint equality: the reduced arrays too
    ("joint", DataConfig(trajectories=8, seconds=1.0, seed=4)),  # the paper table
    ("hand", DataConfig(trajectories=6, seconds=0.3, seed=5, threads=1)),  # threads: not part of the bits
])
def test_ray_data_is_bit_identical_and_bounded_in_flight(name, cfg, tmp_path):
    model = load(name)
    local = data.generate_file(tmp_path / "local.h5", model, cfg)
    seen: list[int] = []
    chunks = distributed.ray_chunks(distributed.RayConfig(chunk=1, max_in_flight=3), on_flight=seen.append)
    written: list[int] = []
    remote = data.generate_file(tmp_path / "ray.h5", model, cfg, chunks=chunks, progress=written.append)
    _same_files(local, remote)
    total = sum(len(v) for v in plan(model, cfg).qpos0.values())
    assert len(seen) == sum(written) == total  # a task per trajectory (chunk=1), each written once
    assert max(seen) == 3  # the bound is reached and never passed


def test_pieces_follow_the_plan_and_never_straddle_splits():
    model = load("joint")
    p = plan(model, DataConfig(trajectories=10, seed=0))
    pieces = distributed.pieces(p, 3)
    assert [s for s, _, _ in pieces] == sorted([s for s, _, _ in pieces], key=list(p.qpos0).index)
    for split in p.qpos0:
        mine = [(lo, hi) for s, lo, hi in pieces if s == split]
        assert mine[0][0] == 0 and mine[-1][1] == len(p.qpos0[split])
        assert all(a[1] == b[0] for a, b in zip(mine, mine[1:], strict=False))
        assert all(0 < hi - lo <= 3 for lo, hi in mine)


def test_an_interrupted_ray_run_leaves_no_file_and_cancels_its_tasks(tmp_path, monkeypatch):
    cancelled = []
    real_cancel = ray.cancel
    monkeypatch.setattr(ray, "cancel", lambda ref, **kw: (cancelled.append(ref), real_cancel(ref, **kw)))
    chunks = distributed.ray_chunks(distributed.RayConfig(chunk=1, max_in_flight=4))

    def interrupt(_: int) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        data.generate_file(tmp_path / "x.h5", load("finger"), DataConfig(trajectories=12, seconds=0.5),
                           chunks=chunks, progress=interrupt)
    assert list(tmp_path.iterdir()) == []
    assert len(cancelled) == 3  # the bound was 4, the first result had been taken


def test_cli_data_on_ray_and_its_errors(tmp_path, capsys, monkeypatch):
    def run(out, *extra: str) -> int:
        return main(["data", "--model", "joint", "--out", str(out), "--trajectories", "6", "--seconds", "0.5",
                     "--quiet", *extra])

    out, bad = tmp_path / "j.h5", tmp_path / "bad.h5"
    assert run(out, "--backend", "ray", "--max-in-flight", "2") == 0
    assert "wrote" in capsys.readouterr().out
    assert run(bad, "--backend", "ray", "--address", "127.0.0.1:1") == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: cannot reach the Ray cluster at 127.0.0.1:1") and "\n" not in err
    assert list(tmp_path.iterdir()) == [out]
    assert run(bad, "--address", "127.0.0.1:1") == 2
    assert "needs --backend ray" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    assert run(bad, "--backend", "ray") == 1
    assert capsys.readouterr().err.strip() == f"error: {distributed.INSTALL_HINT}"


# ----------------------------------------------------------------------------- benchmark

TINY = Protocol(learners=("nn", "node"), seeds=2, lr_factors=(1.0,), rollout_steps=0, search_epochs=1, epochs=2,
                steps_per_epoch=5, patience=2, horizons_s=(0.5,), evaluate_kwargs=(("max_trajectories", 1),),
                workers=1)


def _plain(value, root):
    """A result with its timing fields dropped and its own folder's path made relative."""
    if isinstance(value, dict):
        return {k: _plain(v, root) for k, v in value.items() if k not in TIMING}
    if isinstance(value, list):
        return [_plain(v, root) for v in value]
    return value.replace(str(root), "<out>") if isinstance(value, str) else value


def _tensors_equal(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_tensors_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_tensors_equal(x, y) for x, y in zip(a, b, strict=True))
    return True  # not a tensor: compared through run.json and results.json


@pytest.fixture(scope="module")
def benchmarks(joint_h5, tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    # Ray first, as the CLI does it, with one session for every batch: Ray's tasks are many times slower to
    # start after this process has trained in itself (measured here; the cause is not known), which the CLI
    # never does before a Ray batch.
    with distributed.connect():
        remote = run_dataset(joint_h5, root / "ray" / "joint", TINY, mapper=distributed.ray_map()).to_dict()
    local = run_dataset(joint_h5, root / "local" / "joint", TINY).to_dict()
    return root, local, remote


def test_the_benchmark_on_ray_gives_the_in_process_results(benchmarks):
    root, local, remote = benchmarks
    assert _plain(local, root / "local") == _plain(remote, root / "ray")
    runs = sorted(p.relative_to(root / "local") for p in (root / "local").rglob(RUN_JSON))
    assert len(runs) == 6  # 2 learners x (1 search setting + 2 seeds)
    for run in runs:
        a, b = (json.loads((root / side / run).read_text()) for side in ("local", "ray"))
        assert _plain(a, root / "local") == _plain(b, root / "ray"), run
        for name in ("checkpoint.pt", "last.pt"):
            ta, tb = (torch.load(root / side / run.parent / name, weights_only=True) for side in ("local", "ray"))
            assert _tensors_equal(ta, tb), (run, name)


def test_the_benchmark_on_ray_resumes_without_training_again(benchmarks, joint_h5):
    root, _, remote = benchmarks
    out = root / "ray" / "joint"
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob(RUN_JSON)}
    again = run_dataset(joint_h5, out, TINY, mapper=distributed.ray_map())
    assert {p: p.stat().st_mtime_ns for p in out.rglob(RUN_JSON)} == stamps
    assert again.to_dict()["models"] == remote["models"]


def test_ray_config_is_checked():
    with pytest.raises(ValueError, match="chunk must be >= 1"):
        distributed.RayConfig(chunk=0)
    with pytest.raises(ValueError, match="HOST:PORT"):
        with distributed.connect(distributed.RayConfig(address="nowhere")):
            pass


def test_sigterm_during_a_ray_data_run_exits_cleanly_and_leaves_no_file(tmp_path):
    out = tmp_path / "hand.h5"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "data", "--model", "hand", "--out", str(out),
                             "--trajectories", "40", "--seconds", "10", "--backend", "ray", "--quiet"],
                            stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".hand.h5.*.tmp")):
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)
    time.sleep(1.0)  # Ray is up before the file is opened: its tasks are running now
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "error: terminated"
    assert list(tmp_path.iterdir()) == []


def test_cli_scaling_measures_both_backends_into_the_readme(tmp_path, capsys):
    from pipeline.cli.common import SCALING_BLOCK

    readme = tmp_path / "README.md"
    readme.write_text(f"x\n{SCALING_BLOCK.begin}\nold\n{SCALING_BLOCK.end}\ny\n")
    assert main(["scaling", "--model", "joint", "--trajectories", "4", "--seconds", "0.2", "--workers", "1",
                 "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "| in process (native threads) | 1 |" in text and "| Ray (local instance) | 1 |" in text
    assert "file per 1,000 trajectories (linear from 5)" in text and "not measured" in text and "old" not in text
    assert capsys.readouterr().out in text


def test_cli_benchmark_on_ray(joint_h5, tmp_path, capsys):
    out = tmp_path / "bench"
    args = ["benchmark", "--data", str(joint_h5), "--out", str(out), "--learners", "nn", "--seeds", "1",
            "--lr-factors", "1", "--rollout-steps", "0", "--search-epochs", "1", "--epochs", "1",
            "--steps-per-epoch", "3", "--horizons", "0.5", "--max-trajectories", "1", "--backend", "ray"]
    assert main(args) == 0
    assert (out / "joint" / "seed0" / "nn" / RUN_JSON).is_file() and (out / "joint" / "results.json").is_file()
    assert main([*args, "--address", "127.0.0.1:1"]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("error: cannot reach the Ray cluster")
