"""The CPU code paths of torch's numerical libraries, pinned so that a run gives the same bits on any x86 CPU
with AVX2.

MKL (torch's matrix products) and ATen (its elementwise kernels and reductions) pick their kernels by the
CPU they run on: an AVX-512 machine and an AVX2 one sum in different orders, the last bits of a training
step differ, and training through an energy's derivatives amplifies them to several-fold differences of
a single run. MKL's conditional numerical reproducibility (``MKL_CBWR``) and ATen's capability
(``ATEN_CPU_CAPABILITY``) select one path whatever the CPU; AVX2 is the widest both share on every x86
CPU made since 2015, at a cost ``make bench`` measures. They are read when torch first uses them, so
``import pipeline`` sets them (``pin``) before anything of torch runs; a value set beforehand is kept,
and ``MKL_CBWR=COMPATIBLE ATEN_CPU_CAPABILITY=default`` gives one path on any x86 CPU at all, at over
twice the time (docs/reliability.md).
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

CODE_PATHS = {"MKL_CBWR": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}


def pin(environ: MutableMapping[str, str] = os.environ) -> None:
    """Sets each of ``CODE_PATHS`` in ``environ`` that is not set already."""
    for name, value in CODE_PATHS.items():
        environ.setdefault(name, value)


def code_paths(environ: MutableMapping[str, str] = os.environ) -> dict[str, str | None]:
    """The code paths this process runs under, as run.json records them (None: the CPU's own choice)."""
    return {name: environ.get(name) for name in CODE_PATHS}
