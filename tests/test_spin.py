"""Differential test against an independent translator: Spin's ``spin -f``.

``spin -f 'φ'`` writes a never claim: a Büchi automaton that accepts exactly
the words satisfying φ as given (Spin's users pass the negation of the property
to verify; here we want φ itself). We read the claim, run it on lasso words,
and require the same answers as ethiplan's LDGBA, on random X-free formulas.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from ethiplan.automata.algorithms import accepts_lasso, lasso_product_accepts
from ethiplan.automata.translate import translate
from ethiplan.ltl import parse_ltl
from ethiplan.ltl.formula import to_spin
from ethiplan.ltl.lasso import evaluate
from ethiplan.ltl.randltl import SPIN_BINARY, SPIN_UNARY, random_formula, random_lasso

SPIN = shutil.which("spin")
pytestmark = pytest.mark.skipif(SPIN is None, reason="spin is not installed (make oracles installs it with apt-get)")

UNIVERSAL = "__universal__"


class NeverClaim:
    """A never claim as a state-based Büchi automaton over letters (sets of names)."""

    def __init__(self, text: str) -> None:
        body = text[text.index("{") + 1: text.rindex("}")]
        body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
        self.states: list[str] = []
        self.accepting: set[str] = set()
        self.edges: dict[str, list[tuple[str, str]]] = {}
        alias: dict[str, str] = {}
        current: str | None = None
        pending: list[str] = []
        for raw in body.splitlines():
            line = raw.strip()
            if not line or line in ("do", "od;", "if", "fi;"):
                continue
            m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*):", line)
            if m:
                pending.append(m.group(1))
                continue
            if pending:  # consecutive labels name one state
                current = pending[0]
                for name in pending:
                    alias[name] = current
                    if name.startswith("accept"):
                        self.accepting.add(current)
                self.states.append(current)
                self.edges[current] = []
                pending = []
            assert current is not None, line
            if line == "skip":
                self.edges[current].append(("1", UNIVERSAL))
                continue
            if line == "false;" or re.fullmatch(r"::\s*(false|\(?0\)?)\s*;?", line):
                continue  # a branch whose guard is false is never taken
            m = re.fullmatch(r"::\s*atomic\s*\{\s*(.*?)\s*->\s*assert\(.*\)\s*\}", line)
            if m:
                self.edges[current].append((m.group(1), UNIVERSAL))
                continue
            m = re.fullmatch(r"::\s*(.*?)\s*->\s*goto\s+([A-Za-z_][A-Za-z0-9_]*)", line)
            assert m, f"unknown never-claim line: {line!r}"
            self.edges[current].append((m.group(1), m.group(2)))
        for name in pending:  # a trailing label without a body cannot occur, but be safe
            alias.setdefault(name, name)
        self.states.append(UNIVERSAL)
        self.accepting.add(UNIVERSAL)
        self.edges[UNIVERSAL] = [("1", UNIVERSAL)]
        self.index = {s: i for i, s in enumerate(self.states)}
        self._moves: dict[tuple[int, int], list] = {}
        self.compiled = {
            s: [(compile(self._python(g), "<guard>", "eval"), self.index[alias.get(t, t)]) for g, t in es]
            for s, es in self.edges.items()
        }

    @staticmethod
    def _python(guard: str) -> str:
        g = guard.replace("&&", " and ").replace("||", " or ").replace("!", " not ")
        g = re.sub(r"\btrue\b", "True", g)
        g = re.sub(r"\bfalse\b", "False", g)
        return re.sub(r"\b1\b", "True", re.sub(r"\b0\b", "False", g))

    def accepts_lasso(self, aps, prefix, loop) -> bool:
        word = list(prefix) + list(loop)
        letters = [sum(1 << i for i, a in enumerate(aps) if a in x) for x in word]

        def moves(q: int, letter: int):
            key = (q, letter)
            out = self._moves.get(key)
            if out is None:
                name = self.states[q]
                mark = 1 if name in self.accepting else 0
                env = {a: bool(letter >> i & 1) for i, a in enumerate(aps)}
                out = self._moves[key] = [(t, mark, True) for code, t in self.compiled[name] if eval(code, {}, env)]
            return out

        return lasso_product_accepts(len(self.states), 1, 0, len(prefix), letters, moves)


def _spin(formula, tmp_path) -> NeverClaim | None:
    """Spin's claim, or None where spin takes too long (its translator is exponential)."""
    try:
        out = subprocess.run([SPIN, "-f", to_spin(formula)], capture_output=True, text=True, cwd=tmp_path,
                             timeout=1, check=True).stdout
    except subprocess.TimeoutExpired:
        return None
    return NeverClaim(out)


def test_never_claim_reader(tmp_path) -> None:
    f = parse_ltl("p U q")
    claim = _spin(f, tmp_path)
    assert claim is not None
    p, q, e = frozenset("p"), frozenset("q"), frozenset()
    assert claim.accepts_lasso(["p", "q"], [p, p], [q])
    assert not claim.accepts_lasso(["p", "q"], [p, e], [q])
    assert claim.accepts_lasso(["p", "q"], [], [frozenset("pq"), e])


def test_agrees_with_spin(tmp_path) -> None:
    rng = np.random.default_rng(20260314)
    aps = ["a", "b", "c"]
    disagreements = []
    compared = 0
    while compared < 220:
        f = random_formula(rng, aps, int(rng.integers(2, 11)), unary=SPIN_UNARY, binary=SPIN_BINARY)
        claim = _spin(f, tmp_path)
        if claim is None:
            continue
        compared += 1
        aut = translate(f)
        for _ in range(25):
            u, v = random_lasso(rng, aps)
            ours, theirs = accepts_lasso(aut, u, v), claim.accepts_lasso(aps, u, v)
            if ours != theirs:
                disagreements.append((str(f), u, v, ours, theirs, evaluate(f, u, v)))
                break
    assert not disagreements, disagreements[:5]
