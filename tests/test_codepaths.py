"""The pinned CPU code paths (pipeline.codepaths): the same run trained under another CPU's dispatch gives
the same bits; numpy's linear algebra is one path on every AVX2 CPU; MKL keeps a named branch on Intel CPUs only,
and the machine record says which."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from pipeline.codepaths import CODE_PATHS, code_paths, cpu_info, machine, mkl_branch, pin
from pipeline.runs.checkpoint import CHECKPOINT


def _has(flag: str) -> bool:
    try:
        return f" {flag}" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


def _train(data: Path, out: Path, fast: dict, **env: str) -> dict[str, torch.Tensor]:
    """structured (the learner furthest from a plain network) trained in a fresh process under ``env``."""
    flags = ["--epochs", "2", "--steps-per-epoch", "15", "--batch-size", str(fast["batch_size"]),
             "--rollout-steps", "4", "--rollout-batch", "16", "--rollout-every", "2", "--val-trajectories", "2",
             "--val-horizon-s", "0.3", "--hidden", "32,32"]
    clean = {k: v for k, v in os.environ.items() if k not in CODE_PATHS and k != "MKL_ENABLE_INSTRUCTIONS"}
    subprocess.run([sys.executable, "-m", "pipeline", "train", "--data", str(data), "--runs", str(out),
                    "--learner", "structured", "--quiet", *flags], check=True, env={**clean, **env},
                   capture_output=True, text=True)
    return torch.load(out / "structured" / CHECKPOINT, weights_only=True)["weights"]


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_pin_keeps_a_value_already_set():
    environ = {"MKL_CBWR": "COMPATIBLE", "OPENBLAS_CORETYPE": "Zen"}
    pin(environ, cpu_info(INTEL))
    assert environ == {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "avx2", "OPENBLAS_CORETYPE": "Zen"}
    assert code_paths(environ) == environ
    without = {}
    pin(without, cpu_info(INTEL.replace(" avx2", "")))  # no AVX2: its paths would not run, so none is pinned
    assert without == {"MKL_CBWR": "AVX2"}
    if _has("avx2"):  # this test process too: conftest imports pipeline
        assert torch.backends.cpu.get_cpu_capability() == "AVX2"


# MKL_ENABLE_INSTRUCTIONS changes MKL's dispatch on Intel CPUs only: elsewhere the two runs are one path, and
# test_off_intel_mkl_ignores_the_dispatch_asked_for measures that instead.
@pytest.mark.skipif(not _has("GenuineIntel"), reason="MKL takes MKL_ENABLE_INSTRUCTIONS on Intel CPUs only")
def test_the_same_run_under_an_avx2_cpus_dispatch_gives_the_same_bits(joint_h5, fast, tmp_path):
    # MKL_ENABLE_INSTRUCTIONS=AVX2 dispatches MKL as on a CPU without AVX-512.
    pinned = _train(joint_h5, tmp_path / "pinned", fast)
    as_avx2 = _train(joint_h5, tmp_path / "avx2", fast, MKL_ENABLE_INSTRUCTIONS="AVX2")
    assert _same(pinned, as_avx2)
    record = (tmp_path / "pinned" / "structured" / "run.json").read_text()
    assert '"MKL_CBWR": "AVX2"' in record and '"ATEN_CPU_CAPABILITY": "avx2"' in record
    assert '"OPENBLAS_CORETYPE": "Haswell"' in record and f'"cores": {os.cpu_count()}' in record


# MKL dispatches its AVX-512 kernels on Intel CPUs only: on others (AMD's Zen 4 has avx512f too) its own
# choice is already the AVX2 path, and the control has nothing to show.
@pytest.mark.skipif(not (_has("avx512f") and _has("GenuineIntel")),
                    reason="needs an Intel CPU with AVX-512: elsewhere MKL's unpinned dispatch is AVX2")
def test_without_the_pin_the_dispatch_changes_the_run(joint_h5, fast, tmp_path):
    # The control: with MKL left to choose by CPU, the same two dispatches train different bits.
    free = {"MKL_CBWR": "AUTO", "ATEN_CPU_CAPABILITY": "avx512"}
    own = _train(joint_h5, tmp_path / "own", fast, **free)
    as_avx2 = _train(joint_h5, tmp_path / "avx2", fast, **free, MKL_ENABLE_INSTRUCTIONS="AVX2")
    assert not _same(own, as_avx2)


# Torch's matrix products and its LAPACK: MKL's kernels.
MKL_SCRIPT = ("torch.manual_seed(0); a = torch.randn(257, 129); b = torch.randn(257, 300); c = a.T @ b\n"
              "d = torch.linalg.solve(a.T @ a + torch.eye(129), c)\n"
              "print(hashlib.sha256(c.numpy().tobytes() + d.numpy().tobytes()).hexdigest())")


@pytest.mark.skipif(_has("GenuineIntel"), reason="on Intel CPUs MKL takes the dispatch it is asked for")
def test_off_intel_mkl_ignores_the_dispatch_asked_for():
    """Elsewhere MKL picks its kernels by itself: a dispatch asked for (AVX-512, AVX2, SSE4.2) changes no bit, as
    the pinned branch does not (``mkl_branch`` 'own'); a run's bits then follow from this CPU's own choice."""
    digests = {isa: _digest(MKL_SCRIPT, MKL_ENABLE_INSTRUCTIONS=isa) for isa in ("AVX512", "AVX2", "SSE4_2")}
    assert len(set(digests.values())) == 1, digests
    assert _digest(MKL_SCRIPT) == digests["AVX2"]  # and the pinned process runs the same
    assert machine()["mkl_branch"] == "own"


INTEL = "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R)\nflags\t\t: sse2 avx avx2 fma\n\n" \
        "processor\t: 1\nvendor_id\t: GenuineIntel\n"


def test_openblas_runs_what_it_is_recorded_to_run_whether_numpy_was_imported_first_or_not():
    """OpenBLAS reads its core type as numpy loads: imported after numpy, pipeline records (and hands its workers)
    the kernels numpy's OpenBLAS already runs, not a pin that could not take effect."""
    clean = {k: v for k, v in os.environ.items() if k not in CODE_PATHS}
    probe = ("import numpy; from pipeline.codepaths import code_paths, openblas_core; "
             "print(code_paths()['OPENBLAS_CORETYPE'], openblas_core())")
    first = subprocess.run([sys.executable, "-c", f"import pipeline; {probe}"], env=clean, check=True,
                           capture_output=True, text=True).stdout.split()
    late = subprocess.run([sys.executable, "-c", f"import numpy, pipeline; {probe}"], env=clean, check=True,
                          capture_output=True, text=True).stdout.split()
    if _has("avx2"):
        assert first == ["Haswell", "Haswell"]
    assert late[0] == late[1] != "None"  # recorded as run
    if _has("avx512f"):
        assert late[0] != "Haswell"  # numpy first: its own choice on this CPU, recorded as such


