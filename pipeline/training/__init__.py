"""Training and run folders: a run's configuration (``config``), the training loop (``train``),
the checkpoint format (``checkpoint``), a folder of runs with its dataset and loaded learners
(``runs``), a learner's predictions as arrays (``predictions``), TensorBoard curves (``curves``)."""
