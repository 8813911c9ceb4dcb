"""Where one training step's time goes, learner by learner and objective by objective, and whether
``torch.compile`` pays for its compile time (``make profile``; docs/speed.md's profile block).

The steps are ``speed.step_functions``' (the same data, sizes and objectives ``make bench`` times), on one
thread. A profile splits a step into its forward pass, backward pass and optimiser step (each a
``torch.profiler.record_function`` range) and lists the operators with the largest self time. The compile
measurement runs each kind in fresh processes: once with an empty inductor cache (the compile a fresh clone
pays on its first run) and once with the cache that run left (what every later run with the same shapes pays).
"""

from __future__ import annotations

import datetime
import json
import os
import tempfile
import time
from collections.abc import Callable, Sequence

from pipeline.benchmarks.speed import best_seconds, process_json, step_functions, timed_rounds
from pipeline.evaluation.targets import learned_energies, step_references
from pipeline.execution.progress import Countdown
from pipeline.records.profile import (
    PROFILE_SCHEMA,
    CompilePayoff,
    ModelProfile,
    Op,
    ProfileRecord,
    RunBudget,
    StepProfile,
)

OBJECTIVES = ("one_sample", "multi_step")
PHASES = ("forward", "backward", "optimizer")
THREADS = 1  # torch threads of every step measured: the same under any load, as a run's
ROUNDS = 5  # the rounds every step of a model is timed in, interleaved


def profile_steps(n: int, m: int, kinds: Sequence[str], *, steps: int = 10, top: int = 4,
                  repeats: int = 10, rounds: int = ROUNDS) -> list[StepProfile]:
    """Every kind's step under each objective: its time in every round (``timed_rounds``, all the kinds'
    steps interleaved), its phases' shares and its ``top`` operators."""
    import torch
    from torch.profiler import ProfilerActivity, profile, record_function

    before = torch.get_num_threads()
    torch.set_num_threads(THREADS)
    out = []
    try:
        fns = {(kind, objective): step for kind in kinds for objective, step in step_functions(kind, n, m).items()}
        times = timed_rounds(fns, repeats=repeats, rounds=rounds)
        for (kind, objective), step in fns.items():
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for _ in range(steps):
                    with record_function("step"):
                        step()
            events = prof.key_averages()
            total = next(e.cpu_time_total for e in events if e.key == "step")
            phases = {e.key: e.cpu_time_total / total for e in events if e.key in PHASES}
            ops = sorted((e for e in events if e.key.startswith("aten::")), key=lambda e: -e.self_cpu_time_total)
            out.append(StepProfile(kind, objective, min(times[kind, objective]), times[kind, objective],
                                   {p: phases.get(p, 0.0) for p in PHASES},
                                   tuple(Op(e.key.removeprefix("aten::"), e.self_cpu_time_total / total,
                                            e.count / steps) for e in ops[:top])))
    finally:
        torch.set_num_threads(before)
    return out


# Run in a fresh process per side: torch.compile's caches live in the process and in TORCHINDUCTOR_CACHE_DIR.
_WORKER = """\
import json, sys
import pipeline
from pipeline.benchmarks.profile import _compile_side
print(json.dumps(_compile_side(*json.loads(sys.argv[1]))))
"""


def _compile_side(kind: str, n: int, m: int, repeats: int) -> dict[str, dict[str, float]]:
    """{"eager" | "compiled": {objective: s per step, objective + "_first": s of the first step (compiled, on the
    compiled side), objective + "_loss": the first step's loss}} for one kind, in this process."""
    import torch

    torch.set_num_threads(THREADS)
    out: dict[str, dict[str, float]] = {}
    for side in ("eager", "compiled"):
        torch._dynamo.reset()
        fns = step_functions(kind, n, m, compile_loss=side == "compiled")
        out[side] = {}
        for objective in OBJECTIVES:
            t0 = time.perf_counter()
            loss = fns[objective]()
            out[side][objective + "_first"] = time.perf_counter() - t0
            out[side][objective + "_loss"] = float(loss)
            out[side][objective] = best_seconds(fns[objective], repeats=repeats)
    return out


