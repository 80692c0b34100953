"""Many runs at once, on this machine or a Ray cluster (``ethiplan sweep``).

* :mod:`~ethiplan.sweep.plan`: the runs (specs x option-grid points x seeds), named and checked;
* :mod:`~ethiplan.sweep.run`: one run, train then evaluate, as one record (:func:`run_one`);
* :mod:`~ethiplan.sweep.driver`: one Ray task per run, faults, Ctrl-C and resume (:func:`run_sweep`);
* :mod:`~ethiplan.sweep.records`: ``results.jsonl``, appended atomically by the driver;
* :mod:`~ethiplan.sweep.summary`: the groups of ``summary.csv`` (solved k/n, medians, evaluations).

Importing this package imports neither torch nor ray.
"""

from ethiplan.sweep.plan import PlannedRun, SweepError, parse_grid, parse_seeds, parse_sets, plan_runs

__all__ = ["PlannedRun", "SweepError", "parse_grid", "parse_seeds", "parse_sets", "plan_runs"]
