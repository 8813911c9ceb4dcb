"""The fitting: a torch run's configuration (``config``), its splits as tensors (``splits``), how its parameters
and free window starts begin (``start``, ``shooting``), the learning-rate schedule (``schedule``), the training loop
(``train``) and its learning-rate search (``tuning``), a prior MJCF fitted with ``mujoco.sysid`` (``sysid``,
``sysid_config``, ``sysid_parameters``) and the residual on MuJoCo's step (``residual``)."""
