"""LTL formulas: an immutable, hash-consed type (a DAG) and its printers.

Every formula is built through the constructors below (``ap``, ``Not``,
``And``, ``U``, ...), which intern it: two structurally equal formulas are the
same object, so ``==`` is identity and hashing is O(1). The constructors only
flatten nested ``&`` and ``|`` (associativity, as Spot does); every other
rewriting lives in :mod:`ethiplan.ltl.simplify`, so a parsed formula stays
faithful to its text.

``str(f)`` prints Spot's syntax with the fewest parentheses that reparse to
the same formula; :func:`to_spin` prints Spin's syntax (fully parenthesised,
``W``/``M``/``xor`` expanded) for the differential test.
"""

from __future__ import annotations

from typing import Iterable, Iterator

# Operator names (the ``op`` field).
TRUE_OP, FALSE_OP, AP_OP = "true", "false", "ap"
NOT, NEXT, EVENTUALLY, ALWAYS = "!", "X", "F", "G"
AND, OR, XOR, IMPLIES, EQUIV = "&", "|", "xor", "->", "<->"
UNTIL, RELEASE, WEAK_UNTIL, STRONG_RELEASE = "U", "R", "W", "M"

UNARY = frozenset({NOT, NEXT, EVENTUALLY, ALWAYS})
NARY = frozenset({AND, OR})
BINARY = frozenset({XOR, IMPLIES, EQUIV, UNTIL, RELEASE, WEAK_UNTIL, STRONG_RELEASE})

# Printing precedence (Spot's parser, lowest first): -> <-> (right), |, xor, &,
# U R W M (right), then the unary operators.
_LEVEL = {IMPLIES: 1, EQUIV: 1, OR: 2, XOR: 3, AND: 4,
          UNTIL: 5, RELEASE: 5, WEAK_UNTIL: 5, STRONG_RELEASE: 5}
_UNARY_LEVEL = 6
_ATOM_LEVEL = 7


class Formula:
    """An LTL formula node; build it with the module's constructors, never directly.

    Attributes:
        op: the operator (``"ap"``, ``"true"``, ``"&"``, ``"U"``, ...).
        args: the operands (empty for constants and propositions).
        name: the proposition's name (``""`` unless ``op == "ap"``).
        size: the number of nodes of the formula as a tree.
    """

    __slots__ = ("op", "args", "name", "size", "_hash", "_key", "__weakref__")

    op: str
    args: tuple["Formula", ...]
    name: str
    size: int

    def __setattr__(self, key: str, value: object) -> None:
        raise AttributeError("Formula is immutable")

    def __reduce__(self):  # pickling re-interns
        return (_rebuild, (self.op, self.args, self.name))

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return self is other

    def __lt__(self, other: "Formula") -> bool:
        # smaller formulas first, so sorted operands read 'a & G F b'
        return (self.size, self._key) < (other.size, other._key)

    def __repr__(self) -> str:
        return f"Formula({str(self)!r})"

    def __str__(self) -> str:
        return to_spot(self)

    @property
    def key(self) -> str:
        """A canonical prefix rendering; the sort key of operands."""
        return self._key

    def is_constant(self) -> bool:
        return self.op in (TRUE_OP, FALSE_OP)

    def subformulas(self) -> Iterator["Formula"]:
        """Every distinct subformula, children before parents (self last)."""
        seen: set[Formula] = set()
        stack: list[tuple[Formula, bool]] = [(self, False)]
        while stack:
            f, done = stack.pop()
            if done:
                yield f
                continue
            if f in seen:
                continue
            seen.add(f)
            stack.append((f, True))
            for a in reversed(f.args):
                if a not in seen:
                    stack.append((a, False))


_TABLE: dict[tuple, Formula] = {}


def _make(op: str, args: tuple[Formula, ...] = (), name: str = "") -> Formula:
    k = (op, args, name)
    f = _TABLE.get(k)
    if f is not None:
        return f
    f = object.__new__(Formula)
    object.__setattr__(f, "op", op)
    object.__setattr__(f, "args", args)
    object.__setattr__(f, "name", name)
    object.__setattr__(f, "size", 1 + sum(a.size for a in args))
    object.__setattr__(f, "_hash", hash(k))
    if op == AP_OP:
        key = name
    elif not args:
        key = op
    else:
        key = op + "(" + ",".join(a._key for a in args) + ")"
    object.__setattr__(f, "_key", key)
    _TABLE[k] = f
    return f


def _rebuild(op: str, args: tuple[Formula, ...], name: str) -> Formula:
    return _make(op, args, name)


TRUE = _make(TRUE_OP)
FALSE = _make(FALSE_OP)


def ap(name: str) -> Formula:
    """The atomic proposition ``name``."""
    return _make(AP_OP, (), name)


def Not(f: Formula) -> Formula:
    return _make(NOT, (f,))


def X(f: Formula) -> Formula:
    return _make(NEXT, (f,))


def F(f: Formula) -> Formula:
    return _make(EVENTUALLY, (f,))


def G(f: Formula) -> Formula:
    return _make(ALWAYS, (f,))


def _nary(op: str, fs: Iterable[Formula], unit: Formula) -> Formula:
    flat: list[Formula] = []
    for f in fs:
        if f.op == op:
            flat.extend(f.args)
        else:
            flat.append(f)
    if not flat:
        return unit
    if len(flat) == 1:
        return flat[0]
    return _make(op, tuple(flat))


