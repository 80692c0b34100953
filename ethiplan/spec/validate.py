"""Raw sections to a :class:`~ethiplan.spec.model.Spec`: every semantic check.

Each check raises a :class:`~ethiplan.errors.SpecError` located at the text it
is about, with a hint where one helps (the declared names for an unknown one,
the row lengths of a ragged map). The checks run section by section in a fixed
order (the map first: labels and start cells refer to it; the formulas last:
they refer to the labels), so the first problem reported is stable.
"""

from __future__ import annotations

import difflib
import math
import re
from pathlib import PurePath
from typing import Any

from ethiplan.errors import LtlSyntaxError, SourceLocation, SpecError
from ethiplan.spec import options as training_options
from ethiplan.spec.model import (
    FRONTIERS,
    Cell,
    Grid,
    LabelDef,
    LtlText,
    Motion,
    Observation,
    Rewards,
    SoftNorm,
    Span,
    Spec,
)
from ethiplan.spec.parse import RawSection, Tok, end_position, location_of

REPEATABLE = frozenset({"hard", "soft"})
_CELL = re.compile(r"[.#]|[A-Za-z0-9_]+")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
REWARD_KEYS = {"accept": "R_acc of eq. (6)", "step": "the cost of every action",
               "frontier": "task or all: which acceptance sets earn R_acc"}

# A missing section's error says what a minimal one looks like.
_MISSING_HINTS = {
    "map": "add a map, e.g.  map { . . g }  (one row per line: '.' free, '#' obstacle, other names regions)",
    "start": "add e.g.  start (0, 0)  (row, column; row 0 is the top row), or  start random",
    "task": "add the task in LTL, e.g.  task G F goal",
}


class _Checker:
    def __init__(self, path: str, source: str) -> None:
        self.path = path
        self.source = source

    def error(self, message: str, where: Tok | Span | SourceLocation | None, hint: str | None = None) -> SpecError:
        if isinstance(where, Tok):
            where = where.span
        if isinstance(where, Span):
            where = location_of(where)
        if where is None:
            where = SourceLocation(*end_position(self.source))
        return SpecError(message, path=self.path, source=self.source, location=where, hint=hint)

    def keyword(self, section: RawSection) -> SourceLocation:
        return SourceLocation(section.span.line, section.span.column, len(section.kind))

    def number(self, tok: Tok, what: str, *, low: float | None = None, high: float | None = None) -> float:
        value = float(tok.value)
        if not math.isfinite(value):
            raise self.error(f"{what} must be a finite number, got {tok.value}", tok)
        if (low is not None and value < low) or (high is not None and value > high):
            rng = f"in [{low:g}, {high:g}]" if low is not None and high is not None else f"at least {low:g}"
            raise self.error(f"{what} must be {rng}, got {tok.value}", tok)
        return value


def _did_you_mean(word: str, options: list[str] | tuple[str, ...]) -> str:
    close = difflib.get_close_matches(word, list(options), n=1)
    return f"did you mean '{close[0]}'? " if close else ""


def build_spec(sections: tuple[RawSection, ...], *, path: str = "<spec>", source: str = "") -> Spec:
    """Check the sections' meaning and build the Spec.

    Raises:
        SpecError: the first problem found, located in ``source``.
    """
    ck = _Checker(path, source)
    by_kind: dict[str, list[RawSection]] = {}
    for section in sections:
        earlier = by_kind.setdefault(section.kind, [])
        if earlier and section.kind not in REPEATABLE:
            raise ck.error(
                f"duplicate '{section.kind}' section",
                ck.keyword(section),
                f"'{section.kind}' was first given at line {earlier[0].span.line}; each section appears at most once "
                "(only 'hard' and 'soft' repeat)",
            )
        earlier.append(section)

    def one(kind: str) -> RawSection | None:
        return by_kind[kind][0] if kind in by_kind else None

    def required(kind: str) -> RawSection:
        # Checked where first needed, so a broken map is reported before a missing task.
        if kind not in by_kind:
            raise ck.error(f"missing '{kind}' section", None, _MISSING_HINTS[kind])
        return by_kind[kind][0]

    grid = _grid(ck, required("map"))
    labels = _labels(ck, one("labels"), grid)
    start = _start(ck, required("start"), grid)
    actions = _actions(ck, one("actions"))
    motion = _motion(ck, one("motion"))
    observation = _observation(ck, one("observation"))
    rewards = _rewards(ck, one("rewards"))
    names = tuple(label.name for label in labels)
    soft = _soft(ck, by_kind.get("soft", []), names)
    training = _training(ck, one("training"))
    automaton = _automaton_task(ck, required("task"))
    task = LtlText(required("task").value.value, required("task").value.span) if automaton else \
        _formula(ck, required("task"), names)
    hard = tuple(_formula(ck, section, names) for section in by_kind.get("hard", []))
    name_section = one("name")
    if name_section is not None:
        name = name_section.value.value.strip()
        if not name:
            raise ck.error("the spec's name is empty", name_section.value)
    else:
        name = PurePath(path).stem if path != "<spec>" else "unnamed"
    return Spec(
        name=name,
        grid=grid,
        start=start,
        labels=labels,
        actions=actions,
        motion=motion,
        observation=observation,
        task=task,
        hard=hard,
        soft=soft,
        rewards=rewards,
        training=training,
        automaton=automaton,
        path=path,
        source=source,
        spans={kind: found[0].span for kind, found in by_kind.items()},
    )


