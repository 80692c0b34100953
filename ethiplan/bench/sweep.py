"""Sweep benchmark: ``ethiplan sweep`` on Ray against the same runs one after another, and Ray's cost per run.

``python -m ethiplan.bench sweep [--quick] [--write]`` (needs ray). Eight short
runs of ``specs/scenario1.eth`` (seeds 0-7, a fixed budget with no early
stop, so every run does the same work), each as a fresh command a user would
type:

* sequential: ``ethiplan sweep ... --sequential`` (the runs one after another
  in one process: the baseline a shell loop over ``ethiplan train`` cannot
  beat, as it pays Python's and torch's start-up once);
* the sweep: ``ethiplan sweep ... --cpus 2`` (Ray started in the command,
  one task per run, two at a time).

Ray's cost per run is measured apart from the training: tasks with the
sweep's resources (one CPU, ``max_retries=1``) that sleep a fixed time and
return a record of a real run, collected one by one with ``ray.wait`` as
the driver does; the cost per run is the wall time per task and slot less
the sleep. A benchmark, not a test: the figures depend on the machine and its load.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPECS = Path(__file__).resolve().parents[2] / "specs"
SPEC = SPECS / "scenario1.eth"
CPUS = 2


def _command(out: Path, seeds: str, steps: int, extra: list[str]) -> tuple[float, dict]:
    """Run ``ethiplan sweep`` as a fresh process; (its wall seconds, its ``--json`` summary)."""
    args = [sys.executable, "-m", "ethiplan.cli", "sweep", str(SPEC), "--seeds", seeds, "--out", str(out),
            "--max-env-steps", str(steps), "--set", "early_stop=false", "--set", "device=cpu",
            "--eval-episodes", "20", "--json", "--plain", *extra]
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
    t0 = time.perf_counter()
    done = subprocess.run(args, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"ethiplan sweep failed ({done.returncode}): {done.stderr[-2000:]}")
    return wall, json.loads(done.stdout)


def _records(out: Path) -> list[dict]:
    from ethiplan.sweep.records import read_records

    return read_records(out / "results.jsonl")


def _ray_overhead(record: dict, tasks: int, sleep: float) -> dict:
    """Seconds per run that Ray adds: scheduling, the record's trip back, the driver's ray.wait."""
    from ethiplan.sweep.driver import connect, import_ray

    ray = import_ray()
    t0 = time.perf_counter()
    connect(None, num_cpus=CPUS)
    startup = time.perf_counter() - t0
    try:
        def task(payload: dict, seconds: float) -> dict:
            time.sleep(seconds)
            return payload

        remote = ray.remote(task).options(num_cpus=1, max_retries=1)
        ray.get([remote.remote(record, 0.0) for _ in range(CPUS)])  # the workers are up
        t0 = time.perf_counter()
        pending = [remote.remote(record, sleep) for _ in range(tasks)]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=0.25)
            for ref in ready:
                ray.get(ref)
        wall = time.perf_counter() - t0
    finally:
        ray.shutdown()
    per_slot = tasks / CPUS
    return {"startup": startup, "wall": wall, "tasks": tasks, "sleep": sleep,
            "per_run": wall / per_slot - sleep, "record_bytes": len(json.dumps(record))}


def _gaps(records: list[dict]) -> list[float]:
    """Idle seconds of each worker between the end of one run and the start of its next (worker clocks)."""
    by_pid: dict[int, list[dict]] = {}
    for r in records:
        by_pid.setdefault(r["pid"], []).append(r)
    gaps = []
    for rs in by_pid.values():
        rs.sort(key=lambda r: r["started"])
        gaps += [b["started"] - a["ended"] for a, b in zip(rs, rs[1:])]
    return gaps


def _measure(runs: int, steps: int, quick: bool, log) -> list[str]:
    """The lines of one measurement: ``runs`` runs of ``steps`` env steps, sequential then on Ray."""
    seeds = f"0-{runs - 1}"
    with tempfile.TemporaryDirectory(prefix="ethiplan-bench-sweep-") as tmp:
        tmp = Path(tmp)
        load_before = os.getloadavg()
        seq_wall, seq = _command(tmp / "sequential", seeds, steps, ["--sequential"])
        ray_wall, par = _command(tmp / "ray", seeds, steps, ["--cpus", str(CPUS)])
        load_after = os.getloadavg()
        seq_records, ray_records = _records(tmp / "sequential"), _records(tmp / "ray")
        overhead = _ray_overhead(ray_records[0], tasks=40 if not quick else 20, sleep=0.5)
    if log is not None:
        log({"sequential": seq, "ray": par, "overhead": overhead})
    seq_train = sum(r["seconds"] for r in seq_records)
    ray_train = sum(r["seconds"] for r in ray_records)
    gaps = _gaps(ray_records)
    ratio = ray_wall / seq_wall
    ratio_warm = par["wall_seconds"] / seq["wall_seconds"]
    lines = [
        f"{runs} runs of `specs/scenario1.eth` (seeds {seeds}, {steps:,d} env steps each with no early stop, "
        f"then a 20-episode evaluation of the saved policy), on {CPUS} CPUs. Each row is one fresh command, timed "
        "from start to exit; the load average of the machine (1, 5, 15 min) was "
        f"{', '.join(f'{x:.1f}' for x in load_before)} before and {', '.join(f'{x:.1f}' for x in load_after)} after "
        f"(it has {os.cpu_count()} cores).",
        "",
        "| command | wall (s) | of which Ray start-up (s) | runs (s, from the first submit) | sum of the runs' own seconds | ratio to sequential |",
        "|---|---:|---:|---:|---:|---:|",
        f"| `ethiplan sweep ... --sequential` | {seq_wall:.1f} | - | {seq['wall_seconds']:.1f} | {seq_train:.1f} | 1.00 |",
        f"| `ethiplan sweep ... --cpus {CPUS}` (Ray, one task per run) | {ray_wall:.1f} | {par['startup_seconds']:.1f} | "
        f"{par['wall_seconds']:.1f} | {ray_train:.1f} | {ratio:.2f} (runs alone: {ratio_warm:.2f}) |",
        "",
        f"Each run took {ray_train / seq_train:.2f}x its sequential time when two ran at once (the sums of the runs' "
        f"own seconds above): on {CPUS} free CPUs that factor is 1, and the sweep would take "
        f"{(par['startup_seconds'] + seq_train / CPUS + (seq_wall - seq['wall_seconds'])) / seq_wall:.2f}x the "
        "sequential time (Ray's start-up, then half the runs' seconds).",
        "",
        f"Ray's cost per run, apart from training: {overhead['tasks']} tasks with the sweep's resources that sleep "
        f"{overhead['sleep']:g} s and return a {overhead['record_bytes'] / 1000:.1f} kB record of a real run, collected "
        f"with `ray.wait` as the driver does, took {overhead['wall']:.2f} s on {CPUS} slots: "
        f"**{overhead['per_run'] * 1000:.0f} ms per run** (scheduling and the record's trip back). In the sweep "
        f"above, a worker waited {max(gaps, default=0.0) * 1000:.0f} ms at most between the end of one run and the "
        f"start of its next ({len(gaps)} hand-overs). Starting Ray itself: {par['startup_seconds']:.1f} s in the "
        f"sweep, {overhead['startup']:.1f} s for the overhead test; it is paid once per sweep.",
    ]
    return lines


def run(quick: bool = False, log=None) -> str:
    """The Markdown section (``docs/bench-sweep.md``); a note instead when ray is not installed."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        return "## Sweeps (`ethiplan sweep`)\n\nNot measured: ray is not installed (`pip install 'ethiplan[sweep]'`)."
    sizes = [(4, 1500)] if quick else [(8, 8000), (8, 40000)]
    lines = ["## Sweeps (`ethiplan sweep`)", ""]
    for runs, steps in sizes:
        lines += [f"### {runs} runs of {steps:,d} env steps", "", *_measure(runs, steps, quick, log), ""]
    lines.append("Reproduce: `python -m ethiplan.bench sweep --write` (`--quick`: 4 runs of 1,500 steps).")
    return "\n".join(lines)
