"""``ethiplan sweep`` on Ray started in this process: records, the summary, faults, Ctrl-C and --resume.

One Ray (2 CPUs) serves the module's in-process sweeps (starting one takes
tens of seconds on a loaded 2-core machine); the Ctrl-C test runs the
command in a child process group, with its own embedded Ray, as a terminal does.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sweep_fixtures import INFEASIBLE, OPTIONS, SETS, write_spec

from ethiplan.sweep import plan_runs
from ethiplan.sweep.driver import connect, run_sweep
from ethiplan.sweep.records import read_records

ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'ethiplan[sweep]')")

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def ray_session():
    assert connect(None, num_cpus=2)  # the embedded start-up of `ethiplan sweep`
    try:
        yield
    finally:
        ray.shutdown()


def test_a_local_sweep_records_every_run_and_summarises_them(tmp_path: Path, ray_session) -> None:
    spec = write_spec(tmp_path)
    runs = plan_runs([spec], [0, 1], OPTIONS, {"n_step": [1, 3]})
    events = []
    result = run_sweep(runs, tmp_path / "out", eval_episodes=5, progress=events.append)
    assert result.backend == "ray" and result.cpus == 2 and not result.interrupted
    records = read_records(tmp_path / "out/results.jsonl")
    assert sorted(r["id"] for r in records) == sorted(r.id for r in runs)
    assert all(r["status"] == "finished" for r in records), [r["error"] for r in records]
    assert {r["versions"]["ray"] for r in records} == {ray.__version__}
    assert {r["pid"] for r in records}.isdisjoint({os.getpid()})  # trained in Ray's workers
    for r in records:
        assert Path(r["folder"], "policy.pt").exists() and r["eval"]["episodes"] == 5
        assert r["options"]["n_step"] == r["grid"]["n_step"] and r["options"]["seed"] == r["seed"]
    assert [e.kind for e in events if e.kind != "tick"] == ["start"] + ["record"] * 4
    assert max(e.running for e in events) == 2
    groups = {g.point: g for g in result.groups}
    assert set(groups) == {"n_step=1", "n_step=3"}
    for point, g in groups.items():
        mine = [r for r in records if r["point"] == point]
        solved = [r["train"] for r in mine if r["train"]["solved"]]
        assert (g.runs, g.finished, g.solved) == (2, 2, len(solved))
        assert g.steps.median == (statistics.median(t["solved_at_steps"] for t in solved) if solved else None)
        assert g.seconds.median == (statistics.median(t["solved_at_seconds"] for t in solved) if solved else None)
        rates = [r["eval"]["metrics"]["satisfaction_rate"]["value"] for r in mine]
        assert g.satisfaction_mean == pytest.approx(statistics.fmean(rates))
    assert sum(g.solved for g in groups.values()) >= 1  # the medians above are of something
    csv_lines = (tmp_path / "out/summary.csv").read_text().splitlines()
    assert len(csv_lines) == 3 and csv_lines[1].startswith("tiny,n_step=1,2,2,0,0,")


class Killer(threading.Thread):
    """SIGKILLs the worker of a run each time it starts, up to ``times`` attempts per run folder."""

    def __init__(self, plan: dict[Path, int]) -> None:
        super().__init__(daemon=True)
        self.plan, self.killed, self.done = plan, [], threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            for folder, times in self.plan.items():
                try:
                    worker = json.loads((folder / "worker.json").read_text())
                except (OSError, ValueError):
                    continue
                if worker["attempt"] <= times and (folder, worker["attempt"]) not in {(f, a) for f, a, _ in self.killed}:
                    assert worker["pid"] != os.getpid()
                    try:
                        os.kill(worker["pid"], signal.SIGKILL)
                    except ProcessLookupError:
                        continue
                    self.killed.append((folder, worker["attempt"], worker["pid"]))
            time.sleep(0.05)


def test_a_failed_run_and_killed_workers_do_not_stop_the_sweep(tmp_path: Path, ray_session) -> None:
    spec = write_spec(tmp_path)
    never = write_spec(tmp_path, "never", INFEASIBLE)
    runs = plan_runs([spec], [0, 1, 2], OPTIONS) + plan_runs([never], [0], OPTIONS)
    out = tmp_path / "out"
    killer = Killer({runs[1].folder(out): 1, runs[2].folder(out): 2})  # seed 1 once, seed 2 on both attempts
    killer.start()
    try:
        result = run_sweep(runs, out, eval_episodes=5)
    finally:
        killer.done.set()
    by_id = {r["id"]: r for r in read_records(out / "results.jsonl")}
    assert len(by_id) == 4
    assert by_id["tiny/default/seed-0"]["status"] == "finished"
    retried = by_id["tiny/default/seed-1"]
    assert retried["status"] == "finished" and retried["attempt"] == 2, retried
    lost = by_id["tiny/default/seed-2"]
    assert lost["status"] == "lost" and "WorkerCrashedError" in lost["error"], lost
    failed = by_id["never/default/seed-0"]
    assert failed["status"] == "failed" and "no run satisfies the task" in failed["error"]
    assert sorted((f.name, a) for f, a, _ in killer.killed) == [("seed-1", 1), ("seed-2", 1), ("seed-2", 2)]
    tiny, never_group = result.groups
    assert (tiny.finished, tiny.lost, tiny.failed, never_group.failed) == (2, 1, 0, 1)


def _check_resume(spec: Path, out: Path, before: list[dict], seeds: int) -> None:
    """--resume after an interruption: only the runs without a record run, the finished ones stay untouched."""
    assert 1 <= len(before) < seeds and all(r["status"] == "finished" for r in before)
    stamps = {r["id"]: Path(r["folder"], "policy.pt").stat().st_mtime_ns for r in before}
    runs = plan_runs([spec], list(range(seeds)), OPTIONS)
    result = run_sweep(runs, out, eval_episodes=5, resume=True)
    assert result.skipped == len(before) and len(result.new) == seeds - len(before)
    assert {r["id"] for r in result.new}.isdisjoint(stamps)
    after = read_records(out / "results.jsonl")
    assert sorted(r["id"] for r in after) == sorted(r.id for r in runs)  # one record each: none ran twice
    assert all(r["status"] == "finished" for r in after), [(r["status"], r.get("error")) for r in after]
    assert {i: Path(result.records[i]["folder"], "policy.pt").stat().st_mtime_ns for i in stamps} == stamps


def test_an_interrupted_driver_keeps_its_records_and_resume_runs_only_the_rest(tmp_path: Path, ray_session) -> None:
    spec = write_spec(tmp_path)
    out = tmp_path / "out"

    def interrupt_after_the_first_record(event) -> None:
        if event.kind == "record":
            raise KeyboardInterrupt

    runs = plan_runs([spec], [0, 1, 2], OPTIONS)
    result = run_sweep(runs, out, eval_episodes=5, progress=interrupt_after_the_first_record)
    assert result.interrupted and len(result.new) == 1
    assert len(result.pending) == 2 and result.new[0]["id"] not in result.pending
    _check_resume(spec, out, read_records(out / "results.jsonl"), 3)


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_records_and_resume_runs_only_the_rest(tmp_path: Path, ray_session) -> None:
    spec = write_spec(tmp_path)
    out = tmp_path / "out"
    results = out / "results.jsonl"
    args = [sys.executable, "-m", "ethiplan.cli", "sweep", str(spec), "--seeds", "0-3", "--out", str(out),
            "--cpus", "2", "--plain", "--eval-episodes", "5", *SETS]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    child = subprocess.Popen(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not (results.exists() and results.read_text().count("\n") >= 1):
            assert child.poll() is None, child.communicate()
            assert time.monotonic() < deadline, "no run finished in 300 s"
            time.sleep(0.1)
        os.killpg(child.pid, signal.SIGINT)  # Ctrl-C on a terminal reaches the whole process group
        stdout, stderr = child.communicate(timeout=120)
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    assert child.returncode == 130, stderr
    assert "interrupted:" in stderr and "--resume" in stderr
    _check_resume(spec, out, read_records(results), 4)
