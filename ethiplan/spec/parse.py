"""Text to raw sections: the Lark grammar, its positions, and its syntax errors.

:func:`parse_sections` turns ``.eth`` text into a tuple of :class:`RawSection`
(every value still a located token); ``validate.py`` gives them meaning. A
syntax error becomes a :class:`~ethiplan.errors.SpecError` pointing at the
offending text, with what could have come there as the hint; the user never
sees a Lark token, tree or exception.
"""

from __future__ import annotations

import re

import difflib
import functools
from dataclasses import dataclass
from typing import Any

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken, VisitError

from ethiplan.errors import SourceLocation, SpecError
from ethiplan.spec.model import Span

SECTIONS = (
    "name",
    "map",
    "start",
    "labels",
    "actions",
    "motion",
    "observation",
    "task",
    "hard",
    "soft",
    "rewards",
    "training",
)
"""Section keywords, in the order the README documents them."""

# What a regex terminal is called in an error message.
_TERMINAL_NAMES = {
    "STRING": 'a quoted string ("...")',
    "INT": "an integer",
    "NUMBER": "a number",
    "NAME": "a name",
    "SYMBOL": "a region symbol",
    "LABEL_HEAD": "a label ('name:')",
    "MAP_BODY": "a map block ('{ ... }')",
    "LTL_TEXT": "an LTL formula on the same line",
    "_NEIGHBOURS": "'neighbours'",
    "$END": "the end of the file",
}


@dataclass(frozen=True)
class Tok:
    """A piece of source text and where it stands."""

    value: str
    span: Span
    kind: str = ""

    def location(self) -> SourceLocation:
        return location_of(self.span)


@dataclass(frozen=True)
class RawSection:
    """One section as written: its keyword, position, and located value.

    ``value`` by ``kind``: name -> Tok (the unquoted string); map -> rows
    (tuple of tuples of Tok); start -> ``"random"`` or a tuple of
    ``(row Tok, column Tok, cell Span)``; labels -> tuple of ``(name Tok,
    symbols tuple of Tok)``; actions -> Tok; motion -> ``None`` (deterministic)
    or the slip Tok; observation -> ``(accuracy Tok, neighbours Tok | None)``;
    task, hard -> Tok (the formula text, stripped); soft -> ``(label Tok,
    reward Tok)``; rewards, training -> tuple of ``(key Tok, value Tok)`` where
    the value's ``kind`` is ``NUMBER``, ``NAME`` or ``STRING``.
    """

    kind: str
    span: Span
    value: Any


def location_of(span: Span) -> SourceLocation:
    """A caret location for a span (the first line of a multi-line span)."""
    length = span.end_column - span.column if span.end_line == span.line else 1
    return SourceLocation(span.line, span.column, max(1, length))


def _span(tok: Token) -> Span:
    return Span(tok.line, tok.column, tok.end_line, tok.end_column)


def _tok(tok: Token) -> Tok:
    return Tok(str(tok), _span(tok), tok.type)


@functools.lru_cache(maxsize=1)
def parser() -> Lark:
    """The spec parser, built once on first use (about 50 ms)."""
    return Lark.open(
        "grammar.lark",
        rel_to=__file__,
        parser="lalr",
        propagate_positions=True,
        maybe_placeholders=False,
    )


def _unquote(text: str) -> str:
    """The value of a STRING token: ``\\"`` and ``\\\\`` are escapes, nothing else."""
    out, i, body = [], 0, text[1:-1]
    while i < len(body):
        if body[i] == "\\" and i + 1 < len(body) and body[i + 1] in '"\\':
            out.append(body[i + 1])
            i += 2
        else:
            out.append(body[i])
            i += 1
    return "".join(out)


_WORD = re.compile(r"\S+")


