"""Stages of the benchmarks: ``bench`` (speed ratios), ``profile`` (where a training step goes),
``benchmark`` (every learner under one protocol, several seeds) and ``scaling`` (the data stage in process
and on Ray)."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
from pathlib import Path

from pipeline.benchmarks.protocol import Protocol
from pipeline.cli.common import (
    LADDER_ABLATION_BLOCK,
    LADDER_BLOCK,
    LADDER_CONCLUSION_BLOCK,
    LADDER_OOD_BLOCK,
    LADDER_TARGETS_BLOCK,
    PROFILE_BLOCK,
    SCALING_BLOCK,
    SWEEP_BLOCK,
    UsageError,
    add_backend,
    add_fields,
    floats,
    given,
    ray_config,
)
from pipeline.evaluation.targets import only
from pipeline.sim.models import Model, load, model_names


def _overrides(items: list[str]) -> tuple[tuple[str, tuple[tuple[str, object], ...]], ...]:
    """``--set LEARNER:FIELD=VALUE`` items as ``Protocol.overrides``."""
    out: dict[str, dict[str, object]] = {}
    for item in items:
        kind, _, assignment = item.partition(":")
        key, _, value = assignment.partition("=")
        if not (kind and key and value):
            raise UsageError(f"--set takes LEARNER:FIELD=VALUE, got {item!r}")
        try:
            parsed = json.loads(value)  # numbers and booleans; anything else is a string
        except json.JSONDecodeError:
            parsed = value
        out.setdefault(kind, {})[key.replace("-", "_")] = parsed
    return tuple((k, tuple(v.items())) for k, v in out.items())


def _protocol(args: argparse.Namespace) -> Protocol:
    fields = given(args, Protocol)
    if args.max_trajectories:
        fields.update(evaluate_kwargs=(("max_trajectories", args.max_trajectories),))
    if args.set:
        fields.update(overrides=_overrides(args.set))
    return Protocol(**fields)


@contextlib.contextmanager
def _mapper(args: argparse.Namespace):
    """The keyword arguments that run a benchmark's batches on Ray (one session for every dataset), or none."""
    ray_cfg = ray_config(args)
    if ray_cfg is None:
        yield {}
        return
    from pipeline.execution import distributed

    with distributed.connect(ray_cfg):
        yield {"mapper": distributed.ray_map(ray_cfg)}


def _benchmark(args: argparse.Namespace) -> int:
    from pipeline.benchmarks import benchmark

    protocol = _protocol(args)
    with _mapper(args) as kwargs:
        for data in args.data:
            out = args.out / data.stem
            results = benchmark.run_dataset(data, out, protocol, progress=lambda text: print(text, flush=True),
                                            **kwargs)
            print(f"wrote {out / 'results.json'} ({results.seconds:.0f} s)", flush=True)
    return 0


def _add_protocol(p: argparse.ArgumentParser, *, prior: Path | None = None) -> None:
    add_fields(p, Protocol, group="protocol (the same for every learner; recorded in results.json)")
    if prior is not None:  # the ladder's prior is the nominal MJCF of its datasets
        p.set_defaults(prior=str(prior))
    p.add_argument("--max-trajectories", type=int, help="evaluate at most this many trajectories per split")
    p.add_argument("--set", action="append", help="LEARNER:FIELD=VALUE, e.g. hnn:integrator=midpoint")
    add_backend(p, "a pool of processes on this machine")


def _sweep(args: argparse.Namespace) -> int:
    from pipeline.benchmarks import sweep
    from pipeline.records.sweep import load_sweep

    if args.records:
        if args.data:
            raise UsageError("--records rewrites the README's block from finished sweeps: give no --data with it")
        SWEEP_BLOCK.emit(sweep.sweep_block([load_sweep(p) for p in args.records]), args.readme)
        return 0
    if not args.data:
        raise UsageError("give --data (a sweep to run) or --records (finished sweeps to summarise)")
    protocol = _protocol(args)
    if protocol.train_trajectories:
        raise UsageError("the sweep sets --train-trajectories itself, at each of --fractions")
    with _mapper(args) as kwargs:
        for data in args.data:
            out = args.out / data.stem
            record = sweep.run_sweep(data, out, args.full / data.stem, protocol, args.fractions,
                                     judged_on=args.sweep_targets, progress=lambda text: print(text, flush=True),
                                     **kwargs)
            print(f"wrote {out / 'results.json'} and {out / 'sweep.png'} ({record.seconds:.0f} s)", flush=True)
            print(sweep.summary_line(record), flush=True)
    return 0


