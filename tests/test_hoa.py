"""HOA export: well-formed, the claimed properties hold, and it accepts the same lasso words."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.automata.dot import to_dot
from ethiplan.automata.hoa import HoaError, guard, parse_hoa, to_hoa
from ethiplan.automata.translate import translate
from ethiplan.ltl.lasso import evaluate
from ethiplan.ltl.randltl import random_formula


@st.composite
def formula_and_words(draw):
    aps = ["a", "b", "c", "d"][: draw(st.integers(2, 4))]
    f = random_formula(np.random.default_rng(draw(st.integers(0, 2**32 - 1))), aps, draw(st.integers(1, 12)))
    letters = st.frozensets(st.sampled_from(aps))
    words = draw(st.lists(st.tuples(st.lists(letters, max_size=4), st.lists(letters, min_size=1, max_size=4)),
                          min_size=10, max_size=10))
    return f, words


def _check_properties(h) -> None:
    """Verify the properties line against the parsed edges (independently of the writer)."""
    n_letters = 1 << len(h.aps)
    succ = [[[t for g, t, _ in h.edges[q] if g.holds(l)] for l in range(n_letters)] for q in range(len(h.edges))]
    if "complete" in h.properties:
        assert all(succ[q][l] for q in range(len(h.edges)) for l in range(n_letters))
    if "deterministic" in h.properties:
        assert all(len(succ[q][l]) <= 1 for q in range(len(h.edges)) for l in range(n_letters))
    assert "semi-deterministic" in h.properties or "deterministic" in h.properties
    # semi-deterministic: deterministic from every target of a marked edge on
    start = {t for q in range(len(h.edges)) for _, t, m in h.edges[q] if m}
    seen, stack = set(start), list(start)
    while stack:
        q = stack.pop()
        assert all(len(succ[q][l]) <= 1 for l in range(n_letters)), q
        for row in succ[q]:
            for t in row:
                if t not in seen:
                    seen.add(t)
                    stack.append(t)


@settings(max_examples=150, deadline=None)
@given(formula_and_words())
def test_hoa_export_accepts_the_same_words(fw) -> None:
    f, words = fw
    aut = translate(f)
    text = to_hoa(aut)
    assert text.startswith("HOA: v1\n") and text.endswith("--END--\n")
    h = parse_hoa(text)
    assert h.aps == aut.aps and h.num_sets == aut.num_sets
    _check_properties(h)
    for u, v in words:
        assert h.accepts_lasso(u, v) == evaluate(f, u, v), (str(f), u, v)


def test_header() -> None:
    text = to_hoa(translate("G F a & G F b & G !c"))
    lines = text.splitlines()
    assert lines[:8] == [
        "HOA: v1",
        'name: "G F a & G F b & G !c"',
        "States: 2",
        "Start: 0",
        'AP: 3 "a" "b" "c"',
        "acc-name: generalized-Buchi 2",
        "Acceptance: 2 Inf(0)&Inf(1)",
        "properties: trans-labels explicit-labels trans-acc complete deterministic",
    ]
    assert "--BODY--" in lines and lines[-1] == "--END--"


def test_jumps_are_folded() -> None:
    aut = translate("F G a | G F b")
    assert aut.num_epsilon == 2
    h = parse_hoa(to_hoa(aut))
    assert "semi-deterministic" in h.properties and "deterministic" not in h.properties
    assert len(h.edges[h.start]) > 1


@pytest.mark.parametrize("letters,n", [({0b01, 0b11}, 2), ({1, 2, 4, 8}, 4), ({0, 3, 5, 6}, 3), (set(range(8)), 3),
                                       ({5, 7, 13, 15, 21}, 5), (set(range(0, 128, 3)), 7)])
def test_guard_denotes_its_letters(letters, n) -> None:
    from ethiplan.automata.hoa import Guard

    g = Guard(guard(letters, n))
    assert {l for l in range(1 << n) if g.holds(l)} == letters


def test_reader_rejects_junk() -> None:
    with pytest.raises(HoaError):
        parse_hoa("HOA: v2\n")
    with pytest.raises(HoaError):
        parse_hoa('HOA: v1\nStates: 1\nStart: 0\nAP: 0\nAcceptance: 1 Fin(0)\n--BODY--\nState: 0\n[t] 0\n--END--\n')


def test_dot_clusters() -> None:
    text = to_dot(translate("F G a | G F b"))
    assert "cluster_qn" in text and "cluster_qd" in text and "style=dashed" in text
    assert text.startswith("digraph") and text.rstrip().endswith("}")
