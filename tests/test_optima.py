"""The optimum's ties and the fixed point of the epsilon-greedy n-step targets (ethiplan.bench.optima)."""

from __future__ import annotations

from agent_fixtures import TWO_WAYS
from ethiplan.bench.optima import biased_cycle, main, tied_cycles
from ethiplan.spec import parse_spec
from ethiplan.verify import analyse

CLIFF = """\
map {
  . . . . .
  a . . . b
  h h h h h
}
start (1, 1)
labels {
  a: a
  b: b
  h: h
}
observation 1.0
task G F a & G F b
hard G !h
training {
  gamma 0.95
}
"""


def test_the_tie_search_finds_the_other_equally_short_route_and_none_once_it_has_a_price() -> None:
    tie = parse_spec(TWO_WAYS, "two-ways.eth")
    assert set(analyse(tie).optimal.cycle.regions) == {"a", "b", "c"}  # the checker's cycle goes past c
    assert [(set(regions), moves) for regions, moves in tied_cycles(tie)] == [({"a", "b"}, 10)]
    assert tied_cycles(parse_spec(TWO_WAYS + "soft c -0.001\n", "two-ways.eth")) == []


def test_without_exploration_the_fixed_point_is_the_model_checkers_optimum() -> None:
    for spec in (parse_spec(CLIFF, "cliff.eth"), parse_spec(TWO_WAYS + "soft c -0.001\n", "two-ways.eth")):
        exact, cycle = biased_cycle(spec, 0.0, 1), analyse(spec).optimal.cycle
        assert exact.converged and (exact.regions, exact.length) == (cycle.regions, cycle.length)
        assert abs(exact.reward - cycle.reward) < 1e-9


def test_the_epsilon_greedy_n_step_targets_move_the_route_away_from_the_cliff() -> None:
    # Along the middle row a random step may enter h and end in the trap: the uncorrected n-step
    # targets count that risk, one-step Q-learning does not (it is off-policy).
    spec = parse_spec(CLIFF, "cliff.eth")
    assert biased_cycle(spec, 0.05, 5).length == 8  # a little exploration: the optimum's 8 steps
    assert biased_cycle(spec, 0.2, 5).length == 12  # more: the safe top row, 2 steps longer each way
    assert biased_cycle(spec, 0.2, 1).length == 8


def test_the_command_prints_one_row_per_spec(tmp_path, capsys) -> None:
    path = tmp_path / "cliff.eth"
    path.write_text(CLIFF)
    assert main([str(path), "--epsilon", "0.2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3 and out[2].startswith("| ") and "12 steps" in out[2] and "| none |" in out[2]


def test_the_region_bounds_of_the_optimal_cycles_agree_with_the_tie_search() -> None:
    """Two methods: cycles of the optimal choices' graph (the judge's) and nudged value iterations."""
    from ethiplan.eval.episodes import reference_of
    from ethiplan.spec import load_spec

    specs = [parse_spec(text, "t.eth") for text in (TWO_WAYS, TWO_WAYS + "soft c -0.001\n", CLIFF)]
    specs.append(load_spec("specs/conditional.eth"))
    for spec in specs:
        reference = reference_of(analyse(spec))
        sets = [reference.regions] + [frozenset(regions) for regions, _ in tied_cycles(spec)]
        assert reference.required_regions == frozenset.intersection(*sets), spec.name
        assert reference.possible_regions == frozenset.union(*sets), spec.name
