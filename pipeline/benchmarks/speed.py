"""Benchmarks that print ratios measured in one run (``make bench``). Speed is never a test."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import mujoco
import numpy as np

from pipeline.data import generate as data
from pipeline.evaluation.targets import learned_energies, only
from pipeline.sim import plan, simulate
from pipeline.sim.models import Model

if TYPE_CHECKING:
    import torch

Key = TypeVar("Key")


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


def load() -> str:
    """The machine's load as every figure of ``make bench`` states it: a ratio measured on shared cores is
    not a measurement."""
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def step_functions(kind: str, n: int, m: int, *, batch: int = 512, windows: int = 128, records: int = 8,
                   compile_loss: bool = False) -> dict[str, Callable[[], torch.Tensor]]:
    """One optimiser step of a fresh ``kind`` learner per objective, {"one_sample" | "multi_step": step}, each
    returning its loss: ``one_sample`` the kind's own one-sample objective (``Learner.objective``) on one batch
    of ``batch``; ``multi_step`` the multi-step loss over ``records`` records of ``windows`` windows, as
    ``pipeline.training.train`` adds it (nn steps its learned map, the others integrate their field). The same
    random data (seed 0) and hidden sizes for every kind. ``compile_loss``: each loss (the field, the integrator
    and the loss) through ``torch.compile``, its optimiser step eager."""
    import torch
    from torch.profiler import record_function

    from pipeline import learners

    torch.manual_seed(0)
    x, u, target = torch.randn(batch, 2 * n), torch.randn(batch, m), torch.randn(batch, 2 * n)
    xs, us = 0.1 * torch.randn(windows, records + 1, 2 * n), torch.randn(windows, records, m)
    model = learners.build(kind, learners.LearnerConfig(n=n, m=m))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def one_sample() -> torch.Tensor:
        if model.objective == "next_state":
            return learners.next_state_loss(model, x, u, target, 0.01)
        return learners.derivative_loss(model, x, u, target)

    def multi_step() -> torch.Tensor:
        return learners.rollout_loss(model, xs, us, 0.01)

    def stepper(loss_fn: Callable[[], torch.Tensor]) -> Callable[[], torch.Tensor]:
        loss_fn = torch.compile(loss_fn) if compile_loss else loss_fn

        def step() -> torch.Tensor:  # the ranges a profile splits the step by (pipeline/benchmarks/profile.py)
            with record_function("forward"):
                loss = loss_fn()
            opt.zero_grad()
            with record_function("backward"):
                loss.backward()
            with record_function("optimizer"):
                opt.step()
            return loss.detach()
        return step

    return {"one_sample": stepper(one_sample), "multi_step": stepper(multi_step)}


def timed_rounds(steps: Mapping[Key, Callable[[], object]], *, repeats: int = 10,
                 rounds: int = 3) -> dict[Key, tuple[float, ...]]:
    """Seconds per call of each step in each of ``rounds`` rounds of ``repeats`` calls, after one call of
    warm-up. Each round times every step once, in turn: a load that comes and goes during the measurement
    falls on every step of a round alike, so the ratio of two steps within a round is what the load leaves
    of it, and the rounds' spread of that ratio is how far one measurement can be trusted."""
    for step in steps.values():
        step()
    out: dict[Key, list[float]] = {key: [] for key in steps}
    for _ in range(rounds):
        for key, step in steps.items():
            t0 = time.perf_counter()
            for _ in range(repeats):
                step()
            out[key].append((time.perf_counter() - t0) / repeats)
    return {key: tuple(seconds) for key, seconds in out.items()}


def best_seconds(step: Callable[[], object], *, repeats: int = 10, rounds: int = 3) -> float:
    """Seconds per call of ``step`` after one call of warm-up: the best of ``rounds`` rounds of ``repeats``."""
    return min(timed_rounds({"step": step}, repeats=repeats, rounds=rounds)["step"])


def training_step_seconds(n: int, m: int, *, kinds: tuple[str, ...] | None = None, batch: int = 512,
                          windows: int = 128, records: int = 8, repeats: int = 10) -> dict[str, dict[str, float]]:
    """Seconds per optimiser step of each learner, {kind: {"one_sample": s, "multi_step": s}}, one thread: the
    steps of ``step_functions``, the best of 3 rounds of ``repeats`` steps."""
    from pipeline import learners

    return {kind: {name: best_seconds(step, repeats=repeats)
                   for name, step in step_functions(kind, n, m, batch=batch, windows=windows,
                                                    records=records).items()}
            for kind in kinds or tuple(learners.LEARNERS)}


def training_step_ratios(n: int, m: int, *, reference: str | None = None, **kwargs) -> dict[str, dict[str, float]]:
    """``training_step_seconds`` over the ``reference`` learner's (by default the paper's baseline), objective by
    objective."""
    reference = reference or only("paper_baseline")
    seconds = training_step_seconds(n, m, **kwargs)
    return {kind: {k: v / seconds[reference][k] for k, v in s.items()} for kind, s in seconds.items()}


