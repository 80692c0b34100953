"""Negation normal form and language-preserving simplifications.

:func:`nnf` pushes negations down to the propositions and removes ``->``,
``<->`` and ``xor``; the result uses only ``true false a !a & | X F G U R W M``.
:func:`simplify` returns an NNF formula with the same language, after
bottom-up rewriting with the identities below (each one an equivalence of
LTL; the property tests check every rule on random lasso words):

* constants: ``a & false = false``, ``a | true = true``, ``X true = true``,
  ``F false = false``, ``a U true = true``, ``false U b = b``, ``true U b = F b``,
  ``false R b = G b``, ``a W false = G a``, ``true M b = b``, ``a M true = F a`` ...;
* ``&``/``|``: flattened, duplicates removed, operands sorted (so the result is
  canonical up to these rules), ``a & !a = false``, ``a | !a = true``;
* ``F F a = F a``, ``G G a = G a``, ``a U a = a``, ``F (a U b) = F b``,
  ``G (a R b) = G b``, ``G (a & b) = G a & G b``, ``F (a | b) = F a | F b``;
* suffix-invariant formulas (``G F a``, ``F G a`` and their Boolean
  combinations) absorb ``X``, ``F`` and ``G``: ``F G F a = G F a``,
  ``G F G a = F G a``, ``X G F a = G F a``; ``G F (a & G F b) = G F a & G F b``.
"""

from __future__ import annotations

from functools import lru_cache

from ethiplan.ltl import formula as fm
from ethiplan.ltl.formula import (
    ALWAYS, AND, AP_OP, EQUIV, EVENTUALLY, FALSE, FALSE_OP, IMPLIES, NEXT, NOT, OR,
    RELEASE, STRONG_RELEASE, TRUE, TRUE_OP, UNTIL, WEAK_UNTIL, XOR, Formula,
)

_DUAL = {UNTIL: RELEASE, RELEASE: UNTIL, WEAK_UNTIL: STRONG_RELEASE, STRONG_RELEASE: WEAK_UNTIL,
         EVENTUALLY: ALWAYS, ALWAYS: EVENTUALLY, AND: OR, OR: AND, NEXT: NEXT}


@lru_cache(maxsize=None)
def _nnf(f: Formula, negate: bool) -> Formula:
    op = f.op
    if op == TRUE_OP:
        return FALSE if negate else TRUE
    if op == FALSE_OP:
        return TRUE if negate else FALSE
    if op == AP_OP:
        return fm.Not(f) if negate else f
    if op == NOT:
        return _nnf(f.args[0], not negate)
    if op == IMPLIES:
        a, b = f.args
        return _nnf(fm.Or(fm.Not(a), b), negate)
    if op in (EQUIV, XOR):
        a, b = f.args
        same = (op == EQUIV) != negate  # <-> unnegated, or xor negated
        if same:
            return fm.Or(fm.And(_nnf(a, False), _nnf(b, False)),
                         fm.And(_nnf(a, True), _nnf(b, True)))
        return fm.Or(fm.And(_nnf(a, False), _nnf(b, True)),
                     fm.And(_nnf(a, True), _nnf(b, False)))
    new_op = _DUAL[op] if negate else op
    args = tuple(_nnf(a, negate) for a in f.args)
    if new_op == AND:
        return fm.And(*args)
    if new_op == OR:
        return fm.Or(*args)
    return fm._make(new_op, args)


def nnf(f: Formula) -> Formula:
    """Negation normal form: negations only on propositions; no ``-> <-> xor``."""
    return _nnf(f, False)


def is_suffix_invariant(f: Formula) -> bool:
    """Whether ``f`` holds at a position iff it holds at every later one (so
    ``X f = F f = G f = f``): ``G F a``, ``F G a``, constants, and & / | of those."""
    op = f.op
    if op in (TRUE_OP, FALSE_OP):
        return True
    if op in (AND, OR):
        return all(is_suffix_invariant(a) for a in f.args)
    if op == ALWAYS:
        a = f.args[0]
        return a.op == EVENTUALLY or is_suffix_invariant(a)
    if op == EVENTUALLY:
        a = f.args[0]
        return a.op == ALWAYS or is_suffix_invariant(a)
    return False


