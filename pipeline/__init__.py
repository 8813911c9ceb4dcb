"""tendon-finger: MuJoCo ground truth and Hamiltonian learning for tendon-driven fingers."""

from pipeline.sim.models import Model, ModelError, load, model_names

__all__ = ["Model", "ModelError", "load", "model_names"]
__version__ = "0.1.0"
