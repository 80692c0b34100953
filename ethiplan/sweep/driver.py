"""The sweep's driver: one Ray task per run, records appended as results come back (:func:`run_sweep`).

As Ray's own examples do: every run is a task (:func:`run_task`) with its
resources declared (``num_cpus``, ``num_gpus``); its record comes back
through the object store, so the driver never reads a worker's disk; the
driver alone appends to ``results.jsonl``, one line per run as it ends.

Faults:

* a run that raises comes back as a ``failed`` record with the error's
  message (the task catches it; Ray does not retry it), and the sweep goes on;
* a worker process that dies (killed, out of memory, its node gone) is
  retried once (``max_retries=1``), then recorded as ``lost``;
* Ctrl-C (KeyboardInterrupt) cancels the tasks still queued or running and
  keeps every record written; ``--resume`` then runs only what has no
  ``finished`` record, so an interrupted sweep loses at most the runs in flight.

Without an address, :func:`connect` starts Ray inside this process with this
machine's CPUs (no server to set up); with one, it joins that cluster, whose
workers must import the same ethiplan and write the run folders to storage
the user shares between the nodes (``--out``). ``sequential=True`` runs the
same tasks one after another in this process, without Ray (the baseline of
``docs/bench-sweep.md``, and the benchmarks' path).

ray is imported only inside the functions that use it.
"""

from __future__ import annotations

import math
import os
import socket
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ethiplan.errors import EthiplanError
from ethiplan.sweep.plan import PlannedRun, SweepError
from ethiplan.sweep.records import RESULTS, SUMMARY, append_record, latest, read_records, repair
from ethiplan.sweep.run import clean, run_one
from ethiplan.sweep.summary import Group, summarise, write_csv

POLL_SECONDS = 0.25
"""How often the driver wakes while it waits for results (progress ticks, Ctrl-C)."""

LOST_ERRORS = ("WorkerCrashedError", "OutOfMemoryError", "NodeDiedError", "ObjectLostError",
               "LocalRayletDiedError", "OwnerDiedError")
"""Ray's errors for a task whose process or node went away (after its retry): the run is ``lost``."""


@dataclass(frozen=True)
class SweepEvent:
    """A progress report of :func:`run_sweep`: after start-up, after each record, and every poll.

    Attributes:
        kind: ``"start"`` (Ray is up, the runs are submitted), ``"record"`` (``record`` just
            came back) or ``"tick"``.
        total: runs this invocation submits (the plan less the runs skipped on resume).
        done, failed, lost: records of this invocation so far (``done`` counts all three kinds).
        running: runs in flight (at most the cluster's capacity at the runs' resources).
        elapsed: seconds since the runs were submitted.
        record: the record of a ``"record"`` event.
        backend, cpus, startup: where the runs go (``"ray"`` or ``"sequential"``), the CPUs they
            may use, and the seconds it took to start or join Ray.
        skipped: planned runs not submitted, as they have a ``finished`` record (``resume``).
    """

    kind: str
    total: int
    done: int
    running: int
    failed: int
    lost: int
    elapsed: float
    record: dict | None = None
    backend: str = "ray"
    cpus: float = 1.0
    startup: float = 0.0
    skipped: int = 0


