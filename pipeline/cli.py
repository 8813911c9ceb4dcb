"""Thin CLI over the stages. Only this module touches argv; errors become one-line messages."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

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


STAGES: list[Callable[[argparse._SubParsersAction], None]] = [_add_models]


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
