"""The LTL parser: Spot's precedences, round-trips, hash-consing, error positions."""

from __future__ import annotations

import pytest

from ethiplan.errors import LtlSyntaxError
from ethiplan.ltl import ap_occurrences, atomic_propositions, parse_ltl
from ethiplan.ltl import formula as fm
from ethiplan.ltl.formula import F, G, U, X, ap

a, b, c = ap("a"), ap("b"), ap("c")

PRECEDENCE = [
    # (text, the formula it must denote), following Spot's parsetl.yy.
    ("a U b U c", U(a, U(b, c))),
    ("a -> b -> c", fm.Implies(a, fm.Implies(b, c))),
    ("a <-> b -> c", fm.Equiv(a, fm.Implies(b, c))),
    ("a -> b <-> c", fm.Implies(a, fm.Equiv(b, c))),
    ("a & b | c", fm.Or(fm.And(a, b), c)),
    ("a | b & c", fm.Or(a, fm.And(b, c))),
    ("a xor b & c", fm.Xor(a, fm.And(b, c))),
    ("a xor b | c", fm.Or(fm.Xor(a, b), c)),
    ("a xor b xor c", fm.Xor(fm.Xor(a, b), c)),
    ("a & b U c", fm.And(a, U(b, c))),
    ("F a U b", U(F(a), b)),
    ("!a U b", U(fm.Not(a), b)),
    ("X a R b", fm.R(X(a), b)),
    ("a W b M c", fm.W(a, fm.M(b, c))),
    ("a V b", fm.R(a, b)),
    ("GFa", G(F(a))),
    ("[]<>a && <>[]b", fm.And(G(F(a)), F(G(b)))),
    ("a /\\ b \\/ c", fm.Or(fm.And(a, b), c)),
    ("~a || 1", fm.Or(fm.Not(a), fm.TRUE)),
    ("(a => b) <=> 0", fm.Equiv(fm.Implies(a, b), fm.FALSE)),
    ("a ^ b", fm.Xor(a, b)),
    ("trueish & xor_", fm.And(ap("trueish"), ap("xor_"))),
    ("a & (b & c)", fm.And(a, b, c)),
    ("G F (a & F b) & G !c", fm.And(G(F(fm.And(a, F(b)))), G(fm.Not(c)))),
]


@pytest.mark.parametrize("text,expected", PRECEDENCE)
def test_precedence_and_aliases(text: str, expected: fm.Formula) -> None:
    f = parse_ltl(text)
    assert f is expected
    assert parse_ltl(str(f)) is f


def test_hash_consing() -> None:
    f, g = parse_ltl("G (a -> F b)"), parse_ltl("[](a -> <>b)")
    assert f is g and hash(f) == hash(g)
    assert {f: 1}[g] == 1
    with pytest.raises(AttributeError):
        f.op = "F"  # type: ignore[misc]


def test_printer_minimal_parentheses() -> None:
    assert str(parse_ltl("((a) U ((b) U (c)))")) == "a U b U c"
    assert str(parse_ltl("(a U b) U c")) == "(a U b) U c"
    assert str(parse_ltl("G (F (a & (F b)))")) == "G F (a & F b)"
    assert str(parse_ltl("!(a | b)")) == "!(a | b)"
    assert str(parse_ltl("(a -> b) -> c")) == "(a -> b) -> c"


def test_atomic_propositions_and_occurrences() -> None:
    assert atomic_propositions(parse_ltl("G F (a & F b) & G !c & true")) == {"a", "b", "c"}
    assert ap_occurrences("G F (a &\n  F b_2) & G !a") == [("a", 1, 6), ("b_2", 2, 5), ("a", 2, 15)]


ERRORS = [
    # (text, line, column, fragment of the message, one of the expected tokens)
    ("G F (a & F b", 1, 13, "end of formula", "')'"),
    ("a &", 1, 4, "end of formula", "an atomic proposition"),
    ("", 1, 1, "empty formula", "'('"),
    ("a b", 1, 3, "atomic proposition 'b'", "'&'"),
    ("G A", 1, 3, "lower case", "'G'"),
    ("a # b", 1, 3, "character '#'", "'|'"),
    (")", 1, 1, "unexpected ')'", "'!'"),
    ("a\n  & & b", 2, 5, "unexpected '&'", "'X'"),
    ("(a b)", 1, 4, "'b'", "')'"),
]


@pytest.mark.parametrize("text,line,column,fragment,expected", ERRORS)
def test_syntax_errors(text: str, line: int, column: int, fragment: str, expected: str) -> None:
    with pytest.raises(LtlSyntaxError) as info:
        parse_ltl(text)
    err = info.value
    assert (err.line, err.column) == (line, column)
    assert fragment in err.message
    assert expected in err.expected
    assert err.length >= 1


def test_lexing_error_in_occurrences() -> None:
    with pytest.raises(LtlSyntaxError):
        ap_occurrences("a & $")


# --- round-trips on random formulas -----------------------------------------

import numpy as np  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from ethiplan.ltl.formula import to_spin  # noqa: E402
from ethiplan.ltl.randltl import random_formula  # noqa: E402


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), size=st.integers(1, 25))
def test_print_parse_round_trip(seed: int, size: int) -> None:
    f = random_formula(np.random.default_rng(seed), ["a", "b", "c", "d"], size)
    text = str(f)
    assert parse_ltl(text) is f, text
    assert f.size <= size  # & and | are flattened, so the DAG can only shrink
    assert atomic_propositions(f) <= {"a", "b", "c", "d"}
    assert [name for name, _, _ in ap_occurrences(text)] == [
        t for t in text.replace("(", " ").replace(")", " ").replace("!", " ").split()
        if t[0].islower() and t not in ("xor", "true", "false")]


def test_spin_printer() -> None:
    assert to_spin(parse_ltl("G (a -> F b)")) == "[](((a) -> (<>(b))))"
    assert "V" in to_spin(parse_ltl("a R b"))
    assert "W" not in to_spin(parse_ltl("a W b")) and "M" not in to_spin(parse_ltl("a M b"))


def test_deep_nesting_is_an_error_not_a_crash() -> None:
    with pytest.raises(LtlSyntaxError, match="nested too deeply"):
        parse_ltl("!" * 5000 + "a")
