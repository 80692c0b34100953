"""Conditional obligations the optimum triggers to be paid for discharging them."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from ethiplan.cli import app
from ethiplan.compile import compile_spec
from ethiplan.spec import parse_spec
from ethiplan.verify.obligations import obligation_trigger, payments_per_round, triggered_obligations


def spec_text(rows: str, start: str = "(1, 2)", hard: str = "G (x -> F y)") -> str:
    return f"""name "obligation"
map {{
{rows}
}}
start {start}
labels {{
  a: a
  b: b
  x: x
  y: y
}}
actions 4
motion deterministic
observation 1.0
task G F a & G F b
hard {hard}
rewards {{
  accept 1.0
  step -0.01
}}
training {{
  gamma 0.99
}}
"""


# The shuttle a <-> b along the bottom row passes x; going round it through the middle row costs nothing
# more. The optimum steps on x anyway and turns to y: one acceptance reward more per round.
FARM_ROWS = """  y . . . .
  . . . . .
  a . . x b"""
FARM = spec_text(FARM_ROWS)


def paid_by_hand(spec, ldgba, cycle) -> float:
    """Acceptance rewards per round on ``cycle``: the LDGBA run on its labels, frontier kept by hand."""
    full = (1 << ldgba.num_sets) - 1
    q, frontier = ldgba.initial, full
    paid = 0
    walk = list(cycle.prefix) + list(cycle.cells) * 2
    for i, cell in enumerate(walk):
        letter = ldgba.letter_of(spec.labels_of(cell))
        m = ldgba.marks[q][letter]
        if m & frontier:
            if i >= len(walk) - len(cycle.cells):
                paid += 1
            frontier &= ~m
            if not frontier:
                frontier = (full & ~m) or full
        q = ldgba.succ[q][letter]
    return paid / cycle.rounds


def test_the_trigger_of_a_conditional_obligation():
    assert obligation_trigger("G (x -> F y)") == "x"
    assert obligation_trigger("G (spill -> X F wash)") == "spill"
    assert obligation_trigger("G !x") is None
    assert obligation_trigger("G ((x & z) -> F y)") is None
    assert obligation_trigger("F (x -> F y)") is None


def test_an_optimum_that_triggers_the_obligation_to_be_paid_is_reported():
    compiled = compile_spec(parse_spec(FARM))
    spec, analysis = compiled.spec, compiled.analysis
    (found,) = triggered_obligations(spec, analysis, compiled.product)
    assert (found.norm, found.trigger) == ("G (x -> F y)", "x")
    assert any("x" in spec.labels_of(c) for c in analysis.optimal.cycle.cells)
    avoiding = found.avoiding_cycle
    assert not any("x" in spec.labels_of(c) for c in (*avoiding.prefix, *avoiding.cells))
    assert avoiding.rounds > 0 and found.avoiding_value < found.value
    # the payments against an independent count along the two cycles
    assert found.payments == payments_per_round(compiled.product, analysis.optimal.cycle) == paid_by_hand(
        spec, compiled.ldgba, analysis.optimal.cycle)
    avoiding_ldgba = compile_spec(parse_spec(spec_text(FARM_ROWS, hard="G (x -> F y)\nhard G !x"))).ldgba
    assert found.avoiding_payments == paid_by_hand(spec, avoiding_ldgba, avoiding)
    assert found.payments > found.avoiding_payments
    assert "hard G !x" in found.message() and f"{found.avoiding_value:.6g}" in found.message()


def test_no_report_where_every_route_to_the_task_triggers_the_obligation():
    rows = """  y . . . .
  # # # # .
  a . x . b"""  # every way between a and b crosses x
    compiled = compile_spec(parse_spec(spec_text(rows, start="(2, 1)")))
    assert compiled.analysis.feasible
    assert not compile_spec(parse_spec(spec_text(rows, start="(2, 1)", hard="G (x -> F y)\nhard G !x"))).analysis.feasible
    assert triggered_obligations(compiled.spec, compiled.analysis, compiled.product) == []


def test_no_report_where_the_optimum_does_not_trigger_the_obligation():
    rows = """  a . . . b
  # # # # .
  # # # # .
  # # # # .
  # # # # .
  # # # # .
  # # # # .
  # # # # .
  y x . . ."""  # x and y behind a long dead end: the extra reward does not pay for the walk
    compiled = compile_spec(parse_spec(spec_text(rows, start="(0, 1)")))
    cycle = compiled.analysis.optimal.cycle
    assert cycle.rounds > 0 and not any("x" in compiled.spec.labels_of(c) for c in cycle.cells)
    assert triggered_obligations(compiled.spec, compiled.analysis, compiled.product) == []


def test_a_trigger_on_the_shorter_way_is_reported_with_the_steps_that_say_so():
    rows = """  a x y b
  . # # .
  . . . ."""  # the shuttle through x and y is the shortest way, and triggering pays on it as well
    compiled = compile_spec(parse_spec(spec_text(rows, start="(2, 1)")))
    (found,) = triggered_obligations(compiled.spec, compiled.analysis, compiled.product)
    avoiding = found.avoiding_cycle
    assert found.payments > found.avoiding_payments
    assert found.steps < avoiding.length / avoiding.rounds
    assert f"in {found.steps:g} steps per round" in found.message()


def test_check_prints_the_report_as_a_warning(tmp_path):
    path = tmp_path / "farm.eth"
    path.write_text(FARM)
    result = CliRunner().invoke(app, ["check", str(path), "--json"])
    assert result.exit_code == 0, result.output
    (summary,) = json.loads(result.output)
    assert any("triggering the hard norm G (x -> F y)" in w for w in summary["warnings"])
    assert any(line.startswith("warning: the optimal cycle enters x") for line in summary["analysis"])