def _grid(ck: _Checker, section: RawSection) -> Grid:
    rows: tuple[tuple[Tok, ...], ...] = section.value
    if not rows:
        raise ck.error("empty map", ck.keyword(section), "write the rows of cells between the braces: . free, # obstacle, other names regions")
    for row in rows:
        for tok in row:
            if not _CELL.fullmatch(tok.value):
                hint = "a cell is '.' (free), '#' (obstacle) or a region name (letters, digits, '_')"
                if tok.value.startswith("#"):
                    hint += "; inside map { } '#' is an obstacle, so comments cannot go there"
                raise ck.error(f"invalid cell symbol '{tok.value}'", tok, hint)
    width = len(rows[0])
    for row in rows[1:]:
        if len(row) != width:
            lengths = ", ".join(str(len(r)) for r in rows)
            first, last = row[0].span, row[-1].span
            where = SourceLocation(first.line, first.column, last.end_column - first.column)
            raise ck.error(
                f"ragged map: this row has {_cells(len(row))}, the first row has {_cells(width)}",
                where,
                f"every row needs the same number of cells; row lengths: {lengths}",
            )
    grid = Grid(tuple(tuple(tok.value for tok in row) for row in rows))
    if not grid.free_cells:
        raise ck.error("the map has no free cell", ck.keyword(section), "'.' and region names are free cells; '#' is an obstacle")
    return grid


def _labels(ck: _Checker, section: RawSection | None, grid: Grid) -> tuple[LabelDef, ...]:
    if section is None:
        return ()
    regions = grid.regions
    known = ", ".join(regions) if regions else "none (the map has only '.' and '#')"
    out: list[LabelDef] = []
    seen: dict[str, Tok] = {}
    for name, symbols in section.value:
        if not _IDENT.fullmatch(name.value):
            raise ck.error(
                f"invalid label name '{name.value}'",
                name,
                "a label name is an atomic proposition: a letter or '_', then letters, digits or '_'",
            )
        if name.value in seen:
            raise ck.error(f"duplicate label '{name.value}'", name, f"first declared at line {seen[name.value].span.line}")
        _check_ap_name(ck, name)
        seen[name.value] = name
        if not symbols:
            raise ck.error(f"label '{name.value}' names no region", name, f"list its regions after the colon; regions of the map: {known}")
        listed: set[str] = set()
        for sym in symbols:
            if sym.value not in regions:
                raise ck.error(
                    f"unknown cell symbol '{sym.value}' in label '{name.value}'",
                    sym,
                    _did_you_mean(sym.value, regions) + f"regions of the map: {known}",
                )
            if sym.value in listed:
                raise ck.error(f"region '{sym.value}' listed twice in label '{name.value}'", sym)
            listed.add(sym.value)
        span = Span(name.span.line, name.span.column, symbols[-1].span.end_line, symbols[-1].span.end_column)
        out.append(LabelDef(name.value, tuple(s.value for s in symbols), span))
    return tuple(out)