@dataclass
class SweepResult:
    """What :func:`run_sweep` returns.

    Attributes:
        out: the sweep's folder.
        records: the latest record of every run recorded in ``results.jsonl`` (earlier sweeps' too).
        new: the records this invocation wrote, in the order they came back.
        skipped: planned runs that already had a ``finished`` record (``resume``).
        interrupted: Ctrl-C ended the sweep early; ``pending`` lists the runs without a record.
        groups: the summary (:func:`ethiplan.sweep.summary.summarise` of ``records``).
        backend: ``"ray"`` or ``"sequential"``; ``address``: the cluster (None: started here).
        cpus: the CPUs the runs could use (the cluster's, or 1 sequentially).
        startup_seconds: connecting to (or starting) Ray.
        wall_seconds: from submitting the runs to the last record.
    """

    out: Path
    records: dict[str, dict]
    new: list[dict]
    skipped: int
    interrupted: bool
    groups: list[Group]
    backend: str
    address: str | None
    cpus: float
    startup_seconds: float
    wall_seconds: float
    pending: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The ``--json`` summary: the groups, and where the records are."""
        return clean({
            "out": str(self.out), "results": str(self.out / RESULTS), "summary_csv": str(self.out / SUMMARY),
            "backend": self.backend, "address": self.address, "cpus": self.cpus,
            "runs": len(self.records), "new": len(self.new), "skipped": self.skipped,
            "interrupted": self.interrupted, "pending": self.pending,
            "startup_seconds": self.startup_seconds, "wall_seconds": self.wall_seconds,
            "groups": [g.to_dict() for g in self.groups],
        })


def _error_record(run: PlannedRun, status: str, message: str, detail: str | None = None) -> dict:
    return {"spec": run.spec_path, "spec_name": run.spec_name, "seed": run.seed, "status": status,
            "error": message, "traceback": detail, "overrides": run.overrides, "options": None, "train": None,
            "eval": None, "host": socket.gethostname(), "pid": os.getpid()}


def _finish(run: PlannedRun, body: dict, folder: Path) -> dict:
    """``body`` with the run's identity: its id, grid point, the sweep's overrides and the spec's hash."""
    return clean({"id": run.id, "point": run.point, "grid": run.grid, "sweep_overrides": run.overrides,
                  "spec_sha": run.spec_sha, **body, "folder": str(folder)})


def run_task(run: PlannedRun, folder: str, eval_episodes: int, run_options: dict[str, Any]) -> dict:
    """One run as a task: :func:`~ethiplan.sweep.run.run_one`'s record, or a ``failed`` one if it raises.

    ``run_options`` are execution options (``threads``) the run's own overrides may replace.
    """
    try:
        body = run_one(run.spec_path, run.seed, {**run_options, **run.overrides}, folder, eval_episodes,
                       spec_source=run.spec_source)
    except Exception as err:  # noqa: BLE001 -- a run's failure is data for its record, not the sweep's end
        message = str(err) if isinstance(err, EthiplanError) else f"{type(err).__name__}: {err}"
        body = _error_record(run, "failed", message, "".join(traceback.format_exc(limit=-8)))
    return _finish(run, body, Path(folder))


def _quiet_ray_environment() -> dict[str, str]:
    """Environment settings for an embedded Ray: no usage-stats notice or upload."""
    return {"RAY_USAGE_STATS_ENABLED": "0"}


@contextmanager
def _environment(values: dict[str, str]):
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def import_ray():
    """The ``ray`` module, or a :class:`SweepError` saying how to install it."""
    for key, value in _quiet_ray_environment().items():
        os.environ.setdefault(key, value)  # read when ray is imported, so set before
    try:
        import ray
    except ImportError:
        raise SweepError("ethiplan sweep needs Ray: pip install 'ethiplan[sweep]' (or pip install ray), "
                         "or run the sweep without Ray with --sequential") from None
    return ray


