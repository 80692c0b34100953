"""``ethiplan sweep SPEC...``: many runs (specs x option grid x seeds) on this machine or a Ray cluster.

A thin layer over :mod:`ethiplan.sweep`: plan the runs
(:func:`~ethiplan.sweep.plan.plan_runs`; every value checked before Ray
starts), run them (:func:`~ethiplan.sweep.driver.run_sweep`: one Ray task per
run, or ``--sequential`` in this process), show progress (a rich bar on a
terminal, one line per run otherwise, on stderr) and the summary table (or
``--json``, on stdout).

Exit codes: 0 every run finished; 1 a run failed or was lost (the records
say why); 2 bad arguments, a bad spec or an unusable ``--out``; 130 Ctrl-C
(the finished records are kept; ``--resume`` finishes the sweep). ray and
torch are imported inside the function body only.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from ethiplan.commands.common import fail, stderr, stdout
from ethiplan.errors import EthiplanError


def sweep(
    specs: Annotated[list[Path], typer.Argument(help="The spec files (.eth) to train on.", show_default=False,
                                                metavar="SPEC...")],
    out: Annotated[Path, typer.Option("--out", help="The sweep's folder: results.jsonl, summary.csv and runs/ "
                                                    "(on a cluster: storage every node shares).",
                                      show_default=False)],
    seeds: Annotated[str, typer.Option("--seeds", help="Seeds of each spec and grid point: 0-9, 3 or 0,2,5-7.")] = "0",
    sets: Annotated[Optional[list[str]], typer.Option(
        "--set", metavar="KEY=VALUE", help="A training option for every run, e.g. n_step=3 (repeatable; the "
                      "options of the README's training table and the run options).", show_default=False)] = None,
    grid: Annotated[Optional[list[str]], typer.Option(
        "--grid", metavar="KEY=V1,V2", help="One run per value (KEY=V1,V2,...) (repeatable: the cross product).",
        show_default=False)] = None,
    address: Annotated[Optional[str], typer.Option(
        "--address", help="The Ray cluster to join: auto (the local `ray start` cluster) or HOST:PORT "
                          "(default: start Ray here with this machine's CPUs).", show_default=False)] = None,
    cpus: Annotated[Optional[int], typer.Option(
        "--cpus", help="CPUs of the Ray started here (default: all of this machine's).", show_default=False)] = None,
    cpus_per_run: Annotated[float, typer.Option("--cpus-per-run", help="CPUs Ray reserves for each run "
                                                                       "(also its torch threads).")] = 1.0,
    gpus_per_run: Annotated[float, typer.Option("--gpus-per-run", help="GPUs Ray reserves for each run.")] = 0.0,
    time_limit: Annotated[Optional[float], typer.Option(
        "--time-limit", help="Seconds of training per run (the time_limit option).", show_default=False)] = None,
    max_env_steps: Annotated[Optional[int], typer.Option(
        "--max-env-steps", help="Environment-step budget per run (the max_env_steps option).",
        show_default=False)] = None,
    eval_episodes: Annotated[int, typer.Option(
        "--eval-episodes", help="Greedy episodes of each run's final evaluation of its saved policy "
                                "(0: none).")] = 100,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the sweep in --out: skip the runs it "
                                                          "has finished.")] = False,
    sequential: Annotated[bool, typer.Option("--sequential", help="Run one after another in this process, "
                                                                  "without Ray.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as one JSON object.")] = False,
    plain: Annotated[bool, typer.Option("--plain", help="Plain progress lines instead of the progress bar.")] = False,
) -> None:
    """Train and evaluate every spec x grid point x seed, as Ray tasks, into one table.

    Each run trains as `ethiplan train` does and evaluates its saved policy as
    `ethiplan eval` does; its record (steps and seconds to the optimal cycle,
    the evaluation's rates with 95% intervals, host, versions) is appended to
    OUT/results.jsonl as it ends. The table groups the runs by spec and grid
    point: solved k/n (Wilson interval), median and interquartile range of the
    steps and seconds to solution, satisfaction and violations.
    """
    from ethiplan.sweep.plan import SweepError, parse_grid, parse_seeds, parse_sets, parse_value, plan_runs

    try:
        options = parse_sets(sets or [])
        for key, flag, value in (("time_limit", "--time-limit", time_limit),
                                 ("max_env_steps", "--max-env-steps", max_env_steps)):
            if value is not None:
                if key in options:
                    raise SweepError(f"{flag} and --set {key}=... both set {key}; give it once")
                options[key] = parse_value(key, str(value), flag)
        runs = plan_runs([str(s) for s in specs], parse_seeds(seeds), options, parse_grid(grid or []))
    except EthiplanError as err:
        fail(err, 2)
    for name, value in (("--cpus-per-run", cpus_per_run), ("--gpus-per-run", gpus_per_run)):
        if value < 0:
            fail(f"{name} must not be negative, got {value:g}", 2)
    if cpus is not None and cpus < 1:
        fail(f"--cpus must be at least 1, got {cpus}", 2)
    if eval_episodes < 0:
        fail(f"--eval-episodes must not be negative, got {eval_episodes}", 2)
    if address is not None and cpus is not None:
        fail("--cpus sizes the Ray started here; a cluster (--address) has its own CPUs", 2)

    from ethiplan.sweep.driver import run_sweep

    display = _Progress(live=not plain and stderr.is_terminal)
    try:
        with display:
            result = run_sweep(runs, out, address=address, num_cpus=cpus, cpus_per_run=cpus_per_run,
                               gpus_per_run=gpus_per_run, eval_episodes=eval_episodes, resume=resume,
                               sequential=sequential, progress=display.update)
    except EthiplanError as err:
        fail(err, 2)
    except KeyboardInterrupt:  # before the runs were submitted (starting Ray)
        stderr.print("interrupted before any run started", markup=False, highlight=False)
        raise typer.Exit(code=130) from None
    if as_json:
        typer.echo(json.dumps(result.to_dict()))
    else:
        _table(result)
    if result.interrupted:
        stderr.print(f"interrupted: {len(result.new)} run(s) recorded now, {len(result.pending)} not; "
                     f"the records are in {result.out / 'results.jsonl'}; finish the sweep with the same "
                     "command and --resume", markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(code=130)
    bad = [r for r in result.records.values() if r["status"] != "finished"]
    if bad:
        for r in bad:
            stderr.print(f"{r['id']}: {r['status']}: {r['error']}", markup=False, highlight=False, soft_wrap=True)
        stderr.print(f"{len(bad)} run(s) did not finish; mend what an error above names (a lost run needs "
                     "nothing), then rerun the same command with --resume: the finished runs are not repeated",
                     markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(code=1)


def _fmt(x, spec: str = "{:,.0f}") -> str:
    return "-" if x is None else spec.format(x)


def _spread(s, spec: str = "{:,.0f}") -> str:
    if s.median is None:
        return "-"
    return f"{spec.format(s.median)} ({spec.format(s.q1)}-{spec.format(s.q3)})"


def record_line(e) -> str:
    """One plain progress line for a record event."""
    r = e.record
    head = f"[{e.done}/{e.total}] {r['id']}: "
    if r["status"] != "finished":
        body = f"{r['status'].upper()}: {r['error']}"
    else:
        t = r["train"]
        body = (f"solved at {t['solved_at_steps']:,d} steps ({t['solved_at_seconds']:.1f} s)" if t["solved"]
                else f"not solved ({t['status']}, {t['env_steps']:,d} steps)")
        ev = r.get("eval")
        if ev:
            body += f"; satisfies {ev['metrics']['satisfaction_rate']['value']:.0%}, violations " \
                    f"{ev['metrics']['violations']}"
    left = ""
    if 0 < e.done < e.total:
        left = f", about {e.elapsed / e.done * (e.total - e.done):.0f} s left"
    return (f"{head}{body}  ({e.running} running, {e.failed} failed, {e.lost} lost; {e.elapsed:.0f} s{left})")


class _Progress:
    """Runs done / running / failed: a rich progress bar on a terminal (stderr), one line per run otherwise."""

    def __init__(self, live: bool) -> None:
        self.live, self._bar, self._task = live, None, None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        return False

    def _start(self, e) -> None:
        where = (f"Ray, {e.cpus:g} CPU(s), ready in {e.startup:.1f} s" if e.backend == "ray"
                 else "one after another in this process")
        skipped = f" ({e.skipped} finished before, skipped)" if e.skipped else ""
        stderr.print(f"sweep: {e.total} run(s){skipped}" + (f" on {where}" if e.total else ""), markup=False,
                     highlight=False, soft_wrap=True)
        if self.live and e.total:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
                TimeRemainingColumn

            self._bar = Progress(TextColumn("runs"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[state]}"), TimeElapsedColumn(), TextColumn("left"),
                                 TimeRemainingColumn(), console=stderr, transient=False)
            self._bar.start()
            self._task = self._bar.add_task("runs", total=e.total, state="")

    def update(self, e) -> None:
        if e.kind == "start":
            self._start(e)
        if self._bar is not None:
            self._bar.update(self._task, completed=e.done,
                             state=f"{e.running} running, {e.failed} failed, {e.lost} lost")
            if e.kind == "record" and e.record["status"] != "finished":
                self._bar.console.print(f"{e.record['id']}: {e.record['status']}: {e.record['error']}",
                                        markup=False, highlight=False, soft_wrap=True)
        elif e.kind == "record":
            stderr.print(record_line(e), markup=False, highlight=False, soft_wrap=True)


def row(g) -> list[str]:
    """The table's row of a :class:`~ethiplan.sweep.summary.Group`."""
    solved = "-" if g.solved_rate is None else f"{g.solved}/{g.finished} ({g.solved_low:.2f}-{g.solved_high:.2f})"
    sat = "-" if g.satisfaction_mean is None else f"{g.satisfaction_mean:.0%} ({g.satisfaction_min:.0%})"
    return [g.spec, g.point, solved, _spread(g.steps), _spread(g.seconds, "{:.1f}"), sat, f"{g.passed}/{g.evaluated}",
            f"{g.violations}", f"{g.failed}/{g.lost}"]


def _table(result) -> None:
    from rich.table import Table
    from rich.text import Text

    caption = Text("solved: runs whose greedy policy followed the optimal cycle in training, of the finished ones "
                   "(95% Wilson interval); steps, s: median (interquartile range) over the solved runs; "
                   "satisfies: the saved policies' final evaluation, mean (lowest); passed: every episode "
                   "satisfied, no violation; viol.: hard-norm violations", style="dim")
    table = Table(title=Text(f"sweep {result.out}: {len(result.records)} run(s)"), title_justify="left", caption=caption,
                  caption_justify="left")
    table.add_column("spec", no_wrap=True)
    table.add_column("grid point", overflow="fold")
    for name in ("solved", "steps", "s", "satisfies", "passed", "viol.", "failed/lost"):
        table.add_column(name, justify="right", overflow="fold")
    for g in result.groups:
        spec, point, *values = row(g)
        table.add_row(Text(spec), Text(point), *values)
    stdout.print(table)
    stdout.print(f"records: {result.out / 'results.jsonl'}; summary: {result.out / 'summary.csv'}",
                 markup=False, highlight=False, soft_wrap=True)