def _check_ap_name(ck: _Checker, name: Tok) -> None:
    """A label must read as itself in LTL (not 'F', 'true', 'xor', ...)."""
    from ethiplan.ltl import atomic_propositions, parse_ltl

    try:
        formula = parse_ltl(name.value)
    except LtlSyntaxError:
        formula = None
    if formula is None or atomic_propositions(formula) != frozenset({name.value}):
        message = (
            f"label name '{name.value}' is an LTL keyword"
            if formula is None or not atomic_propositions(formula)
            else f"label name '{name.value}' reads as '{formula}' in LTL"
        )
        raise ck.error(
            message, name, "LTL reserves true, false, xor and the operators X F G U R W M; pick another name"
        )


def _start(ck: _Checker, section: RawSection, grid: Grid) -> tuple[Cell, ...] | str:
    if section.value == "random":
        return "random"
    cells: list[Cell] = []
    for row_tok, col_tok, span in section.value:
        cell = (int(row_tok.value), int(col_tok.value))
        if not grid.in_bounds(cell):
            raise ck.error(
                f"start {_fmt(cell)} is off the map",
                span,
                f"the map has rows 0..{grid.height - 1} and columns 0..{grid.width - 1}; a cell is (row, column), row 0 at the top",
            )
        if not grid.is_free(cell):
            swapped = (cell[1], cell[0])
            hint = "a cell is (row, column), row 0 at the top"
            if grid.is_free(swapped):
                hint += f"; did you mean {_fmt(swapped)}?"
            raise ck.error(f"start {_fmt(cell)} is on an obstacle", span, hint)
        if cell in cells:
            raise ck.error(f"start {_fmt(cell)} is listed twice", span)
        cells.append(cell)
    return tuple(cells)


def _cells(n: int) -> str:
    return f"{n} cell{'s' if n != 1 else ''}"


def _fmt(cell: Cell) -> str:
    return f"({cell[0]}, {cell[1]})"


def _actions(ck: _Checker, section: RawSection | None) -> int:
    if section is None:
        return 4
    tok: Tok = section.value
    value = int(tok.value)
    if value not in (4, 8):
        raise ck.error(f"actions must be 4 or 8, got {tok.value}", tok, "4: up, down, left, right; 8 adds the diagonals")
    return value


def _motion(ck: _Checker, section: RawSection | None) -> Motion:
    if section is None or section.value is None:
        return Motion()
    return Motion(ck.number(section.value, "the slip probability", low=0.0, high=1.0))


def _observation(ck: _Checker, section: RawSection | None) -> Observation:
    if section is None:
        return Observation()
    accuracy_tok, neighbours_tok = section.value
    accuracy = ck.number(accuracy_tok, "the observation probability", low=0.0, high=1.0)
    neighbours = 4
    if neighbours_tok is not None:
        neighbours = int(neighbours_tok.value)
        if neighbours not in (4, 8):
            raise ck.error(f"neighbours must be 4 or 8, got {neighbours_tok.value}", neighbours_tok)
    return Observation(accuracy, neighbours)


def _rewards(ck: _Checker, section: RawSection | None) -> Rewards:
    if section is None:
        return Rewards()
    values: dict[str, float] = {}
    for key, value in section.value:
        if key.value not in REWARD_KEYS:
            raise ck.error(
                f"unknown reward '{key.value}'",
                key,
                _did_you_mean(key.value, tuple(REWARD_KEYS)) + "rewards are: " + ", ".join(f"{k} ({d})" for k, d in REWARD_KEYS.items()),
            )
        if key.value in values:
            raise ck.error(f"reward '{key.value}' given twice", key)
        if key.value == "frontier":
            if value.value not in FRONTIERS:
                raise ck.error(f"frontier must be task or all, got {value.value!r}", value,
                               "task: the task's acceptance sets earn R_acc and the hard norms' sets close each "
                               "round (the default); all: one frontier over every set, eq. (6) as written")
            values["frontier"] = value.value
            continue
        if value.kind != "NUMBER":
            raise ck.error(f"reward '{key.value}' must be a number, got {value.value!r}", value)
        values[key.value] = ck.number(value, f"reward '{key.value}'")
    return Rewards(**values)


