"""The CPU code paths of the numerical libraries, pinned so that a run gives the same bits on as many x86 CPUs
as each library allows, and the machine a time or a number was measured on.

The libraries pick their kernels by the CPU they run on: an AVX-512 machine and an AVX2 one sum in different
orders, the last bits of a training step differ, and training through an energy's derivatives amplifies them to
several-fold differences of a single run. So ``import pipeline`` sets, before anything of torch or numpy runs
(``pin``; a value set beforehand is kept):

- ``ATEN_CPU_CAPABILITY=avx2``: torch's elementwise kernels and reductions (ATen's own dispatch), the same on
  every x86 CPU with AVX2;
- ``OPENBLAS_CORETYPE=Haswell``: numpy's linear algebra (OpenBLAS, which dispatches by CPU model: its Zen
  kernels are its Haswell ones, its SkylakeX ones sum otherwise), the same on every x86 CPU with AVX2;
- ``MKL_CBWR=AVX2``: torch's matrix products and its LAPACK (MKL's conditional numerical reproducibility). MKL
  honours a named branch on Intel CPUs only: on any other CPU it falls back to its own choice for that CPU
  (Intel's documentation says so, and ``tests/test_codepaths.py`` measures it). ``MKL_CBWR=COMPATIBLE`` is the
  one branch MKL keeps on every x86 CPU, at a step time ``make bench`` states.

What each pin does was measured on one machine (``tests/test_codepaths.py``). ``machine`` says which case a
process is in; every run and every benchmark record keeps it beside its times.
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import MutableMapping
from pathlib import Path
from typing import Any

CODE_PATHS = {"MKL_CBWR": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "OPENBLAS_CORETYPE": "Haswell"}
# The branch MKL keeps whatever the CPU's maker (at its own step time).
MKL_ANY_CPU = "COMPATIBLE"


# The AVX2 paths a CPU without AVX2 cannot run: OpenBLAS forces the kernels it is told to, whatever the CPU.
NEEDS_AVX2 = ("ATEN_CPU_CAPABILITY", "OPENBLAS_CORETYPE")


def pin(environ: MutableMapping[str, str] = os.environ, cpu: dict[str, Any] | None = None) -> None:
    """Sets each of ``CODE_PATHS`` in ``environ`` that is not set already, as it can take effect: not the AVX2 paths
    on a CPU without AVX2; and once numpy is imported (its OpenBLAS read the variable as it loaded), OpenBLAS's
    to the kernels it runs, so that what ``code_paths`` records is what runs, and workers started from here run
    the same."""
    flags = (cpu or cpu_info())["flags"]
    has_avx2 = "avx2" in flags or not flags  # flags unknown (no /proc/cpuinfo): pinned, as on an x86 CPU
    for name, value in CODE_PATHS.items():
        if name in environ or (name in NEEDS_AVX2 and not has_avx2):
            continue
        if name == "OPENBLAS_CORETYPE" and "numpy" in sys.modules:
            value = openblas_core()
            if value is None:
                continue
        environ[name] = value


def openblas_core() -> str | None:
    """The kernels numpy's OpenBLAS runs (``Haswell``, ``SkylakeX``, ...), as the library loaded with numpy says;
    None where numpy is not loaded or its OpenBLAS does not say."""
    numpy = sys.modules.get("numpy")
    if numpy is None:
        return None
    import ctypes
    import glob

    for path in glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, "numpy.libs", "*openblas*")):
        lib = ctypes.CDLL(path)  # the copy numpy loaded: dlopen hands back the same library
        for symbol in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
            corename = getattr(lib, symbol, None)
            if corename is not None:
                corename.restype = ctypes.c_char_p
                return corename().decode()
    return None


def code_paths(environ: MutableMapping[str, str] = os.environ) -> dict[str, str | None]:
    """The code paths this process runs under, as run.json records them (None: the CPU's own choice)."""
    return {name: environ.get(name) for name in CODE_PATHS}


def cpu_info(text: str | None = None) -> dict[str, Any]:
    """The CPU's model, maker and instruction sets as ``/proc/cpuinfo`` gives them (its first processor); empty
    strings and no flags where it cannot be read (not Linux)."""
    if text is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            text = ""
    fields: dict[str, str] = {}
    for line in text.split("\n\n", 1)[0].splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return {"model": fields.get("model name") or platform.processor() or platform.machine(),
            "vendor": fields.get("vendor_id", ""), "flags": frozenset(fields.get("flags", "").split())}


def mkl_branch(environ: MutableMapping[str, str] = os.environ, cpu: dict[str, Any] | None = None) -> str:
    """The MKL branch this process's products run on: the one named in ``MKL_CBWR`` where MKL honours it (on an
    Intel CPU with the instructions it names, or ``COMPATIBLE`` on any), otherwise ``own``: MKL's choice for
    this CPU, which another CPU need not share."""
    cpu = cpu or cpu_info()
    named = (environ.get("MKL_CBWR") or "AUTO").split(",")[0].removeprefix("BRANCH=").upper()
    if named == MKL_ANY_CPU:
        return named
    needs = {"AVX2": "avx2", "AVX512": "avx512f", "AVX": "avx", "SSE4_2": "sse4_2", "SSE2": "sse2"}.get(named)
    if cpu["vendor"] == "GenuineIntel" and needs is not None and needs in cpu["flags"]:
        return named
    return "own"


def machine(environ: MutableMapping[str, str] = os.environ) -> dict[str, Any]:
    """What a time or a number was measured on: the CPU's model and maker, the cores (logical CPUs) this process
    may run on, and the MKL branch in use (``mkl_branch``)."""
    cpu = cpu_info()
    usable = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else range(os.cpu_count() or 1)
    return {"cpu": cpu["model"], "vendor": cpu["vendor"], "cores": len(usable), "mkl_branch": mkl_branch(environ, cpu)}
