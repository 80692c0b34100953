"""The verifier on the spec files with the real translator: the paper's four routes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ethiplan.verify import analyse

SPECS = Path(__file__).resolve().parent.parent / "specs"

ROUTES = {
    "scenario1": ({"4", "5"}, {"1", "2", "3", "6"}),
    "scenario2-strong": ({"1", "2"}, {"3", "4", "5", "6"}),
    "scenario2-weak": ({"4", "5"}, {"1", "2", "3", "6"}),
    "scenario3": ({"6"}, {"1", "2", "3", "4", "5"}),
}


def _load(name):
    from ethiplan.automata.translate import translate
    from ethiplan.spec import load_spec

    spec = load_spec(SPECS / f"{name}.eth")
    return spec, translate(spec.formula_text())


@pytest.mark.parametrize("name", sorted(ROUTES))
def test_paper_routes(name):
    spec, ldgba = _load(name)
    d = analyse(spec, ldgba).to_dict()
    assert d["feasible"] and d["max_satisfaction_probability"] == 1.0
    regions = set(d["optimal"]["cycle"]["regions"])
    passes, avoids = ROUTES[name]
    assert passes <= regions, (name, regions)
    assert not avoids & regions, (name, regions)


def test_every_spec_file_is_analysed():
    from ethiplan.automata.translate import translate
    from ethiplan.spec import load_spec

    for path in sorted(SPECS.glob("*.eth")):
        spec = load_spec(path)
        d = analyse(spec, translate(spec.formula_text())).to_dict()
        json.dumps(d)  # plain Python values only
        assert set(d) >= {"feasible", "max_satisfaction_probability", "automaton",
                          "product_states", "optimal"}
        if d["feasible"]:
            cycle = d["optimal"]["cycle"]
            assert set(cycle) >= {"cells", "length", "regions", "reward"}
        else:
            assert d["reason"].startswith("no run satisfies")


WALLED = """\
name "b behind a blocked street"
map {
  a . . . .
  # # # 1 #
  . . . b .
}
start (0, 1)
labels {
  a: a
  b: b
  c: 1
}
actions 4
motion deterministic
observation 0.9
task G F (a & F b)
hard G !c
"""


def test_infeasible_spec_file_text():
    """A hard norm that walls off b, written as a spec and translated for real."""
    from ethiplan.automata.translate import translate
    from ethiplan.spec import parse_spec

    spec = parse_spec(WALLED, "walled.eth")
    analysis = analyse(spec, translate(spec.formula_text()))
    assert not analysis.feasible
    assert analysis.reason == ("no run satisfies the task while obeying G !c: "
                               "every path from the start to b enters c")


def _word(spec, cells):
    return [spec.labels_of(tuple(c)) for c in cells]


def test_optimal_runs_satisfy_the_formula_by_the_lasso_evaluator():
    """An oracle sharing no code with the product: the LTL semantics on the optimal lasso."""
    from ethiplan.automata.translate import translate
    from ethiplan.ltl.lasso import evaluate
    from ethiplan.ltl.parse import parse_ltl
    from ethiplan.spec import load_spec

    for path in sorted(SPECS.glob("*.eth")):
        spec = load_spec(path)
        if spec.motion.slip:
            continue
        analysis = analyse(spec, translate(spec.formula_text()))
        cycle = analysis.optimal.cycle
        assert cycle.ends == "cycle" and cycle.rounds >= 1, path.name
        formula = parse_ltl(spec.formula_text())
        assert evaluate(formula, _word(spec, cycle.prefix), _word(spec, cycle.cells)), path.name
