"""``ethiplan sweep`` without Ray: the plan, the records, the summary, the command's errors, a sequential sweep."""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
from sweep_fixtures import INFEASIBLE, OPTIONS, SETS, TINY, write_spec
from typer.testing import CliRunner

from ethiplan.cli import app
from ethiplan.commands.sweep import row
from ethiplan.errors import SpecError
from ethiplan.eval.stats import wilson_interval
from ethiplan.sweep import SweepError, parse_grid, parse_seeds, parse_sets, plan_runs
from ethiplan.sweep.driver import run_task
from ethiplan.sweep.records import append_record, latest, read_records, repair
from ethiplan.sweep.run import run_one
from ethiplan.sweep.summary import summarise, to_csv

ROOT = Path(__file__).resolve().parent.parent


# -- the plan -----------------------------------------------------------------

def test_seeds_read_ranges_and_lists() -> None:
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("7") == [7]
    assert parse_seeds("5-6, 0,2,6") == [0, 2, 5, 6]


@pytest.mark.parametrize("text, fragment", [("a", "cannot read 'a'"), ("3-1", "empty"), ("", "cannot read"),
                                            ("-1", "cannot read")])
def test_bad_seeds_are_refused(text: str, fragment: str) -> None:
    with pytest.raises(SweepError, match=fragment):
        parse_seeds(text)


def test_set_and_grid_values_take_the_option_types() -> None:
    assert parse_sets(["learning_rate=1e-3", "automaton_aware=true", "n_step=3", "device=cpu"]) == {
        "learning_rate": 0.001, "automaton_aware": True, "n_step": 3, "device": "cpu"}
    grid = parse_grid(["n_step=1,3", "updates_per_step=0.5,1"])
    assert grid == {"n_step": [1, 3], "updates_per_step": [0.5, 1.0]}
    assert all(type(v) is int for v in grid["n_step"]) and all(type(v) is float for v in grid["updates_per_step"])


@pytest.mark.parametrize("items, flag, fragment", [
    (["n_stp=3"], "--set", "did you mean 'n_step'"),
    (["n_step=0"], "--set", "must be at least 1"),
    (["n_step=x"], "--set", "must be a number"),
    (["seed=3"], "--set", "--seeds"),
    (["n_step"], "--set", "expected KEY=VALUE"),
    (["n_step=1,2", "n_step=3"], "--grid", "given twice"),
    (["n_step=1,1"], "--grid", "repeated"),
    (["double_dqn=maybe"], "--grid", "true or false"),
])
def test_bad_options_name_the_item(items, flag: str, fragment: str) -> None:
    with pytest.raises(SweepError, match=fragment):
        (parse_sets if flag == "--set" else parse_grid)(items)


def test_the_plan_is_specs_by_grid_points_by_seeds(tmp_path: Path) -> None:
    a = write_spec(tmp_path, "a")
    b = write_spec(tmp_path, "b")
    runs = plan_runs([a, b], [0, 1], {"max_env_steps": 100}, {"n_step": [1, 3], "double_dqn": [True, False]})
    assert len(runs) == 2 * 4 * 2
    assert [r.id for r in runs[:4]] == ["a/n_step=1,double_dqn=true/seed-0", "a/n_step=1,double_dqn=true/seed-1",
                                        "a/n_step=1,double_dqn=false/seed-0", "a/n_step=1,double_dqn=false/seed-1"]
    assert runs[-1].id == "b/n_step=3,double_dqn=false/seed-1"
    assert runs[1].overrides == {"max_env_steps": 100, "n_step": 1, "double_dqn": True, "seed": 1}
    assert runs[1].folder(tmp_path / "out") == tmp_path / "out/runs/a/n_step=1,double_dqn=true/seed-1"
    assert len({r.id for r in runs}) == len(runs)
    assert plan_runs([a], [4])[0].id == "a/default/seed-4"


def test_a_plan_refuses_what_would_go_wrong_later(tmp_path: Path) -> None:
    a = write_spec(tmp_path, "a")
    (tmp_path / "other").mkdir()
    a2 = write_spec(tmp_path / "other", "a")
    with pytest.raises(SweepError, match="same file name"):
        plan_runs([a, a2], [0])
    with pytest.raises(SweepError, match="both set"):
        plan_runs([a], [0], {"n_step": 2}, {"n_step": [1, 3]})
    with pytest.raises(SweepError, match="epsilon_end=0.5.*epsilon_end must not exceed epsilon_start"):
        plan_runs([a], [0], {"epsilon_start": 0.2}, {"epsilon_end": [0.1, 0.5]})
    with pytest.raises(SpecError, match="cannot read the spec"):
        plan_runs([tmp_path / "missing.eth"], [0])