def connect(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Start Ray here (``address`` None) or join the cluster at ``address``; True if this call started it.

    A Ray already initialised in this process is used as it is. An embedded
    Ray gets ``num_cpus`` (default: this machine's CPUs), no dashboard, and
    the workers import the same ethiplan as this process.

    Raises:
        SweepError: Ray is missing, or the cluster cannot be reached.
    """
    import logging

    ray = import_ray()
    if ray.is_initialized():
        return False
    quiet = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR,
             "configure_logging": True}
    if address is None:
        import ethiplan

        root = str(Path(ethiplan.__file__).resolve().parent.parent)
        paths = [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and p != root]
        # The workers are this machine's processes: make them import this ethiplan, not another install.
        # address="local": a new Ray of its own, even where `ray start` left a cluster running.
        with _environment({"PYTHONPATH": os.pathsep.join(paths)}):
            try:
                ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, **quiet)
            except (ConnectionError, RuntimeError, OSError, ValueError) as err:
                raise SweepError(f"cannot start Ray on this machine ({str(err).splitlines()[0]}); run the sweep "
                                 "without Ray with --sequential") from None
        return True
    quiet.pop("include_dashboard")
    try:
        ray.init(address=address, **quiet)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise SweepError(f"--address {address}: cannot join the Ray cluster ({str(err).splitlines()[0]}); "
                         "start one with `ray start --head`, or leave --address out to run on this machine") from None
    return True


def _capacity(ray, cpus_per_run: float, gpus_per_run: float) -> tuple[float, int]:
    """The cluster's CPUs, and how many runs fit at once; a run that fits no node is refused."""
    total = ray.cluster_resources()
    cpus, gpus = float(total.get("CPU", 0)), float(total.get("GPU", 0))
    if cpus_per_run > cpus or gpus_per_run > gpus:
        raise SweepError(f"each run asks for {cpus_per_run:g} CPU(s) and {gpus_per_run:g} GPU(s), but the cluster "
                         f"has {cpus:g} CPU(s) and {gpus:g} GPU(s) in all; lower --cpus-per-run/--gpus-per-run")
    slots = math.floor(cpus / cpus_per_run) if cpus_per_run > 0 else 10**9
    if gpus_per_run > 0:
        slots = min(slots, math.floor(gpus / gpus_per_run))
    return cpus, max(1, slots)


def _todo(runs: list[PlannedRun], out: Path, resume: bool) -> tuple[list[PlannedRun], int]:
    """The runs still to do, after checking ``out``'s records against the plan."""
    results = out / RESULTS
    if not resume:
        if read_records(results):
            raise SweepError(f"{out} already holds a sweep ({results}); add --resume to finish it, or choose "
                             "another --out")
        return list(runs), 0
    repair(results)
    done = latest(read_records(results))
    todo, skipped = [], 0
    for run in runs:
        record = done.get(run.id)
        if record is None or record["status"] != "finished":
            todo.append(run)
            continue
        if record.get("spec_sha") != run.spec_sha:
            raise SweepError(f"{out}: run {run.id} was trained on another text of {run.spec_path}; finish the "
                             "sweep with the spec it started with, or choose another --out")
        if record.get("sweep_overrides") != clean(run.overrides):
            raise SweepError(f"{out}: run {run.id} was trained with other options ({record.get('sweep_overrides')}, "
                             f"now {clean(run.overrides)}); resume with the same --set, or choose another --out")
        skipped += 1
    return todo, skipped


def run_sweep(runs: list[PlannedRun], out: str | Path, *, address: str | None = None, num_cpus: int | None = None,
              cpus_per_run: float = 1.0, gpus_per_run: float = 0.0, eval_episodes: int = 100,
              resume: bool = False, sequential: bool = False,
              progress: Callable[[SweepEvent], None] | None = None) -> SweepResult:
    """Run ``runs`` (:func:`~ethiplan.sweep.plan.plan_runs`) and record them under ``out``.

    Writes ``out/results.jsonl`` (one record per run as it ends),
    ``out/runs/<id>/`` (the workers' run folders) and ``out/summary.csv``
    (rewritten at the end, also after Ctrl-C). ``progress`` gets a
    :class:`SweepEvent` at the start, after each record and every
    :data:`POLL_SECONDS`; an exception it raises ends the sweep as Ctrl-C does.

    Args:
        address: a Ray cluster (``auto``, ``HOST:PORT``, ``ray://...``); None starts Ray here.
        num_cpus: the CPUs of an embedded Ray (default: this machine's).
        cpus_per_run, gpus_per_run: each run's Ray resources; a run gets ``max(1, int(cpus_per_run))``
            torch threads unless its options set ``threads``.
        eval_episodes: greedy episodes of each run's final evaluation.
        resume: skip the runs with a ``finished`` record (else ``out`` must hold no records).
        sequential: run in this process, one after another, without Ray.

    Raises:
        SweepError: ``out`` holds another sweep, Ray is missing or unreachable, or a run fits no node.
    """
    if cpus_per_run < 0 or gpus_per_run < 0:
        raise SweepError("--cpus-per-run and --gpus-per-run must not be negative")
    if eval_episodes < 0:
        raise SweepError("--eval-episodes must not be negative")
    out = Path(out).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"{out}: cannot create the sweep folder: {exc.strerror or exc}") from None
    todo, skipped = _todo(runs, out, resume)
    results = out / RESULTS
    run_options = {"threads": max(1, int(cpus_per_run))}
    new: list[dict] = []
    pending_ids: list[str] = []
    interrupted = False
    started_ray = False
    ray = None
    t_connect = time.perf_counter()
    try:
        if sequential or not todo:
            backend, cpus, slots = "sequential", 1.0, 1
        else:
            backend = "ray"
            ray = import_ray()
            started_ray = connect(address, num_cpus)
            cpus, slots = _capacity(ray, cpus_per_run, gpus_per_run)
        startup = time.perf_counter() - t_connect
        t0 = time.perf_counter()
        counts = {"failed": 0, "lost": 0}

        def event(kind: str, running: int, record: dict | None = None) -> None:
            if record is not None:
                new.append(record)
                if record["status"] in counts:
                    counts[record["status"]] += 1
            if progress is not None:
                progress(SweepEvent(kind, len(todo), len(new), running, counts["failed"], counts["lost"],
                                    time.perf_counter() - t0, record, backend, cpus, startup, skipped))

        def keep(record: dict) -> None:
            append_record(results, record)

        try:
            if backend == "sequential":
                event("start", 0)
                for i, run in enumerate(todo):
                    pending_ids = [r.id for r in todo[i:]]
                    event("tick", 1)
                    record = run_task(run, str(run.folder(out)), eval_episodes, run_options)
                    keep(record)
                    event("record", 1 if i + 1 < len(todo) else 0, record)
                pending_ids = []
            else:
                task = ray.remote(run_task).options(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=1,
                                                    retry_exceptions=False, name="ethiplan-run")
                refs = {task.remote(run, str(run.folder(out)), eval_episodes, run_options): run for run in todo}
                pending_ids = [r.id for r in todo]
                event("start", min(len(refs), slots))
                try:
                    while refs:
                        ready, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_SECONDS)
                        for ref in ready:
                            run = refs.pop(ref)
                            record = _collect(ray, ref, run, out)
                            keep(record)
                            pending_ids.remove(run.id)
                            event("record", min(len(refs), slots), record)
                        if not ready:
                            event("tick", min(len(refs), slots))
                except BaseException:
                    for ref in refs:
                        ray.cancel(ref, force=True)
                    # Wait (briefly) for the killed workers to be gone: a worker still writing its run
                    # folder would hold that folder's lock when a --resume starts the run again.
                    if refs:
                        ray.wait(list(refs), num_returns=len(refs), timeout=10)
                    raise
        except KeyboardInterrupt:
            interrupted = True
        wall = time.perf_counter() - t0
    finally:
        if started_ray and ray is not None:
            ray.shutdown()
    everything = latest(read_records(results))
    groups = summarise(everything)
    write_csv(out / SUMMARY, groups)
    return SweepResult(out, everything, new, skipped, interrupted, groups, backend,
                       address if backend == "ray" else None, cpus, startup, wall, pending_ids)


def _collect(ray, ref, run: PlannedRun, out: Path) -> dict:
    """The record behind ``ref``: the task's own, or a ``lost``/``failed`` one made from Ray's error."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:  # only if the task wrapper itself broke
        message = str(err).strip().splitlines()[-1] if str(err).strip() else type(err).__name__
        return _finish(run, _error_record(run, "failed", message), run.folder(out))
    except ray.exceptions.RayError as err:
        name = type(err).__name__
        why = "its worker died twice (killed or out of memory), after Ray's one retry" \
            if name in LOST_ERRORS else "Ray lost it"
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        return _finish(run, _error_record(run, "lost", f"{why}: {name}: {first}"[:2000]), run.folder(out))
