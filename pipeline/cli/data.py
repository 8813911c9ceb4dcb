"""Stages of the data: ``models`` (parameter tables), ``data`` (simulate a dataset), ``import`` (a real finger's
logs), ``check`` (validate a whole file), ``upgrade`` (an older schema) and ``export`` (LeRobot, or a logger's
table)."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import numpy as np

from pipeline.cli.common import MODELS_BLOCK, UsageError, add_backend, add_fields, given, ray_config
from pipeline.sim.models import load, model_names
from pipeline.sim.plan import DataConfig
from pipeline.sim.tables import parameter_tables


def _models(args: argparse.Namespace) -> int:
    specs = args.model or model_names()
    tables = "\n".join(parameter_tables(load(spec)) for spec in specs)
    MODELS_BLOCK.emit(tables, args.readme)
    return 0


def add_models(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("models", help="print the parameter tables read from the compiled MJCF")
    p.add_argument("model", nargs="*", help="model names or MJCF paths (default: every shipped model)")
    p.add_argument("--readme", type=Path, help="rewrite the tables between the models markers in this file")
    p.set_defaults(run=_models)


def _data(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pipeline.data import dataset, writer
    from pipeline.data import generate as data
    from pipeline.sim import plan, simulate

    model, cfg = data.prepare(load(args.model), conservative_protocol=args.conservative, **given(args, DataConfig))
    ray_cfg = ray_config(args)
    chunks = simulate.generate_chunks
    if ray_cfg is not None:
        from pipeline.execution import distributed

        chunks = distributed.ray_chunks(ray_cfg)
    total = sum(plan.split_sizes(cfg).values())
    with contextlib.ExitStack() as stack:
        if ray_cfg is not None:
            writer.check_output(args.out, overwrite=args.overwrite)  # a bad path: before Ray starts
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


def add_data(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="simulate MuJoCo ground truth into an HDF5 dataset")
    p.add_argument("--model", required=True, help="joint, finger, hand or a path to an MJCF file")
    p.add_argument("--out", required=True, type=Path, help="output .h5 file")
    add_fields(p, DataConfig)
    p.add_argument("--conservative", action="store_true",
                   help="the model without damping, equalities and joint limits (energy is conserved), under free "
                        "responses over about 100 of its slowest periods (computed from the model)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_backend(p, "rollouts in this process's native threads")
    p.add_argument("--max-in-flight", type=int,
                   help="ray: chunk tasks submitted and not yet written, the bound on memory (default: two per CPU)")
    p.set_defaults(run=_data)


def _import(args: argparse.Namespace) -> int:
    from pipeline.data.importer import ImportConfig, import_logs

    cfg = ImportConfig(**given(args, ImportConfig))
    done = import_logs(load(args.model), args.sources, args.out, cfg, overwrite=args.overwrite)
    print(f"wrote {done.path}: {done.summary()}")
    return 0


def add_import(sub: argparse._SubParsersAction) -> None:
    from pipeline.data.importer import ImportConfig

    p = sub.add_parser("import", help="a real finger's logs (CSV, Parquet, .npz, LeRobot) as an observation-only "
                                      "dataset for an MJCF")
    p.add_argument("--model", required=True, help="the MJCF the logs were recorded on (a path, or a shipped name)")
    p.add_argument("--from", dest="sources", required=True, type=Path, nargs="+", action="extend",
                   help="logs: .csv, .parquet or .npz files, folders of them, or LeRobot v3 folders (several after "
                        "one --from, or --from again; each file, and each LeRobot episode, gives its own "
                        "trajectories)")
    p.add_argument("--out", required=True, type=Path, help="output .h5 file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    add_fields(p, ImportConfig, group="how the logs become a dataset (recorded in the file)")
    p.set_defaults(run=_import)


def _check(args: argparse.Namespace) -> int:
    from pipeline.data.check import check_file

    report = check_file(args.data, samples=args.samples, tolerance=args.tolerance)
    print(report.summary())
    return 0


def add_check(sub: argparse._SubParsersAction) -> None:
    from pipeline.data.check import MOMENTUM_TOLERANCE, SAMPLES

    p = sub.add_parser("check", help="validate a whole dataset file: schema, every value finite, p = M(q) q'")
    p.add_argument("--data", required=True, type=Path, help="the .h5 file")
    p.add_argument("--samples", type=int, default=SAMPLES,
                   help=f"samples per split on which p = M(q) q' is recomputed with MuJoCo (default {SAMPLES})")
    p.add_argument("--tolerance", type=float, default=MOMENTUM_TOLERANCE,
                   help=f"largest |p - M(q) q'| relative to max |p| of its split (default {MOMENTUM_TOLERANCE:g})")
    p.set_defaults(run=_check)


def _upgrade(args: argparse.Namespace) -> int:
    from pipeline.data import generate as data

    out = data.upgrade(args.data, args.out)
    print(f"wrote {out}: schema version 1 -> 2 (units, names and initial states added; every value kept)")
    return 0


def add_upgrade(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("upgrade", help="rewrite a schema-1 dataset as schema 2, every value kept")
    p.add_argument("--data", required=True, type=Path, help="the schema-1 .h5 file")
    p.add_argument("--out", type=Path, help="write here instead of replacing --data (atomically)")
    p.set_defaults(run=_upgrade)


def _export(args: argparse.Namespace) -> int:
    from pipeline.data.export import export_lerobot, summary
    from pipeline.data.logger import LoggerStyle, write_table

    styled = given(args, LoggerStyle)
    if not args.strip_truth and (styled or args.format != "lerobot"):
        raise UsageError(f"--format {args.format}{' with --' + ', --'.join(styled) if styled else ''} writes what a "
                         f"logger writes: give --strip-truth")
    style = None
    if args.strip_truth:
        style = LoggerStyle(**styled)
    if args.format == "lerobot":
        info = export_lerobot(args.data, args.out, dtype=args.dtype, overwrite=args.overwrite, license=args.license,
                              observed=style)
        print(f"wrote {args.out}: {summary(info)}{' (truth stripped)' if style else ''}")
        return 0
    done = write_table(args.data, args.out, args.format, style, overwrite=args.overwrite)
    sizes = ", ".join(f"{s} {n}" for s, n in done["trajectories"].items())
    print(f"wrote {args.out}: {done['rows']} rows of {', '.join(done['columns'])} ({sizes} trajectories, one after "
          f"another; angles in {style.units}, truth stripped)")
    return 0


def add_export(sub: argparse._SubParsersAction) -> None:
    from pipeline.data.logger import LoggerStyle

    p = sub.add_parser("export", help="write a dataset for other tools (LeRobot v3: parquet and metadata), or its "
                                      "observations as a logger's table (--strip-truth)")
    p.add_argument("--data", required=True, type=Path, help="the .h5 dataset")
    p.add_argument("--format", required=True, choices=["lerobot", "csv", "parquet"],
                   help="the layout to write: a LeRobot v3 folder, or (with --strip-truth) one CSV or Parquet table")
    p.add_argument("--strip-truth", action="store_true",
                   help="only what a real finger's logger records: the observed angles and controls, a timestamp "
                        "column, each named as in the MJCF; no exact state, rate, momentum or energy")
    add_fields(p, LoggerStyle, group="--strip-truth: how the logger writes")
    p.add_argument("--out", required=True, type=Path, help="the folder to write")
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32",
                   help="of the float features: float32 (LeRobot's convention) or float64 (exact)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    p.add_argument("--license", default="unknown", help="the dataset card's license, a Hugging Face identifier "
                                                        "such as mit or cc-by-4.0 (default: unknown, none chosen)")
    p.set_defaults(run=_export)
