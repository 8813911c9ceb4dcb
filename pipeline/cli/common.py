"""What every stage's command line shares: flags made from config fields, value parsers, the Ray
flags, the README's generated blocks, and the one error a wrong combination of flags raises."""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pipeline.files import replace_block


class UsageError(ValueError):
    """Flags that do not go together: reported as argparse reports its own (exit status 2)."""


# ----------------------------------------------------------------------------- value parsers


def floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def pairs(text: str) -> tuple[tuple[str, float], ...]:
    try:
        return tuple((k.strip(), float(w)) for k, w in (item.split("=") for item in text.split(",")))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected kind=weight,kind=weight,..., got {text!r}") from None


def kinds(text: str) -> list[str]:
    """Learner kinds, comma-separated, each registered (``pipeline.kinds.REGISTRY``)."""
    from pipeline.kinds import REGISTRY

    known = tuple(REGISTRY)
    given = names(text)
    unknown = [k for k in given if k not in known]
    if not given or unknown:
        raise argparse.ArgumentTypeError(f"expected learners among {', '.join(known)}, got {text!r}")
    return list(dict.fromkeys(given))


# ----------------------------------------------------------------------------- flags from config fields


def _parser_for(annotation: Any) -> tuple[Callable[[str], Any] | None, bool]:
    """(argparse type, is_bool) for a field's resolved annotation; ``Optional`` is the same as its type."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        words = [w for a in inner if typing.get_origin(a) is typing.Literal for w in typing.get_args(a)]
        convert, is_bool = _parser_for(next(a for a in inner if typing.get_origin(a) is not typing.Literal))
        if words:  # a number or one of a few words (--lr auto)
            def number_or_word(text: str) -> Any:
                return text if text in words else convert(text)

            number_or_word.__name__ = f"{convert.__name__} or {'/'.join(words)}"  # argparse's error names it
            return number_or_word, is_bool
        return convert, is_bool
    if annotation is bool:
        return None, True
    if annotation in (int, float, str):
        return annotation, False
    if typing.get_origin(annotation) is tuple:
        item = args[0]
        if typing.get_origin(item) is tuple:  # ((name, weight), ...)
            return pairs, False
        if item is int:
            return ints, False
        if item is float:
            return floats, False
        return lambda text: tuple(names(text)), False
    raise TypeError(f"no command-line form for a field of type {annotation!r}")


def _shown(default: Any) -> str:
    """A default as its flag is written: 128,128 and free=0.1,noise=0.4 rather than tuples."""
    if default is None:
        return "the kind's own"
    if isinstance(default, tuple):
        return ",".join(f"{v[0]}={v[1]:g}" if isinstance(v, tuple) else f"{v:g}" if isinstance(v, float) else str(v)
                        for v in default) or "''"
    return str(default)


def _flag(field: dataclasses.Field) -> str:
    return "--" + (field.metadata.get("flag") or field.name.replace("_", "-"))


def add_fields(parser: argparse.ArgumentParser, cls: type, *, skip: Iterable[str] = (),
               group: str | None = None, only: Iterable[str] | None = None) -> None:
    """A flag for every ``option`` field of the config class ``cls`` (except ``skip`` and ``cli=False``; of
    ``only``'s fields where given: a command that passes a few of a config's options on).

    Name, type, choices and help come from the field; a flag not given is ``None``, so the config's
    own default (shown in the help) applies.
    """
    hints = typing.get_type_hints(cls)
    target = parser.add_argument_group(group) if group else parser
    for field in dataclasses.fields(cls):
        meta = field.metadata
        if "help" not in meta or not meta["cli"] or field.name in skip or (only is not None and field.name not in only):
            continue
        convert, is_bool = (meta["parse"], False) if meta["parse"] else _parser_for(hints[field.name])
        shown = _shown(field.default)
        help_text = meta["help"] if "default:" in meta["help"] else f"{meta['help']} (default: {shown})"
        kwargs: dict[str, Any] = {"dest": field.name, "default": None, "help": help_text.replace("%", "%%")}
        if is_bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            kwargs["type"] = convert
            if meta["choices"]:
                kwargs["choices"] = meta["choices"]
            if meta["repeat"]:
                kwargs["action"] = "append"
        target.add_argument(_flag(field), *meta["aliases"], **kwargs)


def given(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields of ``cls`` the user set on the command line (flags left out are not in it)."""
    out = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
           if f.metadata.get("cli") and getattr(args, f.name, None) is not None}
    for f in dataclasses.fields(cls):  # a repeated flag's tuples, joined in the order given
        if f.name in out and f.metadata.get("repeat"):
            out[f.name] = tuple(item for given_once in out[f.name] for item in given_once)
    return out


