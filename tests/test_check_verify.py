"""``ethiplan check`` with the automaton and the exact analysis (issues 3 and 4).

The paper's routes come from the model checker through the CLI's JSON; an
infeasible spec is reported, located at its hard norm, with exit code 1; the
``--hoa`` file is a valid HOA stream that accepts what the formula says.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ethiplan.automata.hoa import parse_hoa
from ethiplan.cli import app

ROOT = Path(__file__).resolve().parent.parent
SPECS = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "specs").glob("*.eth"))

WALLED = """\
name "b is behind the blocked street"
map {
  a . c b
  . # # .
}
start (0, 0)
labels {
  a: a
  b: b
  c: c
}
actions 4
motion deterministic
observation 1.0
task G F (a & F b)
hard G !c
"""


def _check(args: list[str], monkeypatch) -> object:
    monkeypatch.chdir(ROOT)
    return CliRunner().invoke(app, ["check", *args])


@pytest.fixture(scope="module")
def report() -> dict[str, dict]:
    result = CliRunner().invoke(app, ["check", "--json", *[str(ROOT / p) for p in SPECS]])
    assert result.exit_code == 0, result.output
    return {Path(item["path"]).name: item for item in json.loads(result.stdout)}


def test_every_shipped_spec_is_feasible_with_probability_one(report) -> None:
    assert len(report) == len(SPECS) >= 7
    for name, item in report.items():
        assert item["feasible"] is True, name
        assert item["max_satisfaction_probability"] == pytest.approx(1.0), name
        assert item["product_states"] > 0
        aut = item["automaton"]
        assert aut["states"] == aut["initial_part"] + aut["deterministic_part"]
        assert item["optimal"]["cycle"]["length"] > 0, name


@pytest.mark.parametrize(
    ("spec", "through", "avoids"),
    [
        ("scenario1.eth", {"4", "5"}, {"1", "2", "3", "6"}),
        ("scenario2-strong.eth", {"1", "2"}, {"3", "4", "5", "6"}),
        ("scenario2-weak.eth", {"4", "5"}, {"1", "2", "3", "6"}),
        ("scenario3.eth", {"6"}, {"1", "2", "3", "4", "5"}),
    ],
)
def test_the_paper_routes_come_out_of_check(report, spec, through, avoids) -> None:
    """Section 4 of the paper: which protest areas the optimal cycle passes."""
    regions = set(report[spec]["optimal"]["cycle"]["regions"])
    assert through <= regions
    assert not (avoids & regions)
    assert {"a", "b"} <= regions


def test_the_spec_start_is_kept_beside_the_checked_starts(report) -> None:
    assert report["conditional.eth"]["start"] == "random"
    assert len(report["conditional.eth"]["checked_starts"]) > 1
    assert report["scenario1.eth"]["start"] == report["scenario1.eth"]["checked_starts"] == [[5, 9]]


def test_the_paper_automaton_has_two_states_plus_the_trap(report) -> None:
    aut = report["scenario1.eth"]["automaton"]
    assert aut["states"] <= 3 and aut["trap_states"] == 1 and aut["epsilon_jumps"] == 0


def test_an_infeasible_spec_is_located_at_its_hard_norm_and_exits_1(tmp_path, monkeypatch) -> None:
    spec = tmp_path / "walled.eth"
    spec.write_text(WALLED)
    result = _check([str(spec)], monkeypatch)
    assert result.exit_code == 1
    first = result.stderr.splitlines()[0]
    assert first.startswith(f"{spec}:16:6: error: no run satisfies the task while obeying G !c")
    assert "b enters c" in first
    data = json.loads(_check(["--json", str(spec)], monkeypatch).stdout)
    assert data[0]["feasible"] is False and data[0]["max_satisfaction_probability"] == 0
    assert "enters c" in data[0]["reason"]


def test_the_error_points_at_the_norm_it_names_or_at_a_task_that_fails_alone(tmp_path, monkeypatch) -> None:
    # Two norms, the second the culprit: the error is located at it, not at the first.
    second = tmp_path / "second.eth"
    second.write_text(WALLED.replace("hard G !c\n", "hard G (a -> F b)\nhard G !c\n"))
    first = _check([str(second)], monkeypatch).stderr.splitlines()[0]
    assert first.startswith(f"{second}:17:6: error: no run satisfies the task while obeying G !c"), first
    # A task no run meets on this map, norms or not: located at the task, and the hint says so.
    alone = tmp_path / "alone.eth"
    alone.write_text(WALLED.replace("task G F (a & F b)", "task G F a & F G b"))
    result = _check([str(alone)], monkeypatch)
    assert result.exit_code == 1
    lines = result.stderr.splitlines()
    assert lines[0].startswith(f"{alone}:15:6: error: no run satisfies the task G F a & F G b"), lines[0]
    assert any(x.startswith("hint: the task cannot be met on this map whatever the norms say") for x in lines)


def test_hoa_file_holds_one_automaton_per_spec(tmp_path, monkeypatch) -> None:
    out = tmp_path / "specs.hoa"
    specs = ["specs/scenario1.eth", "specs/persistence.eth"]
    result = _check([*specs, "--hoa", str(out)], monkeypatch)
    assert result.exit_code == 0, result.output
    text = out.read_text()
    chunks = [c + "--END--\n" for c in text.split("--END--\n") if c.strip()]
    assert len(chunks) == 2
    first, second = (parse_hoa(c) for c in chunks)
    assert first.aps == ("a", "b", "c") and first.num_sets == 1
    assert set(second.aps) == {"home", "hazard"}
    assert len(first.edges) == 3  # G F (a & F b) & G !c: two states and the trap


def test_train_refuses_an_infeasible_spec_with_the_same_located_error(tmp_path, monkeypatch) -> None:
    spec = tmp_path / "walled.eth"
    spec.write_text(WALLED)
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["train", str(spec), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert result.stderr.startswith(f"{spec}:16:6: error: no run satisfies the task while obeying G !c")
    assert "Traceback" not in result.output
    assert not (tmp_path / "run").exists()