def _map_rows(tok: Token, path: str, source: str) -> tuple[tuple[Tok, ...], ...]:
    """Split a MAP_BODY token into rows of located cell tokens (a line at a time)."""
    text = str(tok)
    rows: list[tuple[Tok, ...]] = []
    for k, body in enumerate(text[1:-1].split("\n")):
        line = tok.line + k
        base = tok.column + 1 if k == 0 else 1  # the column of the line's first character
        current = []
        for m in _WORD.finditer(body):
            word, col = m.group(), base + m.start()
            if "{" in word:
                raise SpecError(
                    "the map block is not closed before this '{'",
                    path=path,
                    source=source,
                    location=SourceLocation(line, col + word.index("{")),
                    hint="end the map with '}' on its own line before the next section",
                )
            current.append(Tok(word, Span(line, col, line, col + len(word)), "CELL"))
        if current:
            rows.append(tuple(current))
    return tuple(rows)


@v_args(meta=True)
class _ToSections(Transformer):
    """Tree -> RawSection values; every token keeps its position."""

    def __init__(self, path: str, source: str) -> None:
        super().__init__()
        self.path = path
        self.source = source

    def _section(self, kind: str, meta: Any, value: Any) -> RawSection:
        return RawSection(kind, Span(meta.line, meta.column, meta.end_line, meta.end_column), value)

    def start(self, meta: Any, items: list) -> tuple[RawSection, ...]:
        return tuple(items)

    def name_section(self, meta: Any, items: list) -> RawSection:
        (tok,) = items
        return self._section("name", meta, Tok(_unquote(str(tok)), _span(tok), "STRING"))

    def map_section(self, meta: Any, items: list) -> RawSection:
        (tok,) = items
        return self._section("map", meta, _map_rows(tok, self.path, self.source))

    def start_random(self, meta: Any, items: list) -> RawSection:
        return self._section("start", meta, "random")

    def start_cells(self, meta: Any, items: list) -> RawSection:
        return self._section("start", meta, tuple(items))

    def cell(self, meta: Any, items: list) -> tuple[Tok, Tok, Span]:
        row, column = items
        return _tok(row), _tok(column), Span(meta.line, meta.column, meta.end_line, meta.end_column)

    def labels_section(self, meta: Any, items: list) -> RawSection:
        return self._section("labels", meta, tuple(items))

    def label_def(self, meta: Any, items: list) -> tuple[Tok, tuple[Tok, ...]]:
        head, *symbols = items
        name = str(head).rstrip(":").rstrip()
        span = Span(head.line, head.column, head.line, head.column + len(name))
        return Tok(name, span, "LABEL"), tuple(_tok(s) for s in symbols)

    def actions_section(self, meta: Any, items: list) -> RawSection:
        return self._section("actions", meta, _tok(items[0]))

    def motion_deterministic(self, meta: Any, items: list) -> RawSection:
        return self._section("motion", meta, None)

    def motion_slip(self, meta: Any, items: list) -> RawSection:
        return self._section("motion", meta, _tok(items[0]))

    def observation_section(self, meta: Any, items: list) -> RawSection:
        accuracy = _tok(items[0])
        neighbours = _tok(items[1]) if len(items) > 1 else None
        return self._section("observation", meta, (accuracy, neighbours))

    def _formula(self, kind: str, meta: Any, tok: Token) -> RawSection:
        raw = str(tok)
        lead = len(raw) - len(raw.lstrip())
        text = raw.strip()
        column = tok.column + lead
        return self._section(kind, meta, Tok(text, Span(tok.line, column, tok.line, column + len(text)), "LTL"))

    def task_section(self, meta: Any, items: list) -> RawSection:
        return self._formula("task", meta, items[0])

    def hard_section(self, meta: Any, items: list) -> RawSection:
        return self._formula("hard", meta, items[0])

    def soft_section(self, meta: Any, items: list) -> RawSection:
        label, reward = items
        return self._section("soft", meta, (_tok(label), _tok(reward)))

    def rewards_section(self, meta: Any, items: list) -> RawSection:
        return self._section("rewards", meta, tuple(items))

    def training_section(self, meta: Any, items: list) -> RawSection:
        return self._section("training", meta, tuple(items))

    def setting(self, meta: Any, items: list) -> tuple[Tok, Tok]:
        key, value = items
        if value.type == "STRING":
            return _tok(key), Tok(_unquote(str(value)), _span(value), "STRING")
        return _tok(key), _tok(value)


