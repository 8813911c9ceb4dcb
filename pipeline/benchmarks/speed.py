"""Benchmarks that print ratios measured in one run (``make bench``). Speed is never a test."""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from pipeline.data import generate as data
from pipeline.sim import plan, simulate
from pipeline.sim.models import Model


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


def data_throughput(model: Model, cfg: plan.DataConfig, *, repeats: int = 2) -> Throughput:
    """End-to-end data generation (plan, rollout, physics, HDF5) against bare ``mujoco.rollout``.

    Both run the same initial states, controls, steps and threads; the best of ``repeats`` each.
    """
    mj = model.mj
    threads = cfg.threads or os.cpu_count() or 1
    p = plan.plan(model, cfg)
    state0 = np.concatenate([simulate.initial_states(mj, p.qpos0[s], p.qvel0[s]) for s in plan.SPLITS])
    ctrl = np.concatenate([p.ctrl[s] for s in plan.SPLITS])
    steps = ctrl.shape[0] * (ctrl.shape[1] - 1) * cfg.record_every
    datas = [mujoco.MjData(mj) for _ in range(threads)]
    bare, full = [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.h5"
        for _ in range(repeats):
            t0 = time.perf_counter()
            simulate.rollout_records(mj, state0, ctrl, cfg.record_every, datas=datas)
            bare.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            data.generate_file(out, model, cfg, overwrite=True)
            full.append(time.perf_counter() - t0)
    return Throughput(model.name, steps, threads, min(bare), min(full))


def training_step_ratios(n: int, m: int, *, batch: int = 512, repeats: int = 20) -> dict[str, float]:
    """Seconds per optimiser step of each learner's one-sample objective, over nn's, on one batch.

    The same random batch and hidden sizes for all kinds, each on its own objective
    (``Learner.objective``), as in ``pipeline.training.train``.
    """
    import torch

    from pipeline import learners

    torch.manual_seed(0)
    x, u, target = torch.randn(batch, 2 * n), torch.randn(batch, m), torch.randn(batch, 2 * n)
    seconds = {}
    for kind in learners.LEARNERS:
        model = learners.build(kind, learners.LearnerConfig(n=n, m=m))
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)

        def step(model: learners.Learner = model, opt: torch.optim.Optimizer = opt) -> None:
            if model.objective == "next_state":
                loss = learners.next_state_loss(model, x, u, target, 0.01)
            else:
                loss = learners.derivative_loss(model, x, u, target)
            opt.zero_grad()
            loss.backward()
            opt.step()

        step()  # warm up
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(repeats):
                step()
            best = min(best, (time.perf_counter() - t0) / repeats)
        seconds[kind] = best
    return {kind: s / seconds["nn"] for kind, s in seconds.items()}


def rollout_throughput_ratios(model: Model, *, trajectories: int = 64, records: int = 200,
                              record_every: int = 10) -> dict[str, float]:
    """Batched learned-rollout throughput (simulated seconds per wall second) over mujoco.rollout's.

    Both roll ``trajectories`` trajectories for ``records`` record intervals from the same
    initial states with the same piecewise-constant controls; MuJoCo takes ``record_every`` steps
    per interval on all cores, each learner one RK4 step per interval (untrained weights: speed
    does not depend on them).
    """
    import torch

    from pipeline import learners
    from pipeline.sim import constraints

    mj = model.mj
    cfg = plan.DataConfig(trajectories=trajectories, seconds=records * mj.opt.timestep * record_every,
                          record_every=record_every, split_fractions=(1.0, 0.0, 0.0), ood_fraction=0.0)
    p = plan.plan(model, cfg)
    state0 = simulate.initial_states(mj, p.qpos0["train"], p.qvel0["train"])
    datas = [mujoco.MjData(mj) for _ in range(os.cpu_count() or 1)]
    t0 = time.perf_counter()
    simulate.rollout_records(mj, state0, p.ctrl["train"], record_every, datas=datas)
    bare = time.perf_counter() - t0
    n = len(constraints.reduction(mj).independent)
    x0 = torch.randn(trajectories, 2 * n) * 0.1
    u = torch.as_tensor(p.ctrl["train"][:, :-1], dtype=torch.float32)
    out = {}
    for kind in learners.LEARNERS:
        learner = learners.build(kind, learners.LearnerConfig(n=n, m=mj.nu))
        t0 = time.perf_counter()
        with torch.inference_mode():  # as the evaluation rolls out
            learners.rollout(learner, x0, u, record_every * mj.opt.timestep)
        out[kind] = bare / (time.perf_counter() - t0)
    return out
