"""Evaluation of policies: rollouts judged against the exact optimum (``ethiplan eval``)."""
