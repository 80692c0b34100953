"""Parse LTL in Spot's syntax (grammar: ``ltl.lark``, LALR).

Operators (Spot's precedence, lowest first): ``-> <->`` (right-associative,
also ``=>`` ``<=>``), ``|`` (``||`` ``\\/``), ``xor`` (``^``), ``&`` (``&&``
``/\\``), ``U R W M`` (right-associative; ``V`` is ``R``), then the unary
``! X F G`` (``~``, ``<>``, ``[]``). Constants ``true false`` (``1 0``);
propositions ``[a-z_][a-z0-9_]*``.
"""

from __future__ import annotations

from functools import lru_cache

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from ethiplan.errors import LtlSyntaxError
from ethiplan.ltl import formula as fm
from ethiplan.ltl.formula import Formula

_TOKEN_NAMES = {
    "IMPLIES": "'->'",
    "EQUIV": "'<->'",
    "OR": "'|'",
    "XOR": "'xor'",
    "CARET": "'^'",
    "AND": "'&'",
    "TEMPORAL_BINARY": "a binary temporal operator (U, R, W, M)",
    "NOT": "'!'",
    "NEXT": "'X'",
    "EVENTUALLY": "'F'",
    "ALWAYS": "'G'",
    "TRUE": "'true'",
    "ONE": "'1'",
    "FALSE": "'false'",
    "ZERO": "'0'",
    "AP": "an atomic proposition",
    "LPAR": "'('",
    "RPAR": "')'",
    "$END": "end of formula",
}

# The order in which expected tokens are listed (operands first, then operators).
_ORDER = ["AP", "TRUE", "FALSE", "LPAR", "NOT", "NEXT", "EVENTUALLY", "ALWAYS",
          "RPAR", "AND", "OR", "XOR", "IMPLIES", "EQUIV", "TEMPORAL_BINARY", "$END"]


@lru_cache(maxsize=1)
def _parser() -> Lark:
    return Lark.open("ltl.lark", rel_to=__file__, parser="lalr", lexer="basic",
                     propagate_positions=False, maybe_placeholders=False)


@v_args(inline=True)
class _ToFormula(Transformer):
    def true(self, _tok: Token) -> Formula:
        return fm.TRUE

    def false(self, _tok: Token) -> Formula:
        return fm.FALSE

    def ap(self, tok: Token) -> Formula:
        return fm.ap(str(tok))

    def not_(self, _op: Token, a: Formula) -> Formula:
        return fm.Not(a)

    def next(self, _op: Token, a: Formula) -> Formula:
        return fm.X(a)

    def eventually(self, _op: Token, a: Formula) -> Formula:
        return fm.F(a)

    def always(self, _op: Token, a: Formula) -> Formula:
        return fm.G(a)

    def and_(self, a: Formula, _op: Token, b: Formula) -> Formula:
        return fm.And(a, b)

    def or_(self, a: Formula, _op: Token, b: Formula) -> Formula:
        return fm.Or(a, b)

    def xor(self, a: Formula, _op: Token, b: Formula) -> Formula:
        return fm.Xor(a, b)

    def implies(self, a: Formula, _op: Token, b: Formula) -> Formula:
        return fm.Implies(a, b)

    def equiv(self, a: Formula, _op: Token, b: Formula) -> Formula:
        return fm.Equiv(a, b)

    def temporal_binary(self, a: Formula, op: Token, b: Formula) -> Formula:
        name = "R" if str(op) == "V" else str(op)
        return fm.binary(name, a, b)


def _expected_names(names: set[str] | frozenset[str]) -> tuple[str, ...]:
    # '1'/'0' and '^' are aliases: list each family once.
    keep = {n for n in names if n not in ("ONE", "ZERO", "CARET")}
    ordered = [n for n in _ORDER if n in keep] + sorted(keep - set(_ORDER))
    return tuple(_TOKEN_NAMES.get(n, n) for n in ordered)


def _describe(tok: Token) -> str:
    if tok.type == "$END":
        return "end of formula"
    if tok.type == "AP":
        return f"atomic proposition '{tok}'"
    return f"'{tok}'"


def _position(text: str, pos: int) -> tuple[int, int]:
    line = text.count("\n", 0, pos) + 1
    column = pos - (text.rfind("\n", 0, pos) + 1) + 1
    return line, column


def _syntax_error(text: str, err: UnexpectedInput) -> LtlSyntaxError:
    if isinstance(err, UnexpectedCharacters):
        char = text[err.pos_in_stream] if err.pos_in_stream < len(text) else ""
        if char.isalpha() and char.isupper():
            msg = f"unexpected character '{char}' (propositions are lower case: [a-z_][a-z0-9_]*)"
        else:
            msg = f"unexpected character '{char}'"
        return LtlSyntaxError(msg, err.line, err.column, 1, _accepts_after(text[: err.pos_in_stream]))
    if isinstance(err, UnexpectedToken):
        tok = err.token
        try:
            names = err.interactive_parser.accepts()
        except Exception:  # the precise set is a nicety; LALR's superset will do
            names = err.expected or set()
        expected = _expected_names(names)
        if tok.type == "$END":
            line, column = _position(text, len(text.rstrip()))
            if not text.strip():
                return LtlSyntaxError("empty formula", 1, 1, 1, expected)
            return LtlSyntaxError("unexpected end of formula", line, column, 1, expected)
        return LtlSyntaxError(f"unexpected {_describe(tok)}", tok.line, tok.column,
                              max(1, len(str(tok))), expected)
    return LtlSyntaxError(str(err), getattr(err, "line", 1) or 1, getattr(err, "column", 1) or 1)


def _accepts_after(prefix: str) -> tuple[str, ...]:
    """What may follow ``prefix`` (which lexes and parses so far)."""
    try:
        interactive = _parser().parse_interactive(prefix)
        interactive.exhaust_lexer()
        return _expected_names(interactive.accepts())
    except UnexpectedInput:
        return ()


def parse_ltl(text: str) -> Formula:
    """Parse an LTL formula in Spot's syntax.

    Raises:
        LtlSyntaxError: with a 1-based line and column relative to ``text``.
    """
    try:
        tree = _parser().parse(text)
        if isinstance(tree, Token):  # a bare atom is returned as its token
            return _ToFormula().transform(_wrap(tree))
        return _ToFormula().transform(tree)
    except UnexpectedInput as err:
        raise _syntax_error(text, err) from None
    except RecursionError:
        raise LtlSyntaxError("formula nested too deeply", 1, 1, 1) from None


def _wrap(tok: Token):
    from lark import Tree

    name = {"TRUE": "true", "ONE": "true", "FALSE": "false", "ZERO": "false", "AP": "ap"}[tok.type]
    return Tree(name, [tok])


def ap_occurrences(text: str) -> list[tuple[str, int, int]]:
    """Every atomic-proposition occurrence in ``text``: (name, line, column), 1-based.

    Raises:
        LtlSyntaxError: when ``text`` does not lex (a character outside the syntax).
    """
    try:
        return [(str(t), t.line, t.column) for t in _parser().lex(text) if t.type == "AP"]
    except UnexpectedInput as err:
        raise _syntax_error(text, err) from None
