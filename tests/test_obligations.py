"""Conditional obligations: paid for on their own in one frontier over every set (the optimum
triggers them to be paid), and never with the norms' sets after the task's (the default)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ethiplan.cli import app
from ethiplan.compile import compile_spec
from ethiplan.spec import parse_spec
from ethiplan.verify.obligations import obligation_trigger, payments_per_round, triggered_obligations


def spec_text(rows: str, start: str = "(1, 2)", hard: str = "G (x -> F y)", frontier: str = "all") -> str:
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
  frontier {frontier}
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


def paid_with_norms_after_task(spec, ldgba, cycle) -> float:
    """:func:`paid_by_hand` for ``frontier task``: the round's task sets first, then every norm set
    from the move that ends the task part on; the next round's task sets set aside meanwhile."""
    full = (1 << ldgba.num_sets) - 1
    norms = ldgba.norm_sets
    task = full & ~norms
    q, open_task, owed, next_task = ldgba.initial, task, 0, 0
    paid = 0
    walk = list(cycle.prefix) + list(cycle.cells) * 2
    for i, cell in enumerate(walk):
        letter = ldgba.letter_of(spec.labels_of(cell))
        m = ldgba.marks[q][letter]
        if owed:
            owed &= ~m
        else:
            if m & open_task and i >= len(walk) - len(cycle.cells):
                paid += 1
            open_task &= ~m
            if not open_task:
                next_task, owed = (task & ~m) or task, norms & ~m
        if not owed and not open_task:
            open_task = next_task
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


# -- the norms' sets after the task's (the default) ----------------------------------------


def test_the_default_keeps_the_obligations_sets_apart_and_after_the_task():
    compiled = compile_spec(parse_spec(spec_text(FARM_ROWS, frontier="task")))
    ldgba, product = compiled.ldgba, compiled.product
    assert ldgba.norm_sets and ldgba.norm_sets != (1 << ldgba.num_sets) - 1
    # the same language as the one translation of the whole formula (the frontier all spec's)
    whole = compile_spec(parse_spec(FARM)).ldgba
    assert whole.norm_sets == 0
    from ethiplan.automata.algorithms import accepts_lasso
    from ethiplan.ltl.randltl import random_lasso

    rng = np.random.default_rng(3)
    for _ in range(300):
        prefix, loop = random_lasso(rng, ["a", "b", "x", "y"])
        assert accepts_lasso(ldgba, prefix, loop) == accepts_lasso(whole, prefix, loop)
    # a fresh round opens the task's sets only
    assert product.fresh == (1 << ldgba.num_sets) - 1 & ~ldgba.norm_sets


def test_with_the_norms_after_the_task_the_farm_is_gone():
    compiled = compile_spec(parse_spec(spec_text(FARM_ROWS, frontier="task")))
    spec, analysis = compiled.spec, compiled.analysis
    cycle = analysis.optimal.cycle
    # A loop through x and y may still be optimal (it ties with the shuttle round x here: 12 steps),
    # but it is paid per round what the best route that never enters x is paid.
    avoiding = compile_spec(parse_spec(spec_text(FARM_ROWS, hard="G !x", frontier="task")))
    assert cycle.rounds > 0
    assert payments_per_round(compiled.product, cycle) == payments_per_round(
        avoiding.product, avoiding.analysis.optimal.cycle) == 1
    assert triggered_obligations(spec, analysis, compiled.product) == []
    assert payments_per_round(compiled.product, cycle) == paid_with_norms_after_task(spec, compiled.ldgba, cycle)


@pytest.mark.parametrize("rows", [FARM_ROWS, """  a x y b
  . # # .
  . . . .""", """  y . . . .
  . . . . .
  a . . x b"""], ids=["farm", "shorter-way", "farm-again"])
def test_a_route_that_owes_the_obligation_is_paid_as_the_product_says(rows):
    """Where the optimum does enter x, the product's payments match the hand count of the rule."""
    compiled = compile_spec(parse_spec(spec_text(rows, start="(2, 1)", frontier="task")))
    cycle = compiled.analysis.optimal.cycle
    assert payments_per_round(compiled.product, cycle) == paid_with_norms_after_task(
        compiled.spec, compiled.ldgba, cycle)


def _random_rows(rng: np.random.Generator, h: int, w: int) -> str:
    cells = [(r, c) for r in range(h) for c in range(w)]
    picks = rng.choice(len(cells), size=4, replace=False)
    grid = [["." for _ in range(w)] for _ in range(h)]
    for name, k in zip("abxy", picks):
        r, c = cells[int(k)]
        grid[r][c] = name
    return "\n".join("  " + " ".join(row) for row in grid)


@pytest.mark.parametrize("seed", range(12))
def test_an_obligation_never_adds_value_with_the_norms_after_the_task(seed):
    """Oracle: owing an obligation can only delay rounds, so the optimum with it is worth at most the
    optimum of the task alone, and exactly as much where that optimum never enters x. In one frontier
    over every set the same maps give the obligation's farm (checked on FARM below)."""
    rng = np.random.default_rng(seed)
    rows = _random_rows(rng, int(rng.integers(3, 5)), int(rng.integers(4, 6)))
    start = "(0, 0)" if rows.split("\n")[0].split()[0] == "." else "random"
    with_norm = compile_spec(parse_spec(spec_text(rows, start=start, frontier="task"))).analysis
    alone = compile_spec(parse_spec(spec_text(rows, start=start, hard="G !(x & !x)", frontier="task"))).analysis
    assert with_norm.feasible and alone.feasible
    assert with_norm.optimal.value <= alone.optimal.value + 1e-9
    spec = parse_spec(spec_text(rows, start=start))
    lasso = (*alone.optimal.cycle.prefix, *alone.optimal.cycle.cells)
    if start != "random" and not any("x" in spec.labels_of(c) for c in lasso):
        assert with_norm.optimal.value == pytest.approx(alone.optimal.value, abs=1e-9)


def test_in_one_frontier_the_obligation_adds_value():
    """The contrast of the oracle above: FARM's optimum with the obligation is worth more than without."""
    with_norm = compile_spec(parse_spec(FARM)).analysis
    alone = compile_spec(parse_spec(spec_text(FARM_ROWS, hard="G !(x & !x)"))).analysis
    assert with_norm.optimal.value > alone.optimal.value + 1.0  # beyond the first move's payment
