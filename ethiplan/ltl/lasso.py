"""An exact evaluator of LTL on ultimately periodic words u v^omega (a test oracle).

A lasso word has positions ``0 .. len(u)+len(v)-1``; the successor of the last
one is ``len(u)``. Each subformula gets a truth value per position; ``F``,
``U``, ``M`` are least and ``G``, ``R``, ``W`` greatest fixpoints of their
one-step unfoldings over that finite successor graph. It shares no code with
the translator.
"""

from __future__ import annotations

from typing import Sequence

from ethiplan.ltl.formula import Formula

Letter = frozenset[str]


def _fixpoint(n: int, nxt: Sequence[int], step, least: bool) -> list[bool]:
    val = [not least] * n
    changed = True
    while changed:
        changed = False
        for i in range(n - 1, -1, -1):
            v = step(i, val[nxt[i]])
            if v != val[i]:
                val[i] = v
                changed = True
    return val


def truth_table(formula: Formula, prefix: Sequence[Letter], loop: Sequence[Letter]) -> list[bool]:
    """The truth value of ``formula`` at each position of ``prefix . loop^omega``."""
    if not loop:
        raise ValueError("truth_table: the loop of a lasso word must not be empty")
    word = [frozenset(x) for x in prefix] + [frozenset(x) for x in loop]
    n = len(word)
    nxt = [i + 1 for i in range(n - 1)] + [len(prefix)]
    val: dict[Formula, list[bool]] = {}
    for g in formula.subformulas():
        op = g.op
        a = val[g.args[0]] if g.args else None
        b = val[g.args[1]] if len(g.args) > 1 else None
        if op == "true":
            v = [True] * n
        elif op == "false":
            v = [False] * n
        elif op == "ap":
            v = [g.name in word[i] for i in range(n)]
        elif op == "!":
            v = [not x for x in a]
        elif op == "&":
            v = [all(val[c][i] for c in g.args) for i in range(n)]
        elif op == "|":
            v = [any(val[c][i] for c in g.args) for i in range(n)]
        elif op == "->":
            v = [(not x) or y for x, y in zip(a, b)]
        elif op == "<->":
            v = [x == y for x, y in zip(a, b)]
        elif op == "xor":
            v = [x != y for x, y in zip(a, b)]
        elif op == "X":
            v = [a[nxt[i]] for i in range(n)]
        elif op == "F":
            v = _fixpoint(n, nxt, lambda i, later: a[i] or later, least=True)
        elif op == "G":
            v = _fixpoint(n, nxt, lambda i, later: a[i] and later, least=False)
        elif op == "U":
            v = _fixpoint(n, nxt, lambda i, later: b[i] or (a[i] and later), least=True)
        elif op == "W":
            v = _fixpoint(n, nxt, lambda i, later: b[i] or (a[i] and later), least=False)
        elif op == "R":
            v = _fixpoint(n, nxt, lambda i, later: b[i] and (a[i] or later), least=False)
        elif op == "M":
            v = _fixpoint(n, nxt, lambda i, later: b[i] and (a[i] or later), least=True)
        else:
            raise AssertionError(f"truth_table: unknown operator {op}")
        val[g] = v
    return val[formula]


def evaluate(formula: Formula, prefix: Sequence[Letter], loop: Sequence[Letter]) -> bool:
    """Whether ``prefix . loop^omega`` satisfies ``formula`` (at position 0)."""
    return truth_table(formula, prefix, loop)[0]
