"""A run's whole life, for every kind: the options every kind shares (``options``), the prior MJCF resolved once
(``prior``), the one writer of a run folder and the run's key (``writer``), its checkpoints (``checkpoint``) and
curves (``curves``), a MuJoCo-backed model's validation (``validation``), the interface every kind of model
implements and the registry's type (``kind``), a torch learner's predictions as arrays (``predictions``), the start
estimated from observations (``estimate``) and a folder of runs with its dataset and loaded models (``folder``).
run.json's record is ``pipeline.records.run``."""
