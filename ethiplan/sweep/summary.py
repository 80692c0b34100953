"""The summary of a sweep's records, grouped by spec x grid point (``summary.csv``, the table, ``--json``).

Per group (:func:`summarise`):

* ``solved k/n``: of the ``n`` finished runs, the ``k`` whose greedy policy
  followed the optimal cycle during training (the early-stop criterion), with
  a 95% Wilson interval (:func:`ethiplan.eval.stats.wilson_interval`);
* the median and interquartile range (the 25th and 75th percentiles,
  ``statistics.quantiles(method="inclusive")``) of the environment steps and
  seconds of training to that point, over the solved runs;
* the saved policies' final evaluation: the mean and the lowest satisfaction
  rate over the runs, how many runs passed (every episode satisfied the task,
  no violation), and the hard-norm violations in all;
* how many runs failed (raised) or were lost (their worker died twice).

Only the last record of each run counts (:func:`ethiplan.sweep.records.latest`).
"""

from __future__ import annotations

import csv
import io
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass(frozen=True)
class Spread:
    """The median and the interquartile range of some values (all None when there are none)."""

    median: float | None
    q1: float | None
    q3: float | None
    n: int

    @classmethod
    def of(cls, values: list[float]) -> Spread:
        values = sorted(float(v) for v in values)
        if not values:
            return cls(None, None, None, 0)
        if len(values) == 1:
            return cls(values[0], values[0], values[0], 1)
        q1, median, q3 = statistics.quantiles(values, n=4, method="inclusive")
        return cls(median, q1, q3, len(values))


@dataclass(frozen=True)
class Group:
    """The summary of one spec x grid point."""

    spec: str
    point: str
    runs: int
    finished: int
    failed: int
    lost: int
    solved: int
    solved_rate: float | None
    solved_low: float | None
    solved_high: float | None
    steps: Spread
    seconds: Spread
    evaluated: int
    satisfaction_mean: float | None
    satisfaction_min: float | None
    passed: int
    violations: int
    violation_runs: int

    def to_dict(self) -> dict:
        return asdict(self)

    def row(self) -> dict:
        """The flat ``summary.csv`` row."""
        out = {k: v for k, v in asdict(self).items() if k not in ("steps", "seconds")}
        for name in ("steps", "seconds"):
            spread = getattr(self, name)
            out.update({f"{name}_median": spread.median, f"{name}_q1": spread.q1, f"{name}_q3": spread.q3})
        return out


COLUMNS = ("spec", "point", "runs", "finished", "failed", "lost", "solved", "solved_rate", "solved_low",
           "solved_high", "steps_median", "steps_q1", "steps_q3", "seconds_median", "seconds_q1", "seconds_q3",
           "evaluated", "satisfaction_mean", "satisfaction_min", "passed", "violations", "violation_runs")
"""The columns of ``summary.csv``."""


def _group(spec: str, point: str, records: list[dict]) -> Group:
    from ethiplan.eval.stats import wilson_interval

    finished = [r for r in records if r["status"] == "finished"]
    solved = [r for r in finished if r["train"]["solved"]]
    low = high = rate = None
    if finished:
        rate = len(solved) / len(finished)
        low, high = wilson_interval(len(solved), len(finished))
    evals = [r["eval"] for r in finished if r.get("eval")]
    rates = [e["metrics"]["satisfaction_rate"]["value"] for e in evals]
    rates = [x for x in rates if x is not None]
    return Group(
        spec=spec, point=point, runs=len(records), finished=len(finished),
        failed=sum(r["status"] == "failed" for r in records), lost=sum(r["status"] == "lost" for r in records),
        solved=len(solved), solved_rate=rate, solved_low=low, solved_high=high,
        steps=Spread.of([r["train"]["solved_at_steps"] for r in solved]),
        seconds=Spread.of([r["train"]["solved_at_seconds"] for r in solved]),
        evaluated=len(evals),
        satisfaction_mean=statistics.fmean(rates) if rates else None,
        satisfaction_min=min(rates) if rates else None,
        passed=sum(bool(e["passed"]) for e in evals),
        violations=sum(int(e["metrics"]["violations"]) for e in evals),
        violation_runs=sum(int(e["metrics"]["violations"]) > 0 for e in evals),
    )


def summarise(records: dict[str, dict] | list[dict]) -> list[Group]:
    """One :class:`Group` per spec x grid point, in the order the groups first appear.

    ``records``: the latest record of each run (:func:`~ethiplan.sweep.records.latest`),
    or a list of records of distinct runs.
    """
    rows = list(records.values()) if isinstance(records, dict) else list(records)
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["spec_name"], r["point"]), []).append(r)
    return [_group(spec, point, rs) for (spec, point), rs in groups.items()]


def to_csv(groups: list[Group]) -> str:
    """``summary.csv``: one row per group, empty cells for values that do not exist."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for g in groups:
        writer.writerow({k: ("" if v is None else v) for k, v in g.row().items()})
    return buf.getvalue()


def write_csv(path: str | Path, groups: list[Group]) -> None:
    """Write ``summary.csv`` atomically (a reader never sees half a file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(to_csv(groups), encoding="utf-8")
    tmp.replace(path)
