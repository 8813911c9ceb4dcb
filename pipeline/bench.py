"""Benchmarks that print ratios measured in one run (``make bench``). Speed is never a test."""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from pipeline import dataset, simulate
from pipeline.models import Model


@dataclasses.dataclass(frozen=True)
class Throughput:
    model: str
    steps: int
    threads: int
    bare_s: float
    pipeline_s: float

    @property
    def ratio(self) -> float:
        """End-to-end steps/s over bare rollout steps/s (1 = no overhead)."""
        return self.bare_s / self.pipeline_s

    def line(self) -> str:
        bare, full = self.steps / self.bare_s, self.steps / self.pipeline_s
        return (f"data generation {self.model:>7}: {self.steps:>9,} steps, {self.threads} threads | "
                f"bare rollout {bare:>10,.0f} steps/s | end to end {full:>10,.0f} steps/s | ratio {self.ratio:.2f}")


def data_throughput(model: Model, cfg: simulate.DataConfig, *, repeats: int = 2) -> Throughput:
    """End-to-end data generation (plan, rollout, physics, HDF5) against bare ``mujoco.rollout``.

    Both run the same initial states, controls, steps and threads; the best of ``repeats`` each.
    """
    mj = model.mj
    threads = cfg.threads or os.cpu_count() or 1
    plan = simulate.plan(model, cfg)
    state0 = np.concatenate([simulate.initial_states(mj, plan.qpos0[s], plan.qvel0[s]) for s in simulate.SPLITS])
    ctrl = np.concatenate([simulate.full_rate_controls(plan.ctrl[s], cfg.record_every) for s in simulate.SPLITS])
    steps = ctrl.shape[0] * ctrl.shape[1]
    datas = [mujoco.MjData(mj) for _ in range(threads)]
    bare, full = [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.h5"
        for _ in range(repeats):
            t0 = time.perf_counter()
            mj_rollout.rollout(mj, datas, state0, ctrl, persistent_pool=False)
            bare.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            dataset.generate_file(out, model, cfg, overwrite=True)
            full.append(time.perf_counter() - t0)
    return Throughput(model.name, steps, threads, min(bare), min(full))
