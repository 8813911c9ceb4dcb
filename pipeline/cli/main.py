"""Thin CLI over the stages. Only this module touches argv; errors become one-line messages."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from pipeline.evaluation.report import replace_block
from pipeline.sim.models import load, model_names
from pipeline.sim.tables import parameter_tables

README_BEGIN, README_END = "<!-- models:begin (python -m pipeline models --readme README.md) -->", "<!-- models:end -->"
RESULTS_BEGIN = "<!-- results:begin (python -m pipeline results --readme README.md RUNS...) -->"
RESULTS_END = "<!-- results:end -->"
BENCHMARK_BEGIN = "<!-- benchmark:begin (python -m pipeline results --readme README.md BENCHMARK...) -->"
BENCHMARK_END = "<!-- benchmark:end -->"
SCALING_BEGIN = "<!-- scaling:begin (python -m pipeline scaling --readme README.md) -->"
SCALING_END = "<!-- scaling:end -->"


def _models(args: argparse.Namespace) -> int:
    specs = args.model or model_names()
    tables = "\n".join(parameter_tables(load(spec)) for spec in specs)
    if args.readme is None:
        print(tables, end="")
    else:
        replace_block(args.readme, README_BEGIN, README_END, tables)
    return 0


def _add_models(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("models", help="print the parameter tables read from the compiled MJCF")
    p.add_argument("model", nargs="*", help="model names or MJCF paths (default: all of models/)")
    p.add_argument("--readme", type=Path, help="rewrite the tables between the markers in this file")
    p.set_defaults(run=_models)


def _pairs(text: str) -> tuple[tuple[str, float], ...]:
    try:
        return tuple((k.strip(), float(w)) for k, w in (item.split("=") for item in text.split(",")))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected kind=weight,kind=weight,..., got {text!r}") from None


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _ray_config(args: argparse.Namespace):
    """The Ray backend's config from --backend/--address/--max-in-flight (None: the local backend)."""
    if args.backend != "ray":
        if args.address is not None:
            raise ValueError("--address is the Ray cluster's: it needs --backend ray")
        return None
    from pipeline.benchmarks import distributed

    return distributed.RayConfig(address=args.address, max_in_flight=getattr(args, "max_in_flight", None) or 0)


def _add_backend(p: argparse.ArgumentParser, local: str) -> None:
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help=f"local: {local} (default); ray: Ray tasks, on a local Ray instance or the cluster at "
                        f"--address (pip install -e '.[ray]')")
    p.add_argument("--address", help="the Ray cluster: auto, HOST:PORT or ray://HOST:PORT (default: start a local "
                                     "instance)")