def And(*fs: Formula) -> Formula:
    """Conjunction, flattened (``And()`` is true, ``And(a)`` is a)."""
    return _nary(AND, fs, TRUE)


def Or(*fs: Formula) -> Formula:
    """Disjunction, flattened (``Or()`` is false, ``Or(a)`` is a)."""
    return _nary(OR, fs, FALSE)


def binary(op: str, left: Formula, right: Formula) -> Formula:
    """A binary operator: one of ``xor -> <-> U R W M`` (``&``/``|`` go to And/Or)."""
    if op == AND:
        return And(left, right)
    if op == OR:
        return Or(left, right)
    if op not in BINARY:
        raise ValueError(f"binary: unknown operator {op!r}")
    return _make(op, (left, right))


def U(a: Formula, b: Formula) -> Formula:
    return _make(UNTIL, (a, b))


def R(a: Formula, b: Formula) -> Formula:
    return _make(RELEASE, (a, b))


def W(a: Formula, b: Formula) -> Formula:
    return _make(WEAK_UNTIL, (a, b))


def M(a: Formula, b: Formula) -> Formula:
    return _make(STRONG_RELEASE, (a, b))


def Implies(a: Formula, b: Formula) -> Formula:
    return _make(IMPLIES, (a, b))


def Equiv(a: Formula, b: Formula) -> Formula:
    return _make(EQUIV, (a, b))


def Xor(a: Formula, b: Formula) -> Formula:
    return _make(XOR, (a, b))


def rebuild(f: Formula, args: Iterable[Formula]) -> Formula:
    """``f``'s operator applied to new operands."""
    args = tuple(args)
    if f.op == AND:
        return And(*args)
    if f.op == OR:
        return Or(*args)
    if not args:
        return f
    return _make(f.op, args, f.name)


def atomic_propositions(formula: Formula) -> frozenset[str]:
    """The names of the atomic propositions occurring in ``formula``."""
    return frozenset(g.name for g in formula.subformulas() if g.op == AP_OP)


def always_operand(formula: Formula, op: str) -> str | None:
    """``x`` where ``formula`` is ``G op(x, ...)`` with ``x`` an atomic proposition, else None.

    The shape of a norm: ``G !x`` (``op`` NOT), ``G (x -> ...)`` (IMPLIES).
    """
    if formula.op != ALWAYS or formula.args[0].op != op:
        return None
    operand = formula.args[0].args[0]
    return operand.name if operand.op == AP_OP else None


def _level(f: Formula) -> int:
    if not f.args:
        return _ATOM_LEVEL
    if f.op in UNARY:
        return _UNARY_LEVEL
    return _LEVEL[f.op]


def to_spot(f: Formula) -> str:
    """Spot's syntax with minimal parentheses (reparses to the same formula)."""
    memo: dict[Formula, str] = {}

    def wrap(g: Formula, need: bool) -> str:
        s = go(g)
        return f"({s})" if need else s

    def go(g: Formula) -> str:
        s = memo.get(g)
        if s is not None:
            return s
        op = g.op
        if op == AP_OP:
            s = g.name
        elif not g.args:
            s = op
        elif op in UNARY:
            a = g.args[0]
            inner = wrap(a, _level(a) < _UNARY_LEVEL)
            s = f"!{inner}" if op == NOT else f"{op} {inner}"
        elif op in NARY:
            lv = _LEVEL[op]
            s = f" {op} ".join(wrap(a, _level(a) <= lv) for a in g.args)
        else:
            lv = _LEVEL[op]
            left, right = g.args
            if op == XOR:  # left-associative
                ls, rs = wrap(left, _level(left) < lv), wrap(right, _level(right) <= lv)
            else:  # right-associative
                ls, rs = wrap(left, _level(left) <= lv), wrap(right, _level(right) < lv)
            s = f"{ls} {op} {rs}"
        memo[g] = s
        return s

    return go(f)


def to_spin(f: Formula) -> str:
    """Spin's LTL syntax, fully parenthesised; ``W``, ``M`` and ``xor`` are expanded."""

    def go(g: Formula) -> str:
        op = g.op
        if op == AP_OP:
            return g.name
        if op == TRUE_OP:
            return "true"
        if op == FALSE_OP:
            return "false"
        if op in UNARY:
            sym = {NOT: "!", NEXT: "X", EVENTUALLY: "<>", ALWAYS: "[]"}[op]
            return f"{sym}({go(g.args[0])})"
        if op in NARY:
            sym = " && " if op == AND else " || "
            return "(" + sym.join(go(a) for a in g.args) + ")"
        a, b = (go(x) for x in g.args)
        if op == IMPLIES:
            return f"(({a}) -> ({b}))"
        if op == EQUIV:
            return f"(({a}) <-> ({b}))"
        if op == XOR:
            return f"(!(({a}) <-> ({b})))"
        if op == UNTIL:
            return f"(({a}) U ({b}))"
        if op == RELEASE:
            return f"(({a}) V ({b}))"
        if op == WEAK_UNTIL:
            return f"((({a}) U ({b})) || ([]({a})))"
        if op == STRONG_RELEASE:
            return f"(({b}) U (({a}) && ({b})))"
        raise AssertionError(op)

    return go(f)