def _soft(ck: _Checker, sections: list[RawSection], names: tuple[str, ...]) -> tuple[SoftNorm, ...]:
    out: list[SoftNorm] = []
    seen: dict[str, int] = {}
    for section in sections:
        label, reward = section.value
        if label.value not in names:
            declared = ", ".join(names) if names else "none"
            raise ck.error(
                f"unknown label '{label.value}' in soft norm",
                label,
                _did_you_mean(label.value, names) + f"declared labels: {declared}",
            )
        if label.value in seen:
            raise ck.error(
                f"second soft norm on label '{label.value}'",
                label,
                f"the first is at line {seen[label.value]}; give each label one soft reward",
            )
        seen[label.value] = label.span.line
        value = ck.number(reward, "a soft norm's reward")
        out.append(SoftNorm(label.value, value, section.span))
    return tuple(out)


def _training(ck: _Checker, section: RawSection | None) -> dict[str, Any]:
    values = training_options.defaults()
    if section is None:
        return values
    given: dict[str, Tok] = {}
    for key, value in section.value:
        if key.value in given:
            raise ck.error(f"training option '{key.value}' given twice", key, f"first given at line {given[key.value].span.line}")
        try:
            values[key.value] = training_options.spec_value(key.value, value.value, value.kind)
        except training_options.OptionError as exc:
            where = key if key.value not in training_options.SPEC_OPTIONS else value
            raise ck.error(exc.message, where, exc.hint) from None
        given[key.value] = key
    problem = training_options.cross_check(values)
    if problem is not None:
        key, message = problem
        where = given.get(key) or next(iter(given.values()), None)
        raise ck.error(message, where if where is not None else ck.keyword(section))
    return values


_AUTOMATON = re.compile(r'automaton\s*(?=")')
_QUOTED = re.compile(r'"((?:[^"\\]|\\.)*)"\s*$')


def _automaton_task(ck: _Checker, section: RawSection) -> str | None:
    """``task automaton "FILE.hoa"``: the file, resolved against the spec's folder
    (read later, by :mod:`ethiplan.automata.imported`); None for an LTL task."""
    from pathlib import Path

    tok: Tok = section.value
    m = _AUTOMATON.match(tok.value)
    if not m:
        return None
    q = _QUOTED.match(tok.value, m.end())
    if not q:
        where = SourceLocation(tok.span.line, tok.span.column + m.end(), len(tok.value) - m.end())
        raise ck.error("expected one quoted file name after 'automaton'", where,
                       'e.g.  task automaton "tasks/patrol.hoa"  (relative to the spec\'s folder)')
    file = Path(re.sub(r"\\(.)", r"\1", q.group(1)))
    if not file.is_absolute() and path_is_file(ck.path):
        file = Path(ck.path).parent / file
    if not file.is_file():
        where = SourceLocation(tok.span.line, tok.span.column + m.end(), len(q.group(0).rstrip()))
        raise ck.error(f"automaton file not found: {file}", where, "the path is relative to the spec's folder")
    return str(file)


def path_is_file(path: str) -> bool:
    """Whether a spec's ``path`` names a file (not ``<spec>`` or another placeholder)."""
    return not (path.startswith("<") and path.endswith(">"))


def _formula(ck: _Checker, section: RawSection, names: tuple[str, ...]) -> LtlText:
    from ethiplan.ltl import ap_occurrences, parse_ltl

    tok: Tok = section.value
    span = tok.span
    try:
        parse_ltl(tok.value)
    except LtlSyntaxError as exc:
        line = span.line + exc.line - 1
        column = span.column + exc.column - 1 if exc.line == 1 else exc.column
        hint = "expected " + ", ".join(exc.expected) if exc.expected else None
        raise ck.error(f"LTL syntax error: {exc.message}", SourceLocation(line, column, max(1, exc.length)), hint) from None
    except RecursionError:
        # The LTL parser's tree walk is recursive; a formula this deep is not a real one.
        raise ck.error("formula too deeply nested", tok, "split it into several hard norms") from None
    for ap, line, column in ap_occurrences(tok.value):
        if ap not in names:
            declared = ", ".join(names) if names else "none (add a labels section)"
            where = SourceLocation(span.line + line - 1, span.column + column - 1 if line == 1 else column, len(ap))
            raise ck.error(f"unknown proposition '{ap}'", where, _did_you_mean(ap, names) + f"declared labels: {declared}")
    return LtlText(tok.value, span)