def parse_sections(text: str, path: str = "<spec>") -> tuple[RawSection, ...]:
    """Parse ``.eth`` text into its sections, in source order.

    Raises:
        SpecError: the text does not follow the grammar.
    """
    try:
        tree = parser().parse(text)
    except UnexpectedInput as exc:
        raise syntax_error(exc, text, path) from None
    try:
        return _ToSections(path, text).transform(tree)
    except VisitError as exc:
        if isinstance(exc.orig_exc, SpecError):
            raise exc.orig_exc from None
        raise


# --- syntax errors ------------------------------------------------------------


def _describe_terminal(name: str) -> str:
    if name in _TERMINAL_NAMES:
        return _TERMINAL_NAMES[name]
    term = parser().get_terminal(name)
    if term.pattern.type == "str":
        return f"'{term.pattern.value}'"
    return name.lower()  # pragma: no cover - every regex terminal is named above


def _describe_token(tok: Token) -> str:
    if tok.type == "$END":
        return "end of file"
    value = str(tok)
    if tok.type in ("NAME", "SYMBOL"):
        return f"name '{value}'" if tok.type == "NAME" else f"symbol '{value}'"
    if tok.type in ("INT", "NUMBER"):
        return f"number '{value}'"
    if tok.type == "LTL_TEXT":
        return f"text '{value.strip()}'"
    if tok.type == "MAP_BODY":
        return "'{'"
    return f"'{value.strip()}'"


def _section_keywords() -> set[str]:
    names = set()
    for term in parser().terminals:
        if term.pattern.type == "str" and term.pattern.value in SECTIONS:
            names.add(term.name)
    return names


def _expected_hint(expected: set[str], got: str | None) -> str | None:
    """Say what could have come: section keywords collapse to one phrase."""
    expected = {e for e in expected if not e.startswith("__IGNORE")}
    sections = _section_keywords()
    parts = []
    want_section = sections <= expected
    if want_section:
        parts.append("a section (" + ", ".join(SECTIONS) + ")")
        expected -= sections
    parts.extend(sorted(_describe_terminal(e) for e in expected))
    if not parts:
        return None
    hint = "expected " + (parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " or " + parts[-1])
    if got and want_section and got not in SECTIONS:
        close = difflib.get_close_matches(got, SECTIONS, n=1)
        if close:
            hint += f"; did you mean '{close[0]}'?"
    return hint


# Common mistakes, keyed by the set of terminals the parser wanted: a clearer
# message than "unexpected X" (the Lark idea of match_examples, but keyed on
# the parser state's expectations, which is stable under grammar edits).
_FRIENDLY: tuple[tuple[frozenset[str], str, str], ...] = (
    (frozenset({"LTL_TEXT"}), "missing LTL formula", "write the formula on the same line as its keyword, e.g. task G F goal"),
    (frozenset({"STRING"}), "the name must be a quoted string", 'e.g. name "Patrol the depot"'),
    (frozenset({"MAP_BODY"}), "expected the map block", "write the map as map { rows of cells } and close it with '}'"),
    (frozenset({"LPAR", "RANDOM"}), "expected a start cell", "write start (row, column), a list of cells, or start random"),
)


