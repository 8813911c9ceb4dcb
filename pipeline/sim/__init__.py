"""MuJoCo facts and simulation: the MJCF models (``mjcf/``), their parameters read back by name,
joint equalities, mechanics (M(q), momenta, energies), excitation, the data plan, the recorded
rollouts, and MuJoCo's own floors for the learners."""