def _fractions(text: str) -> tuple[float, ...]:
    """Comma-separated fractions, each a number or a ratio (1/16)."""
    from fractions import Fraction

    try:
        return tuple(float(Fraction(x.strip())) for x in text.split(",") if x.strip())
    except (ValueError, ZeroDivisionError):
        raise argparse.ArgumentTypeError(f"expected comma-separated fractions such as 1/16,1/4,1, "
                                         f"got {text!r}") from None


def add_sweep(sub: argparse._SubParsersAction) -> None:
    from pipeline.benchmarks.sweep import FRACTIONS, SWEEP_TARGET_NAMES

    p = sub.add_parser("sweep", help="the benchmark at several training-set sizes: how much data structure saves")
    p.add_argument("--data", type=Path, action="append", help="a dataset (repeat for several)")
    p.add_argument("--out", type=Path, default=Path("benchmark/sweep"), help="folder for <dataset>/ (one folder per "
                                                                             "size, results.json, sweep.png)")
    p.add_argument("--full", type=Path, default=Path("benchmark"), help="the benchmark's folder: its <dataset>/ is "
                                                                        "the sweep's whole-split size")
    p.add_argument("--fractions", type=_fractions, default=FRACTIONS, help="of the train split's trajectories, "
                                                                       "comma-separated (default 1/16, 1/4, 1)")
    p.add_argument("--sweep-targets", type=lambda t: tuple(x for x in t.split(",") if x), default=(),
                   help="the sweep targets this dataset is judged on, recorded, comma-separated, among "
                        + ", ".join(SWEEP_TARGET_NAMES) + " (default: none)")
    p.add_argument("--records", type=Path, nargs="+", help="finished sweeps' results.json: rewrite the block of "
                                                           "--readme from them instead of running")
    p.add_argument("--readme", type=Path, help="with --records: the file whose sweep block is rewritten")
    _add_protocol(p)
    p.set_defaults(run=_sweep)


def _ladder(args: argparse.Namespace) -> int:
    from pipeline.benchmarks import ladder
    from pipeline.records.ladder import load_ladder

    if args.record is not None:
        if args.nominal or args.plant or args.data:
            raise UsageError("--record rewrites the blocks from a finished ladder: give no --nominal, --plant or "
                             "--data")
        record = load_ladder(args.record)
        LADDER_BLOCK.emit(ladder.ladder_block(record, "test"), args.readme)
        for block, text in ((LADDER_OOD_BLOCK, ladder.ladder_block(record, "test_ood")),
                            (LADDER_TARGETS_BLOCK, ladder.targets_block(record)),
                            (LADDER_ABLATION_BLOCK, ladder.ablation_block(record)),
                            (LADDER_CONCLUSION_BLOCK, ladder.conclusion_block(record))):
            if args.readme is None:
                print(text, end="", flush=True)
            elif block.begin in args.readme.read_text():  # the README holds the table; docs/ladder.md every block
                block.write(args.readme, text)
        return 0
    if args.data is not None and (args.nominal or args.plant or args.full):
        raise UsageError("--data runs the ladder on one dataset of observations: give no --nominal, --plant or --full")
    if args.data is None and not (args.nominal and args.plant):
        raise UsageError("give --nominal and --plant, or --data (a ladder to run), or --record (a finished one to "
                         "summarise)")
    protocol = _protocol(args)
    if args.learners is None:  # every rung, the white-box one included
        protocol = dataclasses.replace(protocol, learners=ladder.LADDER_KINDS)
    say = lambda text: print(text, flush=True)  # noqa: E731
    with _mapper(args) as kwargs:
        if args.data is not None:
            record = ladder.run_data_ladder(args.data, args.prior, args.out, protocol, progress=say, **kwargs)
        else:
            record = ladder.run_ladder(args.nominal, args.plant, args.prior, args.out, protocol, full=args.full,
                                       progress=say, **kwargs)
    print(f"wrote {args.out / ladder.LADDER_JSON} ({record.seconds.total:.0f} s)", flush=True)
    print(ladder.ladder_block(record), end="", flush=True)
    print(ladder.targets_block(record), end="", flush=True)
    return 0


