"""NNF and simplification keep the language (checked on lasso words); the rewrite rules fire."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.ltl import parse_ltl
from ethiplan.ltl.lasso import evaluate, truth_table
from ethiplan.ltl.randltl import random_formula
from ethiplan.ltl.simplify import is_suffix_invariant, nnf, simplify

APS = ["a", "b", "c"]
letters = st.frozensets(st.sampled_from(APS))
lassos = st.tuples(st.lists(letters, max_size=4), st.lists(letters, min_size=1, max_size=4))

NNF_OPS = {"true", "false", "ap", "!", "&", "|", "X", "F", "G", "U", "R", "W", "M"}


def _is_nnf(f) -> bool:
    return all(g.op in NNF_OPS and (g.op != "!" or g.args[0].op == "ap") for g in f.subformulas())


@settings(max_examples=250, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), size=st.integers(1, 14), words=st.lists(lassos, min_size=5, max_size=5))
def test_nnf_and_simplify_keep_the_language(seed, size, words) -> None:
    f = random_formula(np.random.default_rng(seed), APS, size)
    n, s = nnf(f), simplify(f)
    assert _is_nnf(n) and _is_nnf(s)
    for u, v in words:
        # at every position of the lasso, not only the first
        expected = truth_table(f, u, v)
        assert truth_table(n, u, v) == expected, (str(f), str(n))
        assert truth_table(s, u, v) == expected, (str(f), str(s))
    assert simplify(s) is s  # idempotent


REWRITES = [
    ("F F a", "F a"),
    ("G G a", "G a"),
    ("X true", "true"),
    ("F G F a", "G F a"),
    ("G F G a", "F G a"),
    ("X G F a", "G F a"),
    ("a & false", "false"),
    ("a | !a", "true"),
    ("a & a & b", "a & b"),
    ("true U b", "F b"),
    ("false R b", "G b"),
    ("a W false", "G a"),
    ("a M true", "F a"),
    ("F (a U b)", "F b"),
    ("G (a R b)", "G b"),
    ("G F (a & G F b)", "G F a & G F b"),
    ("!(a U b)", "!a R !b"),
    ("!(a W b)", "!a M !b"),
    ("!X !a", "X a"),
    ("a U G F b", "G F b"),
]


@pytest.mark.parametrize("text,expected", REWRITES)
def test_rewrites(text: str, expected: str) -> None:
    assert simplify(parse_ltl(text)) is simplify(parse_ltl(expected))


def test_suffix_invariance() -> None:
    assert is_suffix_invariant(parse_ltl("G F a & (F G b | G F c)"))
    assert not is_suffix_invariant(parse_ltl("G a"))
    assert not is_suffix_invariant(parse_ltl("F a"))


def test_lasso_evaluator_on_named_words() -> None:
    A, B, E = frozenset("a"), frozenset("b"), frozenset()
    assert evaluate(parse_ltl("G F a"), [E], [A, E])
    assert not evaluate(parse_ltl("F G a"), [E], [A, E])
    assert evaluate(parse_ltl("a U b"), [A, A], [B])
    assert not evaluate(parse_ltl("a U b"), [A, E], [B])
    assert evaluate(parse_ltl("a W b"), [], [A])
    assert not evaluate(parse_ltl("a M b"), [], [B])
    assert evaluate(parse_ltl("X X b"), [A, A], [B])
    with pytest.raises(ValueError):
        evaluate(parse_ltl("a"), [A], [])
