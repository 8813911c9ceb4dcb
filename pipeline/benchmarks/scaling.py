"""The README's "Scaling" figures, measured in one run (``python -m pipeline scaling``, ``make scaling``).

What a user who outgrows two cores needs to size a cluster: the data stage's trajectories per
second per core, in process and on Ray with 1 and 2 workers; the rate of the one HDF5 writer every
chunk streams into (the serial part, which a cluster does not parallelise); and the file size per
1,000 trajectories. The output is a markdown table the README carries verbatim; the projection it
prints is arithmetic on these figures, not a measurement. Speed is never a test.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from pipeline.data import dataset
from pipeline.data import generate as data
from pipeline.execution import distributed
from pipeline.sim import plan, simulate
from pipeline.sim.models import Model

MB = 1e6


@dataclasses.dataclass(frozen=True)
class Rate:
    """One timed data stage: plan, simulation, physics and the HDF5 file, end to end."""

    backend: str
    workers: int  # cores used: rollout threads in process, Ray workers (one CPU each) on Ray
    trajectories: int
    seconds: float

    @property
    def per_second(self) -> float:
        return self.trajectories / self.seconds

    @property
    def per_core(self) -> float:
        return self.per_second / self.workers


@dataclasses.dataclass(frozen=True)
class Written:
    """The writer alone on arrays already in memory: its rate and the file it makes."""

    trajectories: int
    raw_bytes: int  # the arrays as float64 in memory
    file_bytes: int  # the file on disk (gzip level 1 with shuffle, per trajectory chunks)
    seconds: float


def _timed(path: Path, model: Model, cfg: plan.DataConfig, **kwargs) -> float:
    t0 = time.perf_counter()
    data.generate_file(path, model, cfg, overwrite=True, **kwargs)
    return time.perf_counter() - t0


def data_rates(model: Model, cfg: plan.DataConfig, *, workers: Sequence[int] = (1, 2),
               ray_chunk: int = distributed.RayConfig.chunk) -> list[Rate]:
    """The data stage timed in process (``workers`` rollout threads) and on Ray (``workers`` CPUs).

    Each Ray instance is local, started with that many CPUs and warmed up (its workers have
    imported MuJoCo and this package) before the timed run: on a cluster that start is paid once.
    """
    n = sum(plan.split_sizes(cfg).values())
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scaling.h5"
        for w in workers:
            out.append(Rate("in process (native threads)", w, n,
                            _timed(path, model, dataclasses.replace(cfg, threads=w))))
        warm = dataclasses.replace(cfg, trajectories=4 * max(workers), seconds=0.1)
        for w in workers:
            ray_cfg = distributed.RayConfig(num_cpus=w, chunk=ray_chunk)
            with distributed.connect(ray_cfg):
                _timed(path, model, warm, chunks=distributed.ray_chunks(ray_cfg))
                out.append(Rate("Ray (local instance)", w, n, _timed(path, model, cfg,
                                                                     chunks=distributed.ray_chunks(ray_cfg))))
    return out


def write_rate(model: Model, cfg: plan.DataConfig) -> Written:
    """``pipeline.data.writer.write`` (the streaming writer) timed on a whole dataset already simulated."""
    splits, p = simulate.generate(model, cfg)
    raw = sum(a.nbytes for arrays in splits.values() for a in arrays.values())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "written.h5"
        t0 = time.perf_counter()
        dataset.write(path, model, cfg, splits, p)
        seconds = time.perf_counter() - t0
        size = os.path.getsize(path)
    return Written(sum(len(a["q"]) for a in splits.values()), raw, size, seconds)


def table(model: Model, cfg: plan.DataConfig, rates: Sequence[Rate], written: Written, *, load: float) -> str:
    """The measured figures as markdown, and the projection from them (labelled as such).

    ``load``: the machine's load average when the measurement started (others' work skews it).
    """
    lines = [f"Measured: the {model.name} ({model.mj.nv} joints), {rates[0].trajectories} trajectories of "
             f"{cfg.seconds:g} s at {1 / (model.mj.opt.timestep * cfg.record_every):g} Hz, "
             f"{os.cpu_count()} cores, load average {load:.1f} when it started.", "",
             "| backend | workers (cores) | wall s | trajectories/s | trajectories/s per core |",
             "|---|---|---|---|---|"]
    for r in rates:
        lines.append(f"| {r.backend} | {r.workers} | {r.seconds:.1f} | {r.per_second:.2f} | {r.per_core:.2f} |")
    per_traj_file, per_traj_raw = written.file_bytes / written.trajectories, written.raw_bytes / written.trajectories
    write_mb_s = written.raw_bytes / MB / written.seconds
    lines += ["", "| HDF5 writer (one process) | value |", "|---|---|",
              f"| arrays written | {write_mb_s:.0f} MB/s ({written.raw_bytes / MB:.1f} MB in "
              f"{written.seconds:.2f} s) |",
              f"| to disk, compressed | {written.file_bytes / MB / written.seconds:.0f} MB/s "
              f"(ratio {written.raw_bytes / written.file_bytes:.2f}) |",
              f"| trajectories written per second | {written.trajectories / written.seconds:.0f} |",
              f"| file per 1,000 trajectories (linear from {written.trajectories}) | "
              f"{per_traj_file * 1000 / 1e9:.2f} GB ({per_traj_raw * 1000 / 1e9:.2f} GB of arrays) |"]
    # The best per-core rate on Ray: on a busy machine a second worker only competes for the same cores.
    core = max((r for r in rates if r.backend.startswith("Ray")), key=lambda r: r.per_core)
    ceiling = written.trajectories / written.seconds
    lines += ["", f"Projection (arithmetic on the figures above, not measured): at {core.per_core:.2f} trajectories/s "
                  f"per core (Ray, workers: {core.workers}), 64 cores give ~{64 * core.per_core:.0f} and 256 cores "
                  f"~{256 * core.per_core:.0f} trajectories/s; the one writer takes ~{ceiling:.0f}/s, so it "
                  f"becomes the limit near {ceiling / core.per_core:.0f} cores. 1,000 trajectories take "
                  f"~{1000 / core.per_core / 3600:.2f} core-hours and {per_traj_file * 1000 / 1e9:.2f} GB."]
    return "\n".join(lines) + "\n"


def measure(model: Model, cfg: plan.DataConfig, *, workers: Sequence[int] = (1, 2)) -> str:
    """Runs every measurement and returns ``table``'s text."""
    load = os.getloadavg()[0]
    rates = data_rates(model, cfg, workers=workers)
    return table(model, cfg, rates, write_rate(model, cfg), load=load)