def add_ladder(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ladder", help="the knowledge ladder: every learner by what it is given, on exact labels, "
                                      "noisy q on the nominal model and noisy q on the plant")
    p.add_argument("--nominal", type=Path, help="the nominal model's dataset, with observations (data/finger.h5)")
    p.add_argument("--plant", type=Path, help="the plant's dataset, with observations (data/finger_plant.h5)")
    p.add_argument("--data", type=Path, help="instead of --nominal and --plant: one dataset of observations, such as "
                                             "your own logs imported (tendon-finger import), with --prior your MJCF")
    p.add_argument("--out", type=Path, default=Path("benchmark/ladder"), help="folder for one folder per condition "
                                                                           "and ladder.json")
    p.add_argument("--full", type=Path, help="the benchmark's folder: its <dataset>/ holds the exact-label runs of "
                                             "the learners that take no prior (default: trained in --out)")
    p.add_argument("--record", type=Path, help="a finished ladder.json: rewrite the blocks of --readme from it")
    p.add_argument("--readme", type=Path, help="with --record: the file whose ladder blocks are rewritten")
    _add_protocol(p, prior=Path("models/finger.xml"))  # the fit's own budget: --set sysid:max_iters=15, ...
    p.set_defaults(run=_ladder)


def add_benchmark(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("benchmark", help="every learner tuned on val, trained from several seeds, evaluated")
    p.add_argument("--data", required=True, type=Path, action="append", help="a dataset (repeat for several)")
    p.add_argument("--out", required=True, type=Path, help="folder for <dataset>/ (search, seed<k>, results.json)")
    _add_protocol(p)
    p.set_defaults(run=_benchmark)


# Trajectories per data-throughput measurement, for the shipped models: enough that the timed part
# dwarfs the start-up, few enough for make bench to stay short. Another model takes the default.
BENCH_TRAJECTORIES = {"joint": 200, "finger": 60, "hand": 20}


def _sizes(model: Model) -> tuple[int, int]:
    """A model's learners' sizes: its independent coordinates and its controls."""
    from pipeline.sim import constraints

    return len(constraints.reduction(model.mj).independent), model.mj.nu


def _bench(args: argparse.Namespace) -> int:
    from pipeline.benchmarks import speed as bench
    from pipeline.records.run import Machine
    from pipeline.sim import plan

    for spec in args.model or model_names():
        model = load(spec)
        n = args.trajectories or BENCH_TRAJECTORIES.get(model.name, 40)
        # DataConfig's --rollout-threads only: --trajectories is bench's own
        threads = {k: v for k, v in given(args, plan.DataConfig).items() if k == "threads"}
        cfg = plan.DataConfig(trajectories=n, **threads)
        print(bench.data_throughput(model, cfg).line() + f" | {bench.load()}", flush=True)
    for spec in args.model or model_names():
        model = load(spec)
        n, m = _sizes(model)
        steps = bench.training_step_ratios(n, m)
        for objective, what in (("one_sample", "one-sample objective, batch 512"),
                                ("multi_step", "multi-step loss, 128 windows of 8 records")):
            print(f"training step {model.name:>7} (n={n}, m={m}, {what}), time / nn's: "
                  + ", ".join(f"{k} {v[objective]:.2f}" for k, v in steps.items()) + f" | {bench.load()}", flush=True)
        rollouts = bench.rollout_throughput_ratios(model)
        print(f"learned rollout {model.name:>5} (64 trajectories, 2 s), throughput / mujoco.rollout's: "
              + ", ".join(f"{k} {v:.2f}" for k, v in rollouts.items()) + f" | {bench.load()}", flush=True)
    finger = load("finger")
    step = bench.residual_step_seconds(finger)
    print(f"residual training step on the finger (8 windows of 50 records): {step['total']:.3g} s, "
          f"{step['total'] / step['reference']:.0f}x {only('paper_baseline')}'s multi-step step on the same windows; "
          f"of it MuJoCo's finite "
          f"differences {step['jacobians'] / step['total']:.0%}, the forward records "
          f"{step['forward'] / step['total']:.0%} | {bench.load()}", flush=True)
    hand = load("hand")
    cost = bench.code_path_cost(*_sizes(hand))
    here = Machine.here()
    for side, what in (("pinned", f"pinned code paths (pipeline.codepaths; MKL's branch here: {here.mkl_branch})"),
                       ("any_cpu", "MKL_CBWR=COMPATIBLE (one MKL branch on every x86 CPU)")):
        print(f"{what} on the hand, step time / each library's own choice: "
              + ", ".join(f"{k} {v['one_sample']:.2f} (one-sample), {v['multi_step']:.2f} (multi-step)"
                          for k, v in cost[side].items()) + f" | {here.describe()} | {bench.load()}", flush=True)
    return 0


def add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="print speed ratios measured in one run")
    p.add_argument("model", nargs="*", help="model names or MJCF paths (default: every shipped model)")
    p.add_argument("--trajectories", type=int, help="trajectories per data-generation benchmark")
    from pipeline.sim import plan

    add_fields(p, plan.DataConfig, only=("threads",))  # both sides' MuJoCo threads
    p.set_defaults(run=_bench)


