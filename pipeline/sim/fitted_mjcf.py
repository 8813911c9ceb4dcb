"""A fitted MJCF as its author wrote it: the prior's own text, with each fitted value written into its element and
noted in a comment beside it.

``MjSpec.to_xml`` writes a compiled model back in MuJoCo's own layout: the prior's comments, its default classes
and its order are lost, and a user who opens the fit cannot see what changed. Here the prior's text is edited in
place instead: each fitted element's opening tag (found by its ``name``) gets the fitted attribute, replacing the
element's own value or overriding the one its default class gives, and a comment on the line above names every
changed value, its prior and its 95 % interval. Nothing else of the text moves, and the result compiles to the
same numbers as the fitted model (``annotate`` checks it).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Protocol

import mujoco
import numpy as np

# The MJCF tags an element of each kind is written with (a tendon is spatial or fixed; an actuator any of its
# shortcuts).
TAGS = {
    "joint": ("joint",),
    "tendon": ("spatial", "fixed"),
    "actuator": ("general", "motor", "position", "velocity", "intvelocity", "damper", "cylinder", "muscle",
                 "adhesion"),
}
# Each element kind's MjSpec accessor.
NOTE = "fitted by sysid"  # every note's first words, so that a reader (or a second annotation) can find them


class Fitted(Protocol):
    """One fitted value (``pipeline.records.run.FittedParameter`` is one)."""

    element: str
    of: str
    attribute: str
    prior: float
    value: float
    interval: float
    flags: tuple[str, ...]


class MjcfEditError(ValueError):
    """A prior whose text does not name a fitted element once (one line)."""


def _number(x: float) -> str:
    return repr(float(x))  # the shortest text that reads back to the same float


def _attribute_text(fitted: mujoco.MjSpec, kind: str, name: str, attribute: str) -> str:
    """The fitted spec's whole value of an attribute, as MJCF text (a vector's trailing zeros left out)."""
    value = np.atleast_1d(np.asarray(getattr(getattr(fitted, kind)(name), attribute), dtype=float))
    keep = max(1, len(np.trim_zeros(value, "b")))
    if attribute == "springlength":  # lo and hi both: a single number would set lo = hi
        keep = 2
    return " ".join(_number(v) for v in value[:keep])


def _opening_tag(text: str, kind: str, name: str) -> re.Match:
    pattern = re.compile(rf"<(?:{'|'.join(TAGS[kind])})\b[^<>]*?\bname\s*=\s*[\"']{re.escape(name)}[\"'][^<>]*>")
    found = list(pattern.finditer(text))
    if len(found) != 1:
        raise MjcfEditError(f"the prior names {kind} {name!r} {len(found)} times as <{'|'.join(TAGS[kind])} "
                            f"name=...>: its fitted values cannot be written into its text")
    return found[0]


def _set_attribute(tag: str, attribute: str, value: str) -> str:
    own = re.compile(rf"(\s{attribute}\s*=\s*)([\"'])[^\"']*\2")
    if own.search(tag):
        return own.sub(lambda m: f"{m.group(1)}{m.group(2)}{value}{m.group(2)}", tag, count=1)
    end = len(tag) - (2 if tag.endswith("/>") else 1)
    return f"{tag[:end].rstrip()} {attribute}=\"{value}\"{tag[end:]}"


def _note(parameters: Sequence[Fitted]) -> str:
    parts = []
    for p in parameters:
        flags = f" [{', '.join(p.flags)}]" if p.flags else ""
        parts.append(f"{p.attribute} {p.prior:.6g} -> {p.value:.6g} +/- {p.interval:.2g}{flags}")
    return f"<!-- {NOTE} (95 % intervals): " + "; ".join(parts) + " -->"


def annotate(prior_xml: str, fitted_xml: str, parameters: Sequence[Fitted]) -> str:
    """The prior's MJCF text with every fitted value written in and noted.

    Args:
        prior_xml: the prior's MJCF text, as its author wrote it.
        fitted_xml: the fitted model (``MjSpec.to_xml`` of the prior with the fit written in), whose values are
            copied: a vector attribute is written whole (a spring's lo and hi, a gear's six entries).
        parameters: what was fitted, each naming its element, attribute, prior value, value and interval.

    Returns:
        MJCF text that compiles to the fitted model's numbers.

    Raises:
        MjcfEditError: a fitted element the prior's text does not name exactly once, or an edit that does not
            compile to the fitted values.
    """
    fitted = mujoco.MjSpec.from_string(fitted_xml)
    by_element: dict[tuple[str, str], list[Fitted]] = {}
    for p in parameters:
        by_element.setdefault((p.element, p.of), []).append(p)
    # Edits from the end of the text backwards, so that each match's offsets stay valid.
    edits = sorted(((_opening_tag(prior_xml, kind, name), kind, name, ps) for (kind, name), ps in by_element.items()),
                   key=lambda e: e[0].start(), reverse=True)
    text = prior_xml
    for match, kind, name, ps in edits:
        tag = match.group(0)
        for attribute in dict.fromkeys(p.attribute for p in ps):
            tag = _set_attribute(tag, attribute, _attribute_text(fitted, kind, name, attribute))
        line_start = text.rfind("\n", 0, match.start()) + 1
        indent = re.match(r"[ \t]*", text[line_start:match.start()]).group(0)
        before = text[line_start:match.start()]
        note = _note(ps)
        if before.strip():  # the tag shares its line with other text: the note goes just before it
            text = f"{text[:match.start()]}{note} {tag}{text[match.end():]}"
        else:
            text = f"{text[:line_start]}{indent}{note}\n{indent}{tag}{text[match.end():]}"
    _check(text, fitted_xml, by_element)
    return text


def _check(text: str, fitted_xml: str, elements: dict[tuple[str, str], list[Fitted]]) -> None:
    """The edited text compiles, to the fitted values of every edited element."""
    try:
        ours = mujoco.MjSpec.from_string(text)
        ours.compile()
    except Exception as err:  # mujoco raises ValueError; any failure here is the edit's
        raise MjcfEditError(f"the annotated MJCF does not compile: {' '.join(str(err).split())}") from None
    theirs = mujoco.MjSpec.from_string(fitted_xml)
    for (kind, name), ps in elements.items():
        for p in ps:
            a = np.asarray(getattr(getattr(ours, kind)(name), p.attribute), dtype=float)
            b = np.asarray(getattr(getattr(theirs, kind)(name), p.attribute), dtype=float)
            if not np.array_equal(a, b):
                raise MjcfEditError(f"the annotated MJCF gives {kind} {name}'s {p.attribute} {a.tolist()}, the fit "
                                    f"{b.tolist()}")
