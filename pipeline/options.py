"""An option declared once: a config dataclass field that carries its own help.

Config classes (``DataConfig``, ``TrainConfig``, the benchmark's ``Protocol``) declare each field
with ``option``; the command line builds its flags from those fields (name, type, default, help
and choices), so an option is never restated.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any


def option(default: Any = dataclasses.MISSING, *, help: str, choices: Sequence[Any] | None = None,
           flag: str | None = None, aliases: Sequence[str] = (), cli: bool = True,
           parse: Callable[[str], Any] | None = None, repeat: bool = False) -> Any:
    """A dataclass field with the metadata its command-line flag is made from.

    Args:
        default: the field's default (an immutable value: configs are frozen).
        help: what the option means, for ``--help``.
        choices: the values it takes, where it is one of a few.
        flag: the flag's name without ``--`` when it is not the field's name with ``-`` for ``_``.
        aliases: further spellings of the flag (older names kept working).
        cli: ``False`` for a field the command line sets another way (a learner kind, a preset).
        parse: the flag's text to the field's value, where the field's type does not say how (``NAME=VALUE``
            lists); it raises ``argparse.ArgumentTypeError`` with what it expected.
        repeat: the flag may be given again, each time a tuple that adds to the rest.
    """
    metadata = {"help": help, "choices": tuple(choices) if choices is not None else None, "flag": flag,
                "aliases": tuple(aliases), "cli": cli, "parse": parse, "repeat": repeat}
    return dataclasses.field(default=default, metadata=metadata)


def option_from(cls: type, name: str, default: Any = dataclasses.MISSING) -> Any:
    """A field declared as ``cls``'s field ``name`` is (its help, choices and flag), with its own default where
    given: a config that passes an option on to another takes its declaration instead of restating it."""
    field = next((f for f in dataclasses.fields(cls) if f.name == name), None)
    if field is None or "help" not in field.metadata:
        raise TypeError(f"{cls.__name__} has no option {name!r}")
    meta = field.metadata
    return option(field.default if default is dataclasses.MISSING else default, help=meta["help"],
                  choices=meta["choices"], flag=meta["flag"], aliases=meta["aliases"], cli=meta["cli"],
                  parse=meta["parse"], repeat=meta["repeat"])
