"""tendon-finger: MuJoCo ground truth and Hamiltonian learning for tendon-driven fingers and hands.

The public API (``pipeline.api``, documented in the README):

    load(model)                   a compiled MJCF model by name (joint, finger, hand) or path
    generate(model, out, ...)     simulate a dataset into an HDF5 file
    load_states(data, split)      a split in a learner's state (q, s) and its controls
    train(data, out, learner=...) train one learner into a run folder
    load_run(path) -> Run         a trained run: .predict(x0, controls), .states(data, split)
    evaluate(runs)                every run of a folder against MuJoCo

Names are imported on first use, so ``import pipeline`` stays light (no torch until it is needed).
"""

from __future__ import annotations

import importlib
from typing import Any

from pipeline.codepaths import pin

__version__ = "0.1.0"

pin()  # before torch's or numpy's first product: one code path per library wherever it allows (pipeline.codepaths)

_API = {
    "Model": "pipeline.sim.models", "ModelError": "pipeline.sim.models", "load": "pipeline.sim.models",
    "model_names": "pipeline.sim.models",
    "Dataset": "pipeline.data.dataset", "DatasetError": "pipeline.data.dataset",
    "DataConfig": "pipeline.sim.plan", "TrainConfig": "pipeline.training.config",
    "States": "pipeline.api", "Run": "pipeline.api", "generate": "pipeline.api", "load_states": "pipeline.api",
    "train": "pipeline.api", "load_run": "pipeline.api", "evaluate": "pipeline.api",
}
__all__ = sorted(_API)


def __getattr__(name: str) -> Any:
    if name not in _API:
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
