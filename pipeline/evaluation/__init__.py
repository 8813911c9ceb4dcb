"""Evaluation: error metrics, the identified parameters, the targets, results as typed records,
the evaluation stage, the report and its figures."""