def _junction(op: str, args: list[Formula]) -> Formula:
    absorbing, unit = (FALSE, TRUE) if op == AND else (TRUE, FALSE)
    flat: set[Formula] = set()
    for a in args:
        for b in (a.args if a.op == op else (a,)):
            if b is absorbing:
                return absorbing
            if b is not unit:
                flat.add(b)
    for b in flat:
        if b.op == NOT and b.args[0] in flat:
            return absorbing
    items = sorted(flat)
    if not items:
        return unit
    if len(items) == 1:
        return items[0]
    return fm._make(op, tuple(items))


@lru_cache(maxsize=None)
def _simp(f: Formula) -> Formula:
    op = f.op
    if not f.args or (op == NOT and f.args[0].op == AP_OP):
        return f
    args = [_simp(a) for a in f.args]
    if op in (AND, OR):
        return _junction(op, args)
    if op == NEXT:
        (a,) = args
        if a.is_constant() or is_suffix_invariant(a):
            return a
        return fm.X(a)
    if op == EVENTUALLY:
        (a,) = args
        if a.is_constant() or is_suffix_invariant(a) or a.op == EVENTUALLY:
            return a
        if a.op == UNTIL:  # F (a U b) = F b
            return _simp(fm.F(a.args[1]))
        if a.op == STRONG_RELEASE:  # F (a M b) = F (a & b)
            return _simp(fm.F(fm.And(*a.args)))
        if a.op == OR:
            return _junction(OR, [_simp(fm.F(b)) for b in a.args])
        return fm.F(a)
    if op == ALWAYS:
        (a,) = args
        if a.is_constant() or is_suffix_invariant(a) or a.op == ALWAYS:
            return a
        if a.op == RELEASE:  # G (a R b) = G b
            return _simp(fm.G(a.args[1]))
        if a.op == WEAK_UNTIL:  # G (a W b) = G (a | b)
            return _simp(fm.G(fm.Or(*a.args)))
        if a.op == AND:
            return _junction(AND, [_simp(fm.G(b)) for b in a.args])
        if a.op == EVENTUALLY:
            inner = a.args[0]
            if inner.op == AND:  # G F (a & S) = G F a & S for suffix-invariant S
                keep = [b for b in inner.args if not is_suffix_invariant(b)]
                inv = [b for b in inner.args if is_suffix_invariant(b)]
                if inv:
                    return _junction(AND, [_simp(fm.G(fm.F(fm.And(*keep))))] + inv)
        return fm.G(a)
    a, b = args
    if op == UNTIL:
        if b.is_constant() or a is FALSE or a is b:
            return b
        if a is TRUE:
            return _simp(fm.F(b))
        if is_suffix_invariant(b):  # a U S = S when S holds now or never
            return b
        return fm.U(a, b)
    if op == RELEASE:
        if b.is_constant() or a is TRUE or a is b:
            return b
        if a is FALSE:
            return _simp(fm.G(b))
        if is_suffix_invariant(b):
            return b
        return fm.R(a, b)
    if op == WEAK_UNTIL:
        if b is TRUE or a is TRUE:
            return TRUE
        if a is FALSE or a is b:
            return b
        if b is FALSE:
            return _simp(fm.G(a))
        return fm.W(a, b)
    if op == STRONG_RELEASE:
        if b is FALSE or a is FALSE:
            return FALSE
        if a is TRUE or a is b:
            return b
        if b is TRUE:
            return _simp(fm.F(a))
        return fm.M(a, b)
    raise AssertionError(f"_simp: not in NNF: {op}")


def simplify(f: Formula) -> Formula:
    """An NNF formula with the same language as ``f``, smaller where the rules apply."""
    return _simp(nnf(f))