def compile_payoff(n: int, m: int, kinds: Sequence[str], *, repeats: int = 10) -> list[CompilePayoff]:
    """Each kind's ``CompilePayoff``: a process with an empty inductor cache, then one with the cache it left."""
    out = []
    for kind in kinds:
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
            sides = []
            for _ in ("cold", "warm"):
                sides.append(process_json(_WORKER, env, f"torch.compile of {kind}", json.dumps([kind, n, m, repeats])))
        cold, warm = sides

        def compile_time(side: dict[str, dict[str, float]]) -> float:  # what the first steps add to a run's time
            return sum(side["compiled"][o + "_first"] - side["eager"][o] for o in OBJECTIVES)

        change = max(abs(cold["compiled"][o + "_loss"] / cold["eager"][o + "_loss"] - 1) for o in OBJECTIVES)
        out.append(CompilePayoff(kind, {o: warm["eager"][o] for o in OBJECTIVES},
                                 {o: warm["compiled"][o] for o in OBJECTIVES}, compile_time(cold),
                                 compile_time(warm), change))
    return out


def _pct(share: float) -> str:
    return f"{share:.0%}"


# What each objective's step time is compared with (the speed targets of docs/speed.md), from the kinds'
# ``step_reference``: the paper's baseline's one-sample step, and the plain field learner's multi-step step,
# integrated as every field learner is.
REFERENCE = step_references()
# The speed targets: the learned energies' one-sample step within this ratio of the one-sample reference's, and
# every field learner's multi-step step within it of the multi-step reference's.
STEP_RATIO_TARGET = 2.0


def _targeted(kind: str, objective: str) -> bool:
    from pipeline import learners

    if objective == "one_sample":
        return kind in learned_energies()
    # a learner with a vector field
    return kind != REFERENCE[objective] and learners.LEARNERS[kind].objective == "derivative"


def _references(profiles: Sequence[StepProfile]) -> dict[str, StepProfile]:
    return {p.objective: p for p in profiles if p.kind == REFERENCE[p.objective]}


def _ratio(step: StepProfile, reference: StepProfile) -> str:
    """The ratio of the two steps' best times, and the range of their ratio over the rounds."""
    ratios = step.ratios(reference)
    return f"{step.seconds / reference.seconds:.2f} ({min(ratios):.2f}-{max(ratios):.2f})"


def verdict(step: StepProfile, reference: StepProfile) -> str:
    """``met`` where the step is within ``STEP_RATIO_TARGET`` of the reference's in every round, ``missed`` where it is
    beyond it in every round, and ``unsettled`` where the rounds fall on both sides."""
    ratios = step.ratios(reference)
    if max(ratios) <= STEP_RATIO_TARGET:
        return "met"
    return "missed" if min(ratios) > STEP_RATIO_TARGET else "unsettled"


def targets_line(profiles: Sequence[StepProfile]) -> str:
    """The speed targets on one model's profiles: each targeted step's ratio (of the best times, with its range
    over the rounds), and which are missed in every round or unsettled by them."""
    ref = _references(profiles)
    parts = []
    for objective in OBJECTIVES:
        judged = [(p, verdict(p, ref[objective])) for p in profiles
                  if p.objective == objective and objective in ref and _targeted(p.kind, objective)]
        if judged:
            named = [f"{word}: {', '.join(p.kind for p, v in judged if v == word)}" for word in ("missed", "unsettled")
                     if any(v == word for _, v in judged)]
            parts.append(f"{objective.replace('_', '-')} step <= {STEP_RATIO_TARGET:g}x {REFERENCE[objective]}'s: "
                         + ", ".join(f"{p.kind} {_ratio(p, ref[objective])}" for p, _ in judged)
                         + (f" ({'; '.join(named)})" if named else " (met)"))
    return "Targets: " + "; ".join(parts) + ".\n" if parts else ""


def profile_block(profile: ModelProfile) -> str:
    """One model's profiles as a markdown table: step time, its ratio to the objective's ``REFERENCE`` (with the
    ratio's range over the rounds), phases and top operators; then the speed targets on them."""
    ref = _references(profile.steps)
    rounds = len(profile.steps[0].rounds) if profile.steps else 0
    lines = [f"**{profile.model}** (n={profile.n}, m={profile.m})", "",
             f"| learner | objective | ms per step | x reference's: best ({rounds} rounds' range) | forward | "
             f"backward | optimiser | largest self times (share, calls per step) |",
             "|---|---|---|---|---|---|---|---|"]
    for p in profile.steps:
        ops = ", ".join(f"{op.name} {_pct(op.share)} ({op.calls:g})" for op in p.top)
        ratio = _ratio(p, ref[p.objective]) if p.objective in ref else "-"
        lines.append(f"| {p.kind} | {p.objective.replace('_', '-')} | {p.seconds * 1e3:.3g} | {ratio} | "
                     f"{_pct(p.phases['forward'])} | {_pct(p.phases['backward'])} | {_pct(p.phases['optimizer'])} "
                     f"| {ops} |")
    return "\n".join(lines) + "\n\n" + targets_line(profile.steps)