def _data(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pipeline.data import dataset
    from pipeline.data import generate as data
    from pipeline.sim import plan, simulate

    overrides = {k: v for k, v in {
        "trajectories": args.trajectories, "seconds": args.seconds, "seed": args.seed,
        "record_every": args.record_every, "mix": args.mix, "split_fractions": args.split,
        "ood_fraction": args.ood_fraction, "threads": args.threads,
    }.items() if v is not None}
    model, cfg = data.prepare(load(args.model), conservative_protocol=args.conservative, **overrides)
    ray_cfg = _ray_config(args)
    chunks = simulate.generate_chunks
    if ray_cfg is not None:
        from pipeline.benchmarks import distributed

        chunks = distributed.ray_chunks(ray_cfg)
    total = sum(plan.split_sizes(cfg).values())
    with contextlib.ExitStack() as stack:
        if ray_cfg is not None:
            dataset.check_output(args.out, overwrite=args.overwrite)  # a bad path: before Ray starts
            stack.enter_context(distributed.connect(ray_cfg))  # before the file: no temporary while Ray starts
        bar = stack.enter_context(tqdm(total=total, desc=f"{model.name} rollouts", unit="traj", disable=args.quiet,
                                       leave=False))
        out = data.generate_file(args.out, model, cfg, overwrite=args.overwrite, progress=bar.update, chunks=chunks)
    with dataset.Dataset(out) as ds:
        splits = {s: ds.read(s, ["q"]) for s in ds.splits}
    cover = simulate.coverage(model.mj, np.concatenate([a["q"] for a in splits.values()], axis=0))
    sizes = ", ".join(f"{s} {a['q'].shape[0]}" for s, a in splits.items())
    print(f"wrote {out}: {sizes} trajectories x {next(iter(splits.values()))['q'].shape[1]} samples")
    print("coverage (fraction of range visited): " + ", ".join(f"{k} {v:.2f}" for k, v in cover.items()))
    return 0


def _add_data(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="simulate MuJoCo ground truth into an HDF5 dataset")
    p.add_argument("--model", required=True, help="joint, finger, hand or a path to an MJCF file")
    p.add_argument("--out", required=True, type=Path, help="output .h5 file")
    p.add_argument("--trajectories", type=int, help="in-distribution trajectories (train+val+test)")
    p.add_argument("--seconds", type=float, help="length of each trajectory (s)")
    p.add_argument("--seed", type=int)
    p.add_argument("--record-every", type=int, help="simulation steps per recorded sample")
    p.add_argument("--mix", type=_pairs, help="excitation weights, e.g. free=0.1,noise=0.5,chirp=0.2,steps=0.2")
    p.add_argument("--split", type=_floats, help="train,val,test fractions, e.g. 0.7,0.15,0.15")
    p.add_argument("--ood-fraction", type=float, help="test_ood trajectories as a fraction of --trajectories")
    p.add_argument("--threads", type=int, help="rollout threads (0: all cores)")
    p.add_argument("--conservative", action="store_true",
                   help="the model without damping, equalities and joint limits (energy is conserved), under free "
                        "responses over about 100 of its slowest periods (computed from the model)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_backend(p, "rollouts in this process's native threads")
    p.add_argument("--max-in-flight", type=int,
                   help="ray: chunk tasks submitted and not yet written, the bound on memory (default: two per CPU)")
    p.set_defaults(run=_data)


def _upgrade(args: argparse.Namespace) -> int:
    from pipeline.data import generate as data

    out = data.upgrade(args.data, args.out)
    print(f"wrote {out}: schema version 1 -> 2 (units, names and initial states added; every value kept)")
    return 0


def _add_upgrade(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("upgrade", help="rewrite a schema-1 dataset as schema 2, every value kept")
    p.add_argument("--data", required=True, type=Path, help="the schema-1 .h5 file")
    p.add_argument("--out", type=Path, help="write here instead of replacing --data (atomically)")
    p.set_defaults(run=_upgrade)


def _export(args: argparse.Namespace) -> int:
    from pipeline.data.export import export_lerobot

    info = export_lerobot(args.data, args.out, dtype=args.dtype, overwrite=args.overwrite)
    splits = ", ".join(f"{s} {r}" for s, r in info["splits"].items())
    print(f"wrote {args.out}: LeRobot {info['codebase_version']}, {info['total_episodes']} episodes "
          f"({splits}), {info['total_frames']} frames at {info['fps']} fps")
    return 0


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a dataset for other tools (LeRobot v3: parquet and metadata)")
    p.add_argument("--data", required=True, type=Path, help="the .h5 dataset")
    p.add_argument("--format", required=True, choices=["lerobot"], help="the layout to write")
    p.add_argument("--out", required=True, type=Path, help="the folder to write")
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32",
                   help="of the float features: float32 (LeRobot's convention) or float64 (exact)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    p.set_defaults(run=_export)


def _train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pipeline.training import train

    kinds = args.learner
    if args.physical:  # the older spelling of --learner physical
        if kinds not in (["structured"], ["physical"]):
            raise ValueError(f"--physical is the older spelling of --learner physical, not for {','.join(kinds)}")
        kinds = ["physical"]
    if (args.out is None) == (args.runs is None):
        raise ValueError("give --out RUN_FOLDER (one learner) or --runs FOLDER (a run per learner in FOLDER/<learner>)")
    if args.out is not None and len(kinds) != 1:
        raise ValueError(f"--out is one run's folder: give one learner, or --runs for {len(kinds)}")
    overrides = {k: v for k, v in {
        "epochs": args.epochs, "steps_per_epoch": args.steps_per_epoch, "batch_size": args.batch_size,
        "lr": args.lr, "weight_decay": args.weight_decay,
        "hidden": args.hidden, "activation": args.activation, "loss": args.loss, "rollout_steps": args.rollout_steps,
        "rollout_weight": args.rollout_weight, "coordinates": args.coordinates, "integrator": args.integrator,
        "patience": args.patience, "seed": args.seed, "device": args.device, "dtype": args.dtype,
        "threads": args.threads, "rollout_start": args.rollout_start, "rollout_grow_every": args.rollout_grow_every,
        "constant_g": args.constant_g or None, "quadratic_init": args.quadratic_init,
        "separable": args.separable, "init": args.init, "constant_force": args.constant_force,
        "hold": args.hold, "tensorboard": args.tensorboard or None,
    }.items() if v is not None}
    configs = [train.config(kind, preset=args.preset, **overrides) for kind in kinds]  # every one checked first
    for cfg in configs:
        out = args.out if args.out is not None else args.runs / cfg.kind
        with tqdm(total=cfg.epochs, desc=f"train {cfg.kind}", unit="epoch", disable=args.quiet, leave=False) as bar:
            def show(record: dict, bar: tqdm = bar) -> None:
                bar.update(1)
                if "val_loss" in record:
                    bar.set_postfix(loss=f"{record['train_loss']:.3g}", val=f"{record['val_loss']:.3g}",
                                    val_rmse=f"{record['val_rollout_rmse']:.3g}")

            run = train.train(cfg, args.data, out, resume=args.resume, progress=show)
        best = run["best"]
        print(f"{cfg.kind}: {run['stopped']} after {run['seconds']:.0f} s; best epoch {best['epoch']}, "
              f"val {cfg.val_horizon_s:g} s rollout RMSE {best['val_rollout_rmse']:.3g} rad -> {out}", flush=True)
    return 0


def _kinds(text: str) -> list[str]:
    from pipeline.training import train

    kinds = _names(text)
    unknown = [k for k in kinds if k not in train.KINDS]
    if not kinds or unknown:
        raise argparse.ArgumentTypeError(f"expected learners among {', '.join(train.KINDS)}, got {text!r}")
    return list(dict.fromkeys(kinds))


def _add_train(sub: argparse._SubParsersAction) -> None:
    from pipeline.training import train

    p = sub.add_parser("train", help="train learners on a dataset")
    p.add_argument("--data", required=True, type=Path, help="HDF5 dataset from the data stage")
    p.add_argument("--learner", "--model", dest="learner", required=True, type=_kinds,
                   help=f"learner kind(s), comma-separated, among {', '.join(train.KINDS)} (--model is an older "
                        f"spelling)")
    p.add_argument("--out", type=Path, help="the run folder (one learner)")
    p.add_argument("--runs", type=Path, help="a folder for one run per learner, RUNS/<learner>; the runs share one "
                                             "process (torch is imported once) and are the same as run one by one")
    p.add_argument("--preset", choices=sorted(train.PRESETS), help="paper: section IV-A exactly (recorded in run.json)")
    p.add_argument("--physical", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--epochs", type=int)
    p.add_argument("--steps-per-epoch", type=int, help="optimiser steps per epoch (0: a full pass)")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--weight-decay", type=float)
    p.add_argument("--hidden", type=lambda t: tuple(int(x) for x in _floats(t)), help="e.g. 128,128")
    p.add_argument("--activation", choices=("tanh", "softplus", "silu", "gelu"))
    p.add_argument("--loss", choices=train.LOSSES)
    p.add_argument("--rollout-steps", type=int, help="multi-step loss horizon in records (0: off)")
    p.add_argument("--rollout-start", type=int, help="curriculum: first window length, doubled every "
                                                     "--rollout-grow-every epochs up to --rollout-steps (0: off)")
    p.add_argument("--rollout-grow-every", type=int)
    p.add_argument("--rollout-weight", type=float)
    p.add_argument("--constant-g", action="store_true", help="a constant input map G instead of an MLP G(q)")
    p.add_argument("--quadratic-init", action=argparse.BooleanOptionalAction,
                   help="the learned energy starts near a quadratic (default: the kind's own)")
    p.add_argument("--separable", action=argparse.BooleanOptionalAction,
                   help="hnn, phnn: H(q, p) = T(p) + V(q) (default: the kind's own)")
    p.add_argument("--init", choices=train.INITS,
                   help="physical: least_squares fits J, K, B, k, b to the training data first "
                        "(default: the kind's own)")
    p.add_argument("--constant-force", action=argparse.BooleanOptionalAction,
                   help="physical: a trainable constant generalised force, e.g. gravity (default: the kind's own)")
    p.add_argument("--hold", type=lambda t: tuple(x for x in t.split(",") if x),
                   help="physical: parameters held at their start, e.g. J,K,B,k,b ('' for none; "
                        "default: the kind's own)")
    p.add_argument("--tensorboard", action="store_true",
                   help="also write the training curves as TensorBoard events into the run's tensorboard/ folder")
    p.add_argument("--coordinates", choices=train.COORDINATES)
    p.add_argument("--integrator", choices=("rk4", "midpoint"))
    p.add_argument("--patience", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--device", help="cpu, cuda, cuda:1, ...")
    p.add_argument("--dtype", choices=("float32", "float64"))
    p.add_argument("--threads", type=int, help="torch intra-op threads (default 1: the same result under any load)")
    p.add_argument("--resume", action="store_true", help="continue from the run folder's last.pt")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=_train)


def _small_batch_threads() -> None:
    """Rollouts of a few dozen trajectories through small MLPs are bound by per-op overhead:
    extra torch threads only add synchronisation (and thrash when other jobs share the cores)."""
    import torch

    torch.set_num_threads(1)


def _evaluate(args: argparse.Namespace) -> int:
    from pipeline.evaluation import evaluate, report

    _small_batch_threads()
    results = evaluate.evaluate_runs(args.runs, models=args.models, horizons_s=args.horizons or (1.0, 5.0, 20.0),
                                     excitation=args.excitation, max_trajectories=args.max_trajectories,
                                     device=args.device)
    print(f"wrote {args.runs / report.RESULTS_JSON}, {args.runs / report.RESULTS_MD} and "
          f"{len(results['figures'])} figures in {args.runs / report.FIGURES_DIR}")
    for target in results["targets"]:
        print(f"target: {target.get('status')}: {target.get('text', target.get('name', ''))}")
    return 0


def _names(text: str) -> list[str]:
    return [x for x in text.split(",") if x]


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="roll every run of a folder out against MuJoCo: results and figures")
    p.add_argument("--runs", required=True, type=Path, help="runs/<dataset> folder with one subfolder per model")
    p.add_argument("--models", type=_names, help="subset of run folders, e.g. nn,physical")
    p.add_argument("--horizons", type=_floats, help="rollout horizons (s), e.g. 1,5,20")
    p.add_argument("--excitation", type=lambda t: tuple(_names(t)), help="only these kinds, e.g. free,free_velocity")
    p.add_argument("--max-trajectories", type=int, help="at most this many trajectories per split")
    p.add_argument("--device", default="cpu")
    p.set_defaults(run=_evaluate)


def _results(args: argparse.Namespace) -> int:
    import json

    from pipeline.evaluation import report

    loaded = []
    for folder in args.runs:
        path = folder / report.RESULTS_JSON
        if not path.is_file():
            raise ValueError(f"no {path}: run python -m pipeline evaluate --runs {folder} (or benchmark) first")
        loaded.append(json.loads(path.read_text()))
    kinds = {report.is_benchmark(r) for r in loaded}
    if len(kinds) > 1:
        raise ValueError("give either evaluated runs folders or benchmark folders, not both")
    benchmark = kinds.pop()
    summary = report.benchmark_summary if benchmark else report.readme_summary
    text = "\n".join(summary(r) for r in loaded)
    if benchmark:
        text += "\n" + report.benchmark_targets_summary(loaded)
    if args.readme is None:
        print(text, end="")
    elif benchmark:
        replace_block(args.readme, BENCHMARK_BEGIN, BENCHMARK_END, text)
    else:
        replace_block(args.readme, RESULTS_BEGIN, RESULTS_END, text)
    return 0


def _add_results(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("results", help="summaries of evaluated run folders or benchmarks (for the README)")
    p.add_argument("runs", nargs="+", type=Path, help="evaluated runs/<dataset> folders, or benchmark/<dataset> ones")
    p.add_argument("--readme", type=Path, help="rewrite the block between the results markers in this file")
    p.set_defaults(run=_results)


def _replay(args: argparse.Namespace) -> int:
    from pipeline.replay import replay

    _small_batch_threads()
    out = None if args.spawn and args.out is None else args.out
    if out is None and not args.spawn:
        raise ValueError("give --out FILE.rrd, or --spawn for a live viewer")
    written = replay.replay_runs(args.runs, args.trajectory, out, models=args.models, split=args.split,
                                 horizon_s=args.horizon, spawn=args.spawn)
    if written is not None:
        print(f"wrote {written} (open it with: rerun {written})")
    return 0


def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="Rerun recording of MuJoCo and each learned model side by side")
    p.add_argument("--runs", required=True, type=Path, help="runs/<dataset> folder with one subfolder per model")
    p.add_argument("--trajectory", type=int, default=0, help="index of the trajectory in the split")
    p.add_argument("--out", type=Path, help="output .rrd file")
    p.add_argument("--models", type=_names, help="subset, e.g. nn,structured")
    p.add_argument("--split", default="test", choices=("train", "val", "test", "test_ood"))
    p.add_argument("--horizon", type=float, default=5.0, help="seconds to roll out (clipped to the trajectory)")
    p.add_argument("--spawn", action="store_true", help="stream to a live viewer")
    p.set_defaults(run=_replay)


def _benchmark(args: argparse.Namespace) -> int:
    import json

    from pipeline.benchmarks import protocol as benchmark

    overrides: dict[str, dict[str, object]] = {}
    for item in args.set or []:
        kind, _, assignment = item.partition(":")
        key, _, value = assignment.partition("=")
        if not (kind and key and value):
            raise ValueError(f"--set takes LEARNER:FIELD=VALUE, got {item!r}")
        try:
            parsed = json.loads(value)  # numbers and booleans; anything else is a string
        except json.JSONDecodeError:
            parsed = value
        overrides.setdefault(kind, {})[key.replace("-", "_")] = parsed
    protocol = benchmark.Protocol(**{k: v for k, v in {
        "learners": tuple(args.learners) if args.learners else None, "seeds": args.seeds,
        "lr_factors": args.lr_factors, "rollout_steps": args.rollout_steps, "search_epochs": args.search_epochs,
        "epochs": args.epochs, "steps_per_epoch": args.steps_per_epoch, "patience": args.patience,
        "horizons_s": args.horizons, "workers": args.workers,
        "evaluate_kwargs": (("max_trajectories", args.max_trajectories),) if args.max_trajectories else None,
        "overrides": tuple((k, tuple(v.items())) for k, v in overrides.items()) or None,
    }.items() if v is not None})
    ray_cfg = _ray_config(args)
    with contextlib.ExitStack() as stack:
        kwargs = {}
        if ray_cfg is not None:
            from pipeline.benchmarks import distributed

            stack.enter_context(distributed.connect(ray_cfg))  # one Ray session for every dataset's runs
            kwargs["mapper"] = distributed.ray_map(ray_cfg)
        for data in args.data:
            out = args.out / data.stem
            results = benchmark.run_dataset(data, out, protocol, progress=lambda text: print(text, flush=True),
                                            **kwargs)
            print(f"wrote {out / 'results.json'} ({results['seconds']:.0f} s)", flush=True)
    return 0


def _add_benchmark(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("benchmark", help="every learner tuned on val, trained from several seeds, evaluated")
    p.add_argument("--data", required=True, type=Path, action="append", help="a dataset (repeat for several)")
    p.add_argument("--out", required=True, type=Path, help="folder for <dataset>/ (search, seed<k>, results.json)")
    p.add_argument("--learners", type=_kinds, help="comma-separated (default: every learner)")
    p.add_argument("--seeds", type=int)
    p.add_argument("--lr-factors", type=_floats, help="the search: the kind's default learning rate times these")
    p.add_argument("--rollout-steps", type=int, help="the search's multi-step candidate (0: none)")
    p.add_argument("--search-epochs", type=int)
    p.add_argument("--epochs", type=int)
    p.add_argument("--steps-per-epoch", type=int)
    p.add_argument("--patience", type=int)
    p.add_argument("--horizons", type=_floats)
    p.add_argument("--max-trajectories", type=int, help="evaluate at most this many trajectories per split")
    p.add_argument("--set", action="append", help="LEARNER:FIELD=VALUE, e.g. hnn:integrator=midpoint")
    p.add_argument("--workers", type=int, help="local: parallel runs (0: one per core); ray runs one per CPU of the "
                                               "cluster")
    _add_backend(p, "a pool of processes on this machine")
    p.set_defaults(run=_benchmark)


BENCH_TRAJECTORIES = {"joint": 200, "finger": 60, "hand": 20}  # ~1-3 s of bare rollout each on 2 cores


def _bench(args: argparse.Namespace) -> int:
    from pipeline.benchmarks import speed as bench
    from pipeline.sim import constraints, plan

    for spec in args.model or model_names():
        model = load(spec)
        n = args.trajectories or BENCH_TRAJECTORIES.get(model.name, 40)
        cfg = plan.DataConfig(trajectories=n, threads=args.threads)
        print(bench.data_throughput(model, cfg).line(), flush=True)
    for spec in args.model or model_names():
        model = load(spec)
        n = len(constraints.reduction(model.mj).independent)
        steps = bench.training_step_ratios(n, model.mj.nu)
        print(f"training step {model.name:>7} (n={n}, m={model.mj.nu}, batch 512), time / nn's: "
              + ", ".join(f"{k} {v:.2f}" for k, v in steps.items()), flush=True)
        rollouts = bench.rollout_throughput_ratios(model)
        print(f"learned rollout {model.name:>5} (64 trajectories, 2 s), throughput / mujoco.rollout's: "
              + ", ".join(f"{k} {v:.2f}" for k, v in rollouts.items()), flush=True)
    return 0


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="print speed ratios measured in one run")
    p.add_argument("model", nargs="*", help="model names or MJCF paths (default: all of models/)")
    p.add_argument("--trajectories", type=int, help="trajectories per data-generation benchmark")
    p.add_argument("--threads", type=int, default=0, help="threads for both sides (0: all cores)")
    p.set_defaults(run=_bench)


def _scaling(args: argparse.Namespace) -> int:
    from pipeline.benchmarks import scaling
    from pipeline.sim import plan

    cfg = plan.DataConfig(trajectories=args.trajectories, seconds=args.seconds)
    text = scaling.measure(load(args.model), cfg, workers=tuple(int(w) for w in args.workers))
    print(text, end="", flush=True)
    if args.readme is not None:
        replace_block(args.readme, SCALING_BEGIN, SCALING_END, text)
    return 0


def _add_scaling(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scaling", help="the README's Scaling table: data throughput per core in process and on Ray, "
                                       "the HDF5 write rate, the size per 1,000 trajectories")
    p.add_argument("--model", default="hand")
    p.add_argument("--trajectories", type=int, default=20, help="in-distribution trajectories (test_ood adds 15 %%)")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--workers", type=_floats, default=(1, 2), help="core counts to measure, e.g. 1,2")
    p.add_argument("--readme", type=Path, help="also rewrite the block between the scaling markers in this file")
    p.set_defaults(run=_scaling)


STAGES: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_models, _add_data, _add_upgrade, _add_export, _add_train, _add_evaluate, _add_results, _add_replay,
    _add_bench, _add_benchmark, _add_scaling,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__)
    sub = parser.add_subparsers(dest="stage", required=True, metavar="stage")
    for add in STAGES:
        add(sub)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the process is, so that every ``finally`` and atomic write cleans up."""


# SIGTERMs this process's main() received: a library may turn the Terminated raised in its blocking
# call into a plain KeyboardInterrupt (ray.get does), and the exit status must still say terminated.
_SIGTERMS: list[int] = []


def _terminate(signum: int, frame: object) -> None:
    _SIGTERMS.append(signum)
    raise Terminated


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _SIGTERMS.clear()
    previous = signal.signal(signal.SIGTERM, _terminate) if threading.current_thread() is threading.main_thread() \
        else None
    try:
        return args.run(args)
    except (ValueError, OSError, RuntimeError) as err:
        # ModelError, validation errors and I/O errors: one line, nothing half-written.
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        # Nothing half-written is left (atomic writes); a training run keeps its last epoch's last.pt.
        terminated = isinstance(err, Terminated) or bool(_SIGTERMS)
        resume = {"train": " (the run resumes from its last epoch with --resume)",
                  "benchmark": " (run it again: its finished runs are kept)"}.get(args.stage, "")
        print(f"error: {'terminated' if terminated else 'interrupted'}{resume}", file=sys.stderr)
        return 143 if terminated else 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