def small_batch_threads() -> None:
    """Rollouts of a few dozen trajectories through small MLPs are bound by per-op overhead:
    extra torch threads only add synchronisation (and thrash when other jobs share the cores)."""
    import torch

    torch.set_num_threads(1)


# ----------------------------------------------------------------------------- the Ray backend's flags


def add_backend(p: argparse.ArgumentParser, local: str) -> None:
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help=f"local: {local} (default); ray: Ray tasks, on a local Ray instance or the cluster at "
                        f"--address (pip install 'tendon-finger[ray]')")
    p.add_argument("--address", help="the Ray cluster: auto, HOST:PORT or ray://HOST:PORT (default: start a local "
                                     "instance)")


def ray_config(args: argparse.Namespace):
    """The Ray backend's config from --backend/--address/--max-in-flight (None: the local backend)."""
    if args.backend != "ray":
        if args.address is not None:
            raise UsageError("--address is the Ray cluster's: it needs --backend ray")
        return None
    from pipeline.execution import distributed

    return distributed.RayConfig(address=args.address, max_in_flight=getattr(args, "max_in_flight", None) or 0)


# ----------------------------------------------------------------------------- generated blocks


@dataclasses.dataclass(frozen=True)
class Block:
    """A generated block of a markdown file, between two markers that name the command writing it."""

    name: str
    command: str

    @property
    def begin(self) -> str:
        return f"<!-- {self.name}:begin ({self.command}) -->"

    @property
    def end(self) -> str:
        return f"<!-- {self.name}:end -->"

    def write(self, path: Path, text: str) -> None:
        replace_block(path, self.begin, self.end, text)

    def emit(self, text: str, path: Path | None) -> None:
        """Rewrites the block in ``path``, or prints ``text`` when no file is given."""
        if path is None:
            print(text, end="", flush=True)
        else:
            self.write(path, text)


MODELS_BLOCK = Block("models", "python -m pipeline models --readme FILE")
RESULTS_BLOCK = Block("results", "python -m pipeline results --readme FILE RUNS...")
BENCHMARK_BLOCK = Block("benchmark", "python -m pipeline results --readme FILE BENCHMARK...")
HEADLINE_BLOCK = Block("headline", "python -m pipeline results --headline --readme FILE BENCHMARK...")
SCALING_BLOCK = Block("scaling", "python -m pipeline scaling --readme FILE")
PROFILE_BLOCK = Block("profile", "python -m pipeline profile --readme FILE --record PROFILE")
SWEEP_BLOCK = Block("sweep", "python -m pipeline sweep --readme FILE --records SWEEP...")
LADDER_BLOCK = Block("ladder", "python -m pipeline ladder --readme FILE --record LADDER")
LADDER_OOD_BLOCK = Block("ladder_ood", "python -m pipeline ladder --readme FILE --record LADDER")
LADDER_TARGETS_BLOCK = Block("ladder_targets", "python -m pipeline ladder --readme FILE --record LADDER")
LADDER_CONCLUSION_BLOCK = Block("ladder_conclusion", "python -m pipeline ladder --readme FILE --record LADDER")
LADDER_ABLATION_BLOCK = Block("ladder_ablation", "python -m pipeline ladder --readme FILE --record LADDER")