def _profile(args: argparse.Namespace) -> int:
    from pipeline import learners
    from pipeline.benchmarks import profile
    from pipeline.records.profile import load_profile

    if args.record is not None:
        if args.model or args.learners or args.compile is not None or args.out is not None:
            raise UsageError("--record rewrites --readme from a finished profile.json: it measures nothing")
        PROFILE_BLOCK.emit(profile.profile_markdown(load_profile(args.record)), args.readme)
        return 0
    kinds = tuple(args.learners.split(",")) if args.learners else tuple(learners.LEARNERS)
    unknown = [k for k in kinds if k not in learners.LEARNERS]
    if unknown:
        raise UsageError(f"--learners: unknown {', '.join(unknown)}; expected some of {', '.join(learners.LEARNERS)}")
    references = set(profile.REFERENCE.values())
    if references - set(kinds):
        raise UsageError(f"--learners must include {' and '.join(sorted(references))}: every step time is given "
                         f"over theirs")

    def dims(spec: str) -> tuple[str, int, int]:
        model = load(spec)
        return (model.name, *_sizes(model))

    record = profile.measure([dims(s) for s in args.model or model_names()], kinds,
                             dims(args.compile or "finger") if args.compile != "" else None,
                             progress=lambda text: print(text, flush=True))
    if args.out is not None:
        record.write(args.out)
        print(f"wrote {args.out}", flush=True)
    PROFILE_BLOCK.emit(profile.profile_markdown(record), args.readme)
    return 0


def add_profile(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("profile", help="where each learner's training step goes, per objective, and whether "
                                       "torch.compile pays for its compile time")
    p.add_argument("model", nargs="*", help="model names or MJCF paths to profile (default: every shipped model)")
    p.add_argument("--learners", help="comma-separated learner kinds (default: every torch learner)")
    p.add_argument("--compile", metavar="MODEL",
                   help="the model torch.compile is measured on ('' for none; default finger)")
    p.add_argument("--out", type=Path, help="write the record here (docs/speed/profile.json)")
    p.add_argument("--record", type=Path, help="a finished profile.json: rewrite --readme's block from it")
    p.add_argument("--readme", type=Path, help="rewrite the block between the profile markers in this file "
                                               "(default: print it)")
    p.set_defaults(run=_profile)


def _scaling(args: argparse.Namespace) -> int:
    from pipeline.benchmarks import scaling
    from pipeline.sim import plan

    cfg = plan.DataConfig(trajectories=args.trajectories, seconds=args.seconds)
    text = scaling.measure(load(args.model), cfg, workers=tuple(int(w) for w in args.workers))
    print(text, end="", flush=True)
    if args.readme is not None:
        SCALING_BLOCK.write(args.readme, text)
    return 0


def add_scaling(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scaling", help="the data stage's throughput per core in process and on Ray, the HDF5 write "
                                       "rate, the size per 1,000 trajectories")
    p.add_argument("--model", default="hand", help="(default hand)")
    p.add_argument("--trajectories", type=int, default=20, help="in-distribution trajectories (test_ood adds 15 %%)")
    p.add_argument("--seconds", type=float, default=10.0, help="(default 10)")
    p.add_argument("--workers", type=floats, default=(1, 2), help="core counts to measure, e.g. 1,2 (default 1,2)")
    p.add_argument("--readme", type=Path, help="also rewrite the block between the scaling markers in this file")
    p.set_defaults(run=_scaling)
