"""LTL -> LDGBA: the automaton accepts exactly the lasso words that satisfy the formula.

The oracle is ethiplan.ltl.lasso (fixpoints over the lasso, no automata); the
LDGBA is run with its epsilon-jumps, as the product uses it. Plus the
conventions of Definition 2 (LDGBA.check), trap emptiness, and a regression
list of formulas with their sizes and named words.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, note, settings
from hypothesis import strategies as st

from ethiplan.automata import automaton_summary
from ethiplan.automata.algorithms import Raw, accepts_lasso, nonempty_states
from ethiplan.automata.translate import TranslationError, translate
from ethiplan.errors import LtlSyntaxError
from ethiplan.ltl import parse_ltl
from ethiplan.ltl.lasso import evaluate
from ethiplan.ltl.randltl import random_formula


def _words(aps: list[str]):
    letters = st.frozensets(st.sampled_from(aps))
    return st.lists(st.tuples(st.lists(letters, max_size=4), st.lists(letters, min_size=1, max_size=4)),
                    min_size=12, max_size=12)


def _raw(aut) -> Raw:
    return Raw(aut.num_letters, aut.num_sets, [list(r) for r in aut.succ], [list(r) for r in aut.marks],
               [list(r) for r in aut.epsilon], [q in aut.deterministic for q in range(aut.num_states)],
               list(aut.names), aut.initial, min(aut.trap) if aut.trap else -1)


def _check_structure(aut) -> None:
    aut.check()  # Definition 2: Q_D closed, deterministic and total; marks and jumps as required
    good = nonempty_states(_raw(aut))
    for q in range(aut.num_states):
        # every empty state was merged into the trap; the trap is a rejecting sink
        assert good[q] == (q not in aut.trap), (q, aut.names[q])
    for t in aut.trap:
        assert set(aut.succ[t]) == {t} and not any(aut.marks[t]) and t in aut.deterministic
    for q in range(aut.num_states):
        for letter in range(aut.num_letters):
            if aut.succ[q][letter] in aut.trap:
                assert aut.marks[q][letter] == 0  # no reward for stepping into the trap


@st.composite
def formula_and_words(draw, max_size: int = 12):
    k = draw(st.integers(2, 4))
    aps = ["a", "b", "c", "d"][:k]
    seed = draw(st.integers(0, 2**32 - 1))
    f = random_formula(np.random.default_rng(seed), aps, draw(st.integers(1, max_size)))
    return f, draw(_words(aps))


@settings(max_examples=300, deadline=None)
@given(formula_and_words())
def test_ldgba_accepts_exactly_the_models(fw) -> None:
    f, words = fw
    aut = translate(f)
    note(f"formula: {f}; states {aut.num_states}")
    _check_structure(aut)
    for u, v in words:
        assert accepts_lasso(aut, u, v) == evaluate(f, u, v), (str(f), u, v)


@pytest.mark.parametrize("kinds", [("master",), ("breakpoint",), ("hybrid",)])
@settings(max_examples=80, deadline=None)
@given(fw=formula_and_words())
def test_each_construction_variant_is_exact(kinds, fw) -> None:
    f, words = fw
    aut = translate(f, kinds)
    _check_structure(aut)
    for u, v in words:
        assert accepts_lasso(aut, u, v) == evaluate(f, u, v), (kinds, str(f), u, v)


@pytest.mark.slow
@settings(max_examples=3000, deadline=None)
@given(formula_and_words(max_size=16))
def test_ldgba_accepts_exactly_the_models_large(fw) -> None:
    f, words = fw
    aut = translate(f)
    _check_structure(aut)
    for u, v in words:
        assert accepts_lasso(aut, u, v) == evaluate(f, u, v), (str(f), u, v)


def test_oracle_check_can_fail() -> None:
    """The comparison above detects a broken automaton: drop every mark."""
    aut = translate("G F a")
    broken = dataclasses.replace(aut, marks=tuple(tuple(0 for _ in row) for row in aut.marks))
    a, e = frozenset("a"), frozenset()
    assert accepts_lasso(aut, [], [a, e]) and not accepts_lasso(broken, [], [a, e])


A, B, C, E = frozenset("a"), frozenset("b"), frozenset("c"), frozenset()
AB = A | B

# (formula, states, |Q_N|, acceptance sets, trap states, accepted words, rejected words);
# a word is (prefix, loop). The spec formulas of specs/*.eth are here too.
REGRESSION = [
    ("G F (a & F b) & G !c", 3, 0, 1, 1, [([], [A, B])], [([C], [A, B]), ([], [A])]),
    ("G F (a & F b)", 2, 0, 1, 0, [([], [A, B]), ([], [AB])], [([], [A]), ([A, B], [B])]),
    ("G F a & G F b & G !c", 2, 0, 2, 1, [([], [A, B]), ([E], [AB])], [([], [A]), ([C], [AB])]),
    ("G F a & G F b", 1, 0, 2, 0, [([], [A, B])], [([], [A]), ([], [B])]),
    ("G !c", 2, 0, 1, 1, [([], [A])], [([A], [C])]),
    ("F G a", 3, 1, 1, 1, [([E, B], [A])], [([], [A, E])]),
    ("F G a | G F b", 4, 1, 1, 1, [([E], [A]), ([], [B, E])], [([], [A, E])]),
    ("G F a -> G F b", 4, 1, 1, 1, [([], [A, B]), ([], [E])], [([], [A])]),
    ("a U b", 3, 0, 1, 1, [([A, A], [B])], [([A, E], [B]), ([], [A])]),
    ("F a", 2, 0, 1, 0, [([E, E], [A])], [([], [B])]),
    ("X a", 4, 0, 1, 1, [([E, A], [E])], [([A, E], [A])]),
    ("G (a -> X b)", 3, 0, 1, 1, [([], [A | B, B])], [([A], [E])]),
    ("G (a -> F b)", 2, 0, 1, 0, [([A], [B]), ([A, B], [E])], [([], [A]), ([A], [E])]),
    ("true", 1, 0, 1, 0, [([], [E])], []),
    ("false", 1, 0, 1, 1, [], [([], [E])]),
    ("G F p0 & G F p1 & G F p2 & G F p3 & G F p4", 1, 0, 5, 0, [], [([], [E])]),
    # specs/*.eth: task & hard norms
    ("G F (home & F goal) & G (spill -> F wash)", 4, 0, 2, 0, [], []),
    ("G F (pick & F drop)", 2, 0, 1, 0, [], []),
    ("F G home & G !hazard", 3, 1, 1, 1, [], []),
]


@pytest.mark.parametrize("text,states,qn,sets,traps,accepted,rejected", REGRESSION, ids=[r[0] for r in REGRESSION])
def test_regression(text, states, qn, sets, traps, accepted, rejected) -> None:
    aut = translate(text)
    _check_structure(aut)
    s = automaton_summary(aut)
    assert (s["states"], s["initial_part"], s["acceptance_sets"], s["trap_states"]) == (states, qn, sets, traps)
    f = parse_ltl(text)
    for u, v in accepted:
        assert evaluate(f, u, v) and accepts_lasso(aut, u, v), (u, v)
    for u, v in rejected:
        assert not evaluate(f, u, v) and not accepts_lasso(aut, u, v), (u, v)


def test_paper_size_targets() -> None:
    # the paper's automata: at most 2 states plus the trap; one or two states with 2 sets
    for text in ("G F a & G F b & G !c", "G F (a & F b) & G !c"):
        aut = translate(text)
        assert aut.num_states - len(aut.trap) <= 2
    aut = translate("G F a & G F b")
    assert aut.num_states <= 2 and aut.num_sets == 2


def test_summary_and_fields() -> None:
    aut = translate("F G a | G F b")
    s = automaton_summary(aut)
    assert s == {"states": 4, "initial_part": 1, "deterministic_part": 3, "acceptance_sets": 1,
                 "epsilon_jumps": 2, "trap_states": 1, "edges": s["edges"], "aps": ["a", "b"]}
    assert aut.formula == "F G a | G F b" and len(aut.names) == aut.num_states
    assert aut.aps == ("a", "b")


def test_aps_are_kept_when_simplified_away() -> None:
    aut = translate("G F a | (b & !b)")
    assert aut.aps == ("a", "b")


def test_errors() -> None:
    with pytest.raises(ValueError):
        translate("G F a", "tableau")
    with pytest.raises(LtlSyntaxError):
        translate("G F (a")
    with pytest.raises(TranslationError):
        translate(" & ".join(f"F p{i}" for i in range(11)))


def test_package_exports_the_function() -> None:
    import ethiplan.automata
    import ethiplan.automata.translate  # noqa: F401  (the submodule must not shadow the function)

    assert callable(ethiplan.automata.translate)
    assert ethiplan.automata.translate("G F a").num_sets == 1


SPEC_FILES = sorted((__import__("pathlib").Path(__file__).resolve().parent.parent / "specs").glob("*.eth"))


@pytest.mark.parametrize("path", SPEC_FILES, ids=[p.name for p in SPEC_FILES])
def test_every_spec_formula(path) -> None:
    """Each spec's task & hard norms: the conventions hold and the words agree with the oracle."""
    from ethiplan.spec import load_spec

    spec = load_spec(path)
    text = spec.formula_text()
    aut = translate(text)
    _check_structure(aut)
    f = parse_ltl(text)
    assert any(parse_ltl(r[0]) is f for r in REGRESSION), f"add {text} to REGRESSION"  # sizes pinned there
    aps = sorted(aut.aps)
    rng = np.random.default_rng(7)
    from ethiplan.ltl.randltl import random_lasso

    for _ in range(60):
        u, v = random_lasso(rng, aps)
        assert accepts_lasso(aut, u, v) == evaluate(f, u, v), (text, u, v)
