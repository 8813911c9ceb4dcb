"""Thin CLI over the stages. Only this module touches argv; errors become one-line messages."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from pipeline.files import atomic_write_text
from pipeline.models import load, model_names
from pipeline.tables import parameter_tables

README_BEGIN, README_END = "<!-- models:begin (python -m pipeline models --readme README.md) -->", "<!-- models:end -->"


def _models(args: argparse.Namespace) -> int:
    specs = args.model or model_names()
    tables = "\n".join(parameter_tables(load(spec)) for spec in specs)
    if args.readme is None:
        print(tables, end="")
        return 0
    text = args.readme.read_text()
    if README_BEGIN not in text or README_END not in text:
        raise ValueError(f"{args.readme} lacks the markers {README_BEGIN!r} ... {README_END!r}")
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    atomic_write_text(args.readme, f"{head}{README_BEGIN}\n{tables}{README_END}{tail}")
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


def _data(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pipeline import dataset, simulate

    model = load(args.model)
    base = simulate.DEFAULT_CONFIGS.get(model.name, simulate.DataConfig())
    overrides = {k: v for k, v in {
        "trajectories": args.trajectories, "seconds": args.seconds, "seed": args.seed,
        "record_every": args.record_every, "mix": args.mix, "split_fractions": args.split,
        "ood_fraction": args.ood_fraction, "threads": args.threads,
    }.items() if v is not None}
    cfg = dataclasses.replace(base, **overrides)
    total = sum(simulate.split_sizes(cfg).values())
    with tqdm(total=total, desc=f"{model.name} rollouts", unit="traj", disable=args.quiet, leave=False) as bar:
        out = dataset.generate_file(args.out, model, cfg, overwrite=args.overwrite, progress=bar.update)
    with dataset.Dataset(out) as ds:
        splits = {s: ds.read(s, ["q"]) for s in ds.splits}
    cover = simulate.coverage(model.mj, np.concatenate([a["q"] for a in splits.values()], axis=0))
    sizes = ", ".join(f"{s} {a['q'].shape[0]}" for s, a in splits.items())
    print(f"wrote {out}: {sizes} trajectories x {splits['train']['q'].shape[1]} samples")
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
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_data)


BENCH_TRAJECTORIES = {"joint": 200, "finger": 60, "hand": 20}  # ~1-3 s of bare rollout each on 2 cores


def _bench(args: argparse.Namespace) -> int:
    from pipeline import bench, simulate

    for spec in args.model or model_names():
        model = load(spec)
        n = args.trajectories or BENCH_TRAJECTORIES.get(model.name, 40)
        cfg = dataclasses.replace(simulate.DEFAULT_CONFIGS.get(model.name, simulate.DataConfig()),
                                  trajectories=n, threads=args.threads)
        print(bench.data_throughput(model, cfg).line(), flush=True)
    return 0


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="print speed ratios measured in one run")
    p.add_argument("model", nargs="*", help="model names or MJCF paths (default: all of models/)")
    p.add_argument("--trajectories", type=int, help="trajectories per data-generation benchmark")
    p.add_argument("--threads", type=int, default=0, help="threads for both sides (0: all cores)")
    p.set_defaults(run=_bench)


STAGES: list[Callable[[argparse._SubParsersAction], None]] = [_add_models, _add_data, _add_bench]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__)
    sub = parser.add_subparsers(dest="stage", required=True, metavar="stage")
    for add in STAGES:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, OSError) as err:
        # ModelError, validation errors and I/O errors: one line, nothing half-written.
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
