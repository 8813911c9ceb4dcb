"""The package as a user installs it: a wheel in a fresh venv, its console script, and the README's
Python example."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

import pipeline

ROOT = Path(__file__).resolve().parent.parent


def readme_example() -> str:
    """The README's Python API example: the python block after its marker."""
    text = (ROOT / "README.md").read_text()
    match = re.search(r"<!-- api-example: run by tests/test_package.py -->\s*```python\n(.*?)```", text, re.S)
    assert match, "the README lost its API example (or its marker)"
    return match.group(1)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv with the package installed from its wheel (built from a copy of the sources), and
    this environment's dependencies visible to it: what is tested is the wheel's content, not the
    dependencies' download."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "pipeline", src / "pipeline", ignore=shutil.ignore_patterns("__pycache__"))
    quiet = ["--quiet", "--disable-pip-version-check"]
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-w", str(tmp / "dist"), *quiet],
                   check=True, capture_output=True)
    (wheel,) = (tmp / "dist").glob("tendon_finger-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", str(wheel), *quiet],
                   check=True, capture_output=True)
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    # A plain path entry: this environment's .pth files (its editable install of the package) are not run.
    (site / "zz_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv


def _run(venv: Path, *argv: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_the_wheel_ships_the_models_and_the_console_script(installed, tmp_path):
    where = _run(installed, installed / "bin" / "python", "-c", "import pipeline; print(pipeline.__file__)",
                 cwd=tmp_path)
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(installed), where.stdout  # the wheel's copy, not the checkout
    tables = _run(installed, installed / "bin" / "tendon-finger", "models", "finger", cwd=tmp_path)
    assert tables.returncode == 0, tables.stderr
    assert "| mcp_abd |" in tables.stdout and "dip_pip" in tables.stdout
    listed = _run(installed, installed / "bin" / "python", "-c",
                  "from pipeline.sim.models import model_names; print(model_names())", cwd=tmp_path)
    assert listed.stdout.strip() == str(pipeline.model_names())
    version = _run(installed, installed / "bin" / "tendon-finger", "--version", cwd=tmp_path)
    assert version.returncode == 0 and version.stdout.strip() == f"tendon-finger {pipeline.__version__}"


def test_the_readme_example_runs_from_the_installed_wheel(installed, tmp_path):
    (tmp_path / "example.py").write_text(readme_example())
    run = _run(installed, installed / "bin" / "python", "example.py", cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (tmp_path / "runs" / "finger" / "results.json").is_file()


def test_the_public_api_is_all_there_and_light():
    probe = subprocess.run([sys.executable, "-c", "import sys, pipeline; print('torch' in sys.modules); "
                            "print(all(getattr(pipeline, n) is not None for n in pipeline.__all__))"],
                           capture_output=True, text=True, check=True)
    assert probe.stdout.split() == ["False", "True"]  # import pipeline loads no torch; every name resolves


def test_a_runs_states_and_predictions_say_which_coordinates_they_are_in(finger_h5, tmp_path, fast):
    pipeline.train(finger_h5, tmp_path / "nn", learner="nn", **fast)
    run = pipeline.load_run(tmp_path / "nn")
    test = run.states(finger_h5, "test")
    assert run.system == "independent" and test.keys == ("q_ind", "p_ind")
    assert test.coordinates.joints == ("mcp_abd", "mcp", "pip")
    predicted = run.predict(test.x[:, 0], test.u)
    assert predicted.shape == test.x.shape
    full = pipeline.load_states(finger_h5, "test", coordinates="full")
    with pytest.raises(ValueError, match=r"expected x0 of shape \(N, 6\): \(q, s\) in this run's independent"):
        run.predict(full.x[:, 0], full.u)