def test_mkl_keeps_a_named_branch_on_intel_cpus_with_its_instructions_and_compatible_on_any():
    intel, amd = cpu_info(INTEL), cpu_info(INTEL.replace("GenuineIntel", "AuthenticAMD"))
    assert intel["model"] == "Intel(R) Xeon(R)" and intel["vendor"] == "GenuineIntel" and "avx2" in intel["flags"]
    assert mkl_branch({"MKL_CBWR": "AVX2"}, intel) == "AVX2"
    assert mkl_branch({"MKL_CBWR": "BRANCH=AVX2,STRICT"}, intel) == "AVX2"
    assert mkl_branch({"MKL_CBWR": "AVX512"}, intel) == "own"  # the instructions it names are missing
    assert mkl_branch({"MKL_CBWR": "AVX2"}, amd) == "own"
    assert mkl_branch({"MKL_CBWR": "COMPATIBLE"}, amd) == "COMPATIBLE"
    assert mkl_branch({}, intel) == "own"
    record = machine()
    assert record["cores"] == os.cpu_count() and record["cpu"] and set(record) == {"cpu", "vendor", "cores",
                                                                                   "mkl_branch"}


def _digest(script: str, **env: str) -> str:
    """What ``script`` prints in a fresh process that imports pipeline first, under ``env`` and no other pin."""
    clean = {k: v for k, v in os.environ.items() if k not in CODE_PATHS}
    done = subprocess.run([sys.executable, "-c", "import pipeline, hashlib, numpy as np, torch\n" + script],
                          env={**clean, **env}, check=True, capture_output=True, text=True)
    return done.stdout.strip()


LINALG = ("rng = np.random.default_rng(0); a = rng.standard_normal((400, 37)); b = rng.standard_normal((400, 5))\n"
          "x = np.linalg.lstsq(a, b, rcond=None)[0]; e = np.linalg.eigh(a.T @ a)[0]\n"
          "print(hashlib.sha256(x.tobytes() + e.tobytes()).hexdigest())")


@pytest.mark.skipif(not _has("avx2"), reason="OpenBLAS's Haswell kernels need AVX2")
def test_numpy_linear_algebra_under_the_pin_is_an_avx2_cpus_whatever_this_cpu():
    pinned = _digest(LINALG)
    assert pinned == _digest(LINALG, OPENBLAS_CORETYPE="Zen")  # what OpenBLAS picks on AMD's AVX2 CPUs
    if _has("avx512f"):  # the control: what it picks on an AVX-512 CPU sums otherwise
        assert _digest(LINALG, OPENBLAS_CORETYPE="SkylakeX") != pinned


PRODUCT = ("torch.set_num_threads(1); g = torch.Generator().manual_seed(0)\n"
           "a = torch.randn(512, 67, generator=g, dtype=torch.float64); b = torch.randn(67, 129, generator=g, "
           "dtype=torch.float64)\nprint(hashlib.sha256((a @ b).numpy().tobytes()).hexdigest())")


@pytest.mark.skipif(not _has("avx2") or _has("GenuineIntel"), reason="needs a CPU not made by Intel")
def test_on_a_cpu_not_made_by_intel_mkl_ignores_the_branch_named_except_compatible():
    """What the machine record's ``mkl_branch: own`` says: here every named branch but COMPATIBLE gives MKL's own
    choice, so the products are this CPU's, and COMPATIBLE is the one path MKL keeps."""
    own = _digest(PRODUCT, MKL_CBWR="AUTO")
    assert _digest(PRODUCT, MKL_CBWR="AVX2") == own == _digest(PRODUCT, MKL_CBWR="SSE4_2")
    assert _digest(PRODUCT, MKL_CBWR="COMPATIBLE") != own
    assert machine({"MKL_CBWR": "AVX2"})["mkl_branch"] == "own"