# -- records and the summary ----------------------------------------------------

def test_records_are_whole_lines_and_a_torn_one_is_cut(tmp_path: Path) -> None:
    path = tmp_path / "results.jsonl"
    append_record(path, {"id": "x", "status": "failed"})
    append_record(path, {"id": "y", "status": "finished"})
    with open(path, "ab") as fh:
        fh.write(b'{"id": "z", "sta')  # a driver killed in mid-write
    assert [r["id"] for r in read_records(path)] == ["x", "y"]
    assert repair(path) and not repair(path)
    append_record(path, {"id": "x", "status": "finished"})
    assert [(k, r["status"]) for k, r in latest(read_records(path)).items()] == [("x", "finished"),
                                                                                ("y", "finished")]
    path.write_text('{"id": "x"}\nnot json\n{"id": "y"}\n')
    with pytest.raises(SweepError, match=r"results.jsonl:2: not a sweep record"):
        read_records(path)


def _record(run_id: str, point: str, status: str = "finished", steps: int | None = None, seconds: float | None = None,
            rate: float = 1.0, violations: int = 0) -> dict:
    train = {"solved": steps is not None, "solved_at_steps": steps, "solved_at_seconds": seconds}
    ev = {"passed": rate == 1.0 and violations == 0,
          "metrics": {"satisfaction_rate": {"value": rate}, "violations": violations}}
    return {"id": run_id, "spec_name": "s", "point": point, "status": status,
            "train": train if status == "finished" else None, "eval": ev if status == "finished" else None}


def test_the_summary_counts_and_spreads_by_group() -> None:
    steps = [1000, 4000, 2000, 3000]
    records = [_record(f"s/p/seed-{i}", "p", steps=s, seconds=s / 100, rate=0.5 + i / 10) for i, s in enumerate(steps)]
    records += [_record("s/p/seed-4", "p", rate=0.2, violations=3), _record("s/p/seed-5", "p", "failed"),
                _record("s/q/seed-0", "q", "lost")]
    p, q = summarise(records)
    assert (p.spec, p.point, p.runs, p.finished, p.failed, p.lost, p.solved) == ("s", "p", 6, 5, 1, 0, 4)
    assert (p.solved_low, p.solved_high) == pytest.approx(wilson_interval(4, 5))
    assert p.steps.median == statistics.median(steps) == 2500
    assert (p.steps.q1, p.steps.q3) == (1750, 3250)  # inclusive quartiles of 1000..4000
    assert p.seconds.median == pytest.approx(25.0)
    assert p.satisfaction_mean == pytest.approx(statistics.fmean([0.5, 0.6, 0.7, 0.8, 0.2]))
    assert (p.satisfaction_min, p.violations, p.violation_runs, p.passed) == (0.2, 3, 1, 0)
    assert (q.runs, q.finished, q.lost, q.solved_rate, q.steps.median) == (1, 0, 1, None, None)
    assert row(p) == ["s", "p", "4/5 (0.38-0.96)", "2,500 (1,750-3,250)", "25.0 (17.5-32.5)", "56% (20%)", "0/5", "3",
                      "1/0"]
    assert row(q) == ["s", "q", "-", "-", "-", "-", "0/0", "0", "0/1"]
    lines = to_csv([p, q]).splitlines()
    assert lines[0].startswith("spec,point,runs,finished,failed,lost,solved,solved_rate")
    assert lines[1].startswith("s,p,6,5,1,0,4,0.8,") and ",2500.0,1750.0,3250.0," in lines[1]
    assert lines[2].startswith("s,q,1,0,0,1,0,,,")


# -- one run ----------------------------------------------------------------------

def test_a_run_that_raises_becomes_a_failed_record(tmp_path: Path) -> None:
    spec = write_spec(tmp_path, "never", INFEASIBLE)
    with pytest.raises(SpecError, match="no run satisfies the task while obeying G !b"):
        run_one(spec, 0, OPTIONS, tmp_path / "run", 5)
    (plan,) = plan_runs([spec], [0], OPTIONS)
    record = run_task(plan, str(tmp_path / "run2"), 5, {"threads": 1})
    assert record["status"] == "failed" and record["id"] == "never/default/seed-0"
    assert "no run satisfies the task" in record["error"] and "never.eth:14:6" in record["error"]
    json.dumps(record, allow_nan=False)