def run_budget() -> RunBudget:
    """A benchmark run on exact labels: the protocol's budget, and the multi-step loss as training adds it."""
    from pipeline.benchmarks.protocol import Protocol
    from pipeline.training.config import TrainConfig

    return RunBudget(Protocol().max_steps, TrainConfig().rollout_every)


def compile_block(model: str, payoffs: Sequence[CompilePayoff], run: RunBudget) -> str:
    """The compile measurement as a markdown table, with each kind's verdict on a benchmark run."""
    lines = [f"**torch.compile on the {model}** (the loss, with the field and its integrator, compiled; the "
             f"optimiser step eager; the saving is a run's at most: all {run.steps:,} steps, one in "
             f"{run.multi_step_every} with the multi-step loss over the longest windows, and one compile of each "
             f"loss)", "",
             "| learner | one-sample ms: eager / compiled | multi-step ms: eager / compiled | compile s: empty cache "
             "/ cached | saved per run s, at most | pays at best: first run / later runs | loss's relative change |",
             "|---|---|---|---|---|---|---|"]
    for c in payoffs:
        saved = run.saved(c)
        lines.append(
            f"| {c.kind} | {c.eager_s['one_sample'] * 1e3:.3g} / {c.compiled_s['one_sample'] * 1e3:.3g} | "
            f"{c.eager_s['multi_step'] * 1e3:.3g} / {c.compiled_s['multi_step'] * 1e3:.3g} | "
            f"{c.cold_s:.3g} / {c.warm_s:.3g} | {saved:.3g} | {'yes' if saved > c.cold_s else 'no'} / "
            f"{'yes' if saved > c.warm_s else 'no'} | {c.loss_change:.1e} |")
    return "\n".join(lines) + "\n"


def profile_markdown(record: ProfileRecord) -> str:
    """docs/speed.md's profile block: where and under what load it was measured, each model's table, the
    compile table."""
    parts = [f"Measured on {record.machine.describe()}, {record.threads} torch thread"
             f"{'s' if record.threads > 1 else ''}, {record.load}, {record.created_utc[:10]}.\n"]
    parts += [profile_block(m) for m in record.models]
    if record.compile_model is not None:
        parts.append(compile_block(record.compile_model, record.compiled, record.run))
    return "\n".join(parts)


def measure(models: Sequence[tuple[str, int, int]], kinds: Sequence[str], compile_model: tuple[str, int, int] | None,
            progress: Callable[[str], None] = lambda text: None) -> ProfileRecord:
    """The profile record: every (name, n, m) of ``models`` profiled for every kind, and torch.compile measured
    on ``compile_model`` (None: not measured)."""
    from pipeline.benchmarks.speed import load
    from pipeline.records.run import Machine

    started = load()
    created = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    profiles = []
    progress(f"profiling {len(models)} model{'s' if len(models) > 1 else ''}: {len(kinds)} learners, "
             f"{len(OBJECTIVES)} objectives each")
    done = Countdown(progress, "models profiled", [0.0] * len(models))
    for i, (name, n, m) in enumerate(models):
        profiles.append(ModelProfile(name, n, m, tuple(profile_steps(n, m, kinds))))
        done(i)
    compiled: list[CompilePayoff] = []
    if compile_model is not None:
        name, n, m = compile_model
        progress(f"torch.compile on {name}: {len(kinds)} learners, each with an empty inductor cache and with the "
                 f"cache it left")
        done = Countdown(progress, f"torch.compile on {name}: learners measured", [0.0] * len(kinds))
        for i, kind in enumerate(kinds):
            compiled += compile_payoff(n, m, (kind,))
            done(i)
    return ProfileRecord(schema_version=PROFILE_SCHEMA, created_utc=created, machine=Machine.here(), load=started,
                         threads=THREADS, models=tuple(profiles), compile_model=None if compile_model is None else
                         compile_model[0], compiled=tuple(compiled), run=run_budget())