def process_json(script: str, env: Mapping[str, str], what: str, *args: str) -> Any:
    """What a fresh Python process running ``script`` (with ``args``) prints as JSON on its last line; a process
    that fails is a one-line RuntimeError naming ``what`` and the last line of its stderr."""
    done = subprocess.run([sys.executable, "-c", script, *args], env=dict(env), capture_output=True, text=True)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"{what} failed: {last}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _code_path_kinds() -> tuple[str, ...]:
    """The paper's baseline and the last structured learner that identifies no parameters (a learned energy): a
    plain step and a Hamiltonian one."""
    return (only("paper_baseline"), learned_energies()[-1])


def code_path_cost(n: int, m: int, kinds: tuple[str, ...] | None = None) -> dict[str, dict[str, dict[str, float]]]:
    """Step time under the pinned code paths (``pipeline.codepaths``), and under MKL's one branch for every x86
    CPU (``MKL_ANY_CPU``), over each library's own choice for this CPU: {"pinned" | "any_cpu": {kind: {objective:
    ratio}}}, by default of the paper's baseline and the last learned energy. Each side in a fresh process, since the
    paths are fixed at torch's first use."""
    kinds = kinds or _code_path_kinds()
    from pipeline.codepaths import CODE_PATHS, MKL_ANY_CPU

    script = ("import json, sys, torch; torch.set_num_threads(1); import pipeline; "
              "from pipeline.benchmarks.speed import training_step_seconds; "
              f"print(json.dumps(training_step_seconds({n}, {m}, kinds={tuple(kinds)!r})))")
    free = {k: v for k, v in os.environ.items() if k not in CODE_PATHS}
    # Each library's own choice, stated explicitly (pipeline would pin an unset one): MKL's by CPU, and
    # ATen's as torch picks it for this CPU in a process that has not imported pipeline.
    own_aten = subprocess.run([sys.executable, "-c", "import torch; print(torch.backends.cpu.get_cpu_capability())"],
                              env=free, check=True, capture_output=True, text=True).stdout.strip().lower()
    runs = {}
    for side, env in (("pinned", {**free, **CODE_PATHS}), ("any_cpu", {**free, **CODE_PATHS, "MKL_CBWR": MKL_ANY_CPU}),
                      ("own", {**free, "MKL_CBWR": "AUTO", "ATEN_CPU_CAPABILITY": own_aten})):
        runs[side] = process_json(script, env, "the step timing")
    return {side: {k: {o: runs[side][k][o] / runs["own"][k][o] for o in runs["own"][k]} for k in kinds}
            for side in ("pinned", "any_cpu")}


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


def residual_step_seconds(model: Model, *, windows: int = 8, records: int = 50, record_every: int = 10,
                          repeats: int = 3) -> dict[str, float]:
    """Seconds of one residual training step (``training.residual``) on a model, split by where the time goes:
    ``forward`` (MuJoCo's records stepped one trajectory at a time, the MLP and the tendons at each record),
    ``jacobians`` (the finite differences' rollouts of the backward pass), ``total``; and ``reference`` (the
    multi-step loss of the same windows and records through the paper's baseline, one thread). The best of
    ``repeats``."""
    import torch

    from pipeline.sim import constraints, stepping
    from pipeline.training.residual import Correction, rollout

    mj = model.mj
    rng = np.random.default_rng(0)
    red = constraints.reduction(mj)
    qpos, qvel = constraints.project(mj, red, rng.uniform(-0.1, 0.3, (windows, mj.nq)),
                                     rng.normal(0, 0.5, (windows, mj.nv)))
    lo, hi = mj.actuator_ctrlrange[:, 0], mj.actuator_ctrlrange[:, 1]
    ctrl = lo + (hi - lo) * rng.uniform(0, 0.3, (windows, records + 1, mj.nu))
    records_ = stepping.MjRecords(mj, record_every)
    correction = Correction(mj.nq, mj.nv, mj.ntendon, mj.nu, (64, 64), "tanh")
    x0 = torch.as_tensor(np.concatenate([qpos, qvel], -1))
    jacobians = records_.jacobians
    spent = {"jacobians": 0.0}

    def timed(*args):
        t0 = time.perf_counter()
        try:
            return jacobians(*args)
        finally:
            spent["jacobians"] += time.perf_counter() - t0

    records_.jacobians = timed
    best = {"forward": float("inf"), "jacobians": float("inf"), "total": float("inf")}
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for _ in range(repeats):
            spent["jacobians"] = 0.0
            t0 = time.perf_counter()
            loss = rollout(records_, correction, x0, ctrl, records)[:, 1:, : mj.nq].square().mean()
            t1 = time.perf_counter()
            loss.backward()
            total = time.perf_counter() - t0
            best = {"forward": min(best["forward"], t1 - t0), "jacobians": min(best["jacobians"], spent["jacobians"]),
                    "total": min(best["total"], total)}
    finally:
        torch.set_num_threads(before)
        records_.close()
    n = len(red.independent)
    reference = only("paper_baseline")
    plain = training_step_seconds(n, mj.nu, kinds=(reference,), windows=windows, records=records, repeats=repeats)
    return {**best, "reference": plain[reference]["multi_step"]}