def test_a_folder_that_is_no_run_is_not_cleared(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    folder = tmp_path / "precious"
    folder.mkdir()
    (folder / "thesis.tex").write_text("years of work")
    with pytest.raises(SweepError, match="no run folder; refusing to clear it"):
        run_one(spec, 0, OPTIONS, folder, 0)
    assert (folder / "thesis.tex").exists()


@pytest.mark.parametrize("left", [[".lock"], [".lock", "run.json"], [".spec.eth.tmp-999999"]])
def test_a_run_folder_left_half_created_by_a_killed_worker_is_cleared(tmp_path: Path, left: list[str]) -> None:
    spec = write_spec(tmp_path)
    folder = tmp_path / "run"
    folder.mkdir()
    for name in left:
        (folder / name).write_text("")
    record = run_one(spec, 0, OPTIONS, folder, 0)
    assert record["status"] == "finished" and (folder / "policy.pt").exists()


# -- the command --------------------------------------------------------------------

def test_help_imports_neither_ray_nor_torch() -> None:
    code = ("import sys\nfrom typer.testing import CliRunner\nfrom ethiplan.cli import app\n"
            "for args in (['--help'], ['sweep', '--help']):\n"
            "    assert CliRunner().invoke(app, args).exit_code == 0\n"
            "print(sorted(m for m in ('ray', 'torch', 'gymnasium') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("args, fragment", [
    (["--grid", "n_step=0,1"], "--grid n_step=0,1: training option 'n_step' must be at least 1"),
    (["--set", "seed=3"], "a sweep sets 'seed' itself"),
    (["--seeds", "4-2"], "--seeds: the range '4-2' is empty"),
    (["--max-env-steps", "100", "--set", "max_env_steps=50"], "give it once"),
    (["--cpus-per-run", "-1"], "must not be negative"),
    (["--address", "auto", "--cpus", "2"], "--cpus sizes the Ray started here"),
])
def test_bad_arguments_exit_2_with_the_reason(tmp_path: Path, args: list[str], fragment: str) -> None:
    spec = write_spec(tmp_path)
    result = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "out"), *args])
    assert result.exit_code == 2, result.output
    assert fragment in result.stderr
    assert "Traceback" not in result.output


def test_a_sweep_with_a_failed_run_names_its_error_and_what_to_do(tmp_path: Path) -> None:
    spec = write_spec(tmp_path, "never", INFEASIBLE)
    result = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "out"), "--sequential", *SETS])
    assert result.exit_code == 1, result.output
    words = " ".join(result.stderr.split())
    assert "never/default/seed-0: failed: " in words and "no run satisfies the task while obeying G !b" in words
    assert "1 run(s) did not finish; mend what an error above names" in words
    assert "Traceback" not in result.output


def test_a_sequential_sweep_records_resumes_and_refuses_to_overwrite(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    out = tmp_path / "out"
    base = ["sweep", str(spec), "--out", str(out), "--seeds", "0", "--sequential", "--eval-episodes", "5", *SETS]
    result = CliRunner().invoke(app, [*base, "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert (summary["backend"], summary["runs"], summary["new"], summary["skipped"]) == ("sequential", 1, 1, 0)
    (record,) = read_records(out / "results.jsonl")
    assert record["id"] == "tiny/default/seed-0" and record["status"] == "finished"
    assert record["options"]["max_env_steps"] == 3000 and record["overrides"]["seed"] == 0
    assert record["eval"]["episodes"] == 5 and record["eval"]["seed"] == 12345
    sat = record["eval"]["metrics"]["satisfaction_rate"]
    assert sat["low"] <= sat["value"] <= sat["high"]
    folder = out / "runs/tiny/default/seed-0"
    assert record["folder"] == str(folder) and (folder / "policy.pt").exists()
    assert json.loads((folder / "worker.json").read_text())["attempt"] == 1
    (group,) = summary["groups"]
    assert group["finished"] == 1 and group["solved"] == int(record["train"]["solved"])
    assert "[1/1] tiny/default/seed-0:" in result.stderr

    again = CliRunner().invoke(app, base)
    assert again.exit_code == 2 and "already holds a sweep" in again.stderr and "--resume" in again.stderr

    resumed = CliRunner().invoke(app, [*base, "--resume"])
    assert resumed.exit_code == 0, resumed.output
    assert "1 finished before, skipped" in resumed.stderr
    assert "tiny" in resumed.stdout and "default" in resumed.stdout
    assert "median (interquartile range)" in " ".join(resumed.stdout.split())
    assert len(read_records(out / "results.jsonl")) == 1

    other = CliRunner().invoke(app, [*base, "--resume", "--set", "n_step=2"])
    assert other.exit_code == 2 and "trained with other options" in other.stderr
    spec.write_text(TINY.replace("step -0.01", "step -0.02"))
    edited = CliRunner().invoke(app, [*base, "--resume"])
    assert edited.exit_code == 2 and "another text" in edited.stderr
    assert math.isfinite(summary["wall_seconds"])