def syntax_error(exc: UnexpectedInput, text: str, path: str) -> SpecError:
    """A located, friendly SpecError for a Lark parse or lex error."""
    line = exc.line if isinstance(exc.line, int) and exc.line > 0 else 1
    column = exc.column if isinstance(exc.column, int) and exc.column > 0 else 1
    if isinstance(exc, UnexpectedToken):
        tok = exc.token
        expected = set(exc.accepts or exc.expected or ())
        if tok.type == "$END":
            line, column = end_position(text)
            length = 1
        else:
            length = max(1, len(str(tok).strip()))
            if tok.type == "LTL_TEXT":  # the token starts with blanks
                column += len(str(tok)) - len(str(tok).lstrip())
        got = str(tok) if tok.type in ("NAME", "SYMBOL") else None
        message = f"unexpected {_describe_token(tok)}"
        hint = _expected_hint(expected, got)
        for wanted, friendly, friendly_hint in _FRIENDLY:
            if expected and expected <= wanted | {"$END"} and wanted <= expected | {"$END"}:
                message, hint = f"{friendly}, found {_describe_token(tok)}", friendly_hint
        if "MAP_BODY" in expected and str(tok) == "{":
            message, hint = "the map block is never closed", "end the map with '}'"
        if "LABEL_HEAD" in expected and tok.type in ("NAME", "SYMBOL", "INT", "NUMBER"):
            message = f"expected a label name followed by ':', found {_describe_token(tok)}"
            hint = "a label is written  name: region region ...  e.g.  hazard: 1 2"
        if tok.type != "$END" and _after_formula_line(text, tok):
            hint = (hint + "; " if hint else "") + "a formula must fit on its keyword's line"
        if tok.type != "$END" and _unclosed_block_before(text, tok):
            hint = (hint + "; " if hint else "") + "is a '}' missing before this line?"
        if tok.type == "LABEL_HEAD" and "LABEL_HEAD" not in expected:
            hint = (hint + "; " if hint else "") + "labels go inside labels { ... }"
    elif isinstance(exc, UnexpectedCharacters):
        ch = text[exc.pos_in_stream] if 0 <= exc.pos_in_stream < len(text) else ""
        expected = set(exc.allowed or ())
        length = 1
        message = f"unexpected character {ch!r}"
        hint = _expected_hint(expected, None)
        if ch == "{" and "MAP_BODY" in expected:
            message, hint = "the map block is never closed", "end the map with '}'"
        elif ch == '"':
            message, hint = "unterminated string", 'close the string with " on the same line'
        elif ch == "-" and expected & {"INT", "NUMBER"}:
            hint = "write negative numbers without a space, e.g. -0.3"
    else:  # pragma: no cover - UnexpectedEOF is not raised by LALR
        message, hint, length = "unexpected end of file", None, 1
    return SpecError(message, path=path, source=text, location=SourceLocation(line, column, length), hint=hint)


def _after_formula_line(text: str, tok: Token) -> bool:
    """Whether ``tok`` starts the line right after a task/hard line (a wrapped formula)."""
    lines = text.split("\n")
    if not (isinstance(tok.line, int) and 2 <= tok.line <= len(lines)):
        return False
    if lines[tok.line - 1][: tok.column - 1].strip():
        return False
    previous = lines[tok.line - 2].split()
    return bool(previous) and previous[0] in ("task", "hard") and str(tok).strip() not in SECTIONS


def _unclosed_block_before(text: str, tok: Token) -> bool:
    """Whether ``tok`` sits on a line that starts with a section keyword inside an open block."""
    lines = text.split("\n")
    if not (isinstance(tok.line, int) and 1 <= tok.line <= len(lines)):
        return False
    words = lines[tok.line - 1].split()
    if not words or words[0] not in SECTIONS or tok.column == 1:
        return False
    before = "\n".join(lines[: tok.line - 1])
    return before.count("{") > before.count("}")


def end_position(text: str) -> tuple[int, int]:
    """Line and column just after the last non-blank character."""
    stripped = text.rstrip()
    if not stripped:
        return 1, 1
    lines = stripped.split("\n")
    return len(lines), len(lines[-1].expandtabs(1)) + 1
