"""The paper's path pictures (Figs. 3, 5-7) as text: one map panel per leg of a route.

:func:`draw_route` draws one map panel per leg of an
:class:`~ethiplan.eval.routes.Route`, side by side as the width allows, with
``<>^v`` arrows, the leg's end ``*``, violations ``X`` and one legend;
:func:`draw_comparison` puts a learned and an optimal cycle side by side.
Both return a :class:`Figure`: ``plain()`` for ASCII, ``segments()`` for rich
styles (as :class:`ethiplan.viz.text.Picture`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

from ethiplan.eval.episodes import regions_passed
from ethiplan.eval.routes import Leg, Route
from ethiplan.viz.text import STYLE_OVERLAY, STYLE_START, draw_map, legend_segments, path_overlay, plain_text
from ethiplan.spec.model import Cell, Spec

STYLE_VIOLATION = "bold bright_white on red"
STYLE_END = "bold bright_white on magenta"
VIOLATION = "X"
END = "*"


def _where(spec: Spec, cell: Cell) -> str:
    """A cell's name in a leg title: its labels, else its region, else its coordinates."""
    labels = sorted(spec.labels_of(cell))
    if labels:
        return "&".join(labels)
    sym = spec.grid.symbol(cell)
    return f"area {sym}" if sym != "." else f"({cell[0]},{cell[1]})"


@dataclass(frozen=True)
class Panel:
    """One map of a figure: a two-line header and the styled grid."""

    header: tuple[str, str]
    cells: tuple[tuple[tuple[str, str], ...], ...]


@dataclass(frozen=True)
class Figure:
    """Map panels side by side, one legend, notes (``plain()``/``segments()``)."""

    title: str
    panels: tuple[Panel, ...]
    legend: tuple[tuple[str, str, str], ...]
    notes: tuple[str, ...] = field(default=())
    width: int = 100

    def segments(self) -> Iterator[tuple[str, str]]:
        yield self.title + "\n\n", "bold"
        height = len(self.panels[0].cells)
        gridw = len(self.panels[0].cells[0])
        margin = len(str(height - 1))
        grid_chars = margin + 2 + 2 * gridw - 1
        colw = max([grid_chars] + [len(h) for p in self.panels for h in p.header])
        gap = 3
        per_row = max(1, (self.width + gap) // (colw + gap))
        for start in range(0, len(self.panels), per_row):
            row = self.panels[start:start + per_row]
            for line in (0, 1):
                for i, panel in enumerate(row):
                    text = panel.header[line]
                    yield text, "bold" if line == 0 else "dim"
                    if i + 1 < len(row):
                        yield " " * (colw - len(text) + gap), ""
                yield "\n", ""
            for i, _ in enumerate(row):
                header = " ".join(str(c % 10) for c in range(gridw))
                yield " " * (margin + 2) + header, "dim"
                if i + 1 < len(row):
                    yield " " * (colw - grid_chars + gap), ""
            yield "\n", ""
            for r in range(height):
                for i, panel in enumerate(row):
                    yield str(r).rjust(margin) + "  ", "dim"
                    for c, (glyph, style) in enumerate(panel.cells[r]):
                        yield glyph, style
                        if c + 1 < gridw:
                            yield " ", ""
                    if i + 1 < len(row):
                        yield " " * (colw - grid_chars + gap), ""
                yield "\n", ""
            yield "\n", ""
        yield from legend_segments(self.legend, self.notes)

    def plain(self) -> str:
        """The figure as plain ASCII text, trailing blanks removed."""
        return plain_text(self.segments())


def _arrow_style(base: str) -> str:
    """An arrow over a region keeps the region's colour as its background."""
    if base.startswith("bold ") and " on " not in base and base != "bold":
        return f"bold black on {base[5:]}"
    return STYLE_OVERLAY


def _both_ways(cells: Sequence[Cell]) -> dict[Cell, str]:
    """Cells left both ways along a line: ``=`` (left and right), ``|`` (up and down).

    A panel shows one glyph per cell; a corridor run there and back (a cycle
    drawn on one map) would otherwise show only the last direction.
    """
    moves: dict[Cell, set[tuple[int, int]]] = {}
    for here, there in zip(cells, cells[1:]):
        moves.setdefault(here, set()).add((there[0] - here[0], there[1] - here[1]))
    out = {}
    for cell, seen in moves.items():
        if {(0, -1), (0, 1)} <= seen:
            out[cell] = "="
        elif {(-1, 0), (1, 0)} <= seen:
            out[cell] = "|"
    return out


def _panel(spec: Spec, cells: Sequence[Cell], violations: Sequence[Cell], header: tuple[str, str],
           mark_start: bool) -> Panel:
    base = draw_map(spec)
    grid = [list(row) for row in base.cells]
    overlay = path_overlay(list(cells))
    both = _both_ways(cells)
    for (r, c), glyph in overlay.glyphs.items():
        glyph = both.get((r, c), glyph) if glyph != END else glyph
        style = STYLE_END if glyph == END else _arrow_style(grid[r][c][1])
        grid[r][c] = (glyph, style)
    if mark_start and cells:
        r, c = cells[0]
        grid[r][c] = ("@", STYLE_START)
    for r, c in violations:
        grid[r][c] = (VIOLATION, STYLE_VIOLATION)
    return Panel(header, tuple(tuple(row) for row in grid))


def _legend(spec: Spec) -> list[tuple[str, str, str]]:
    base = draw_map(spec).legend
    legend = [entry for entry in base if entry[0] != "@"]
    legend.insert(0, ("@", STYLE_START, "start of the route"))
    legend += [
        (">", STYLE_OVERLAY, "the route: the move made from that cell (^ v < >, / \\ diagonal, o stay; "
                             "= | both ways)"),
        (END, STYLE_END, "where the leg ends (task progress: a label reached, an accepting visit)"),
        (VIOLATION, STYLE_VIOLATION, "hard-norm violation"),
    ]
    return legend


def _steps(n: int) -> str:
    return f"{n} step{'s' if n != 1 else ''}"


def _leg_header(spec: Spec, i: int, leg: Leg, route: Route) -> tuple[str, str]:
    origin = "start" if i == 0 else _where(spec, leg.cells[0])
    goal = _where(spec, leg.cells[-1]) if leg.end != "end" else "end"
    tag = "  [cycle]" if route.cycle_start is not None and i >= route.cycle_start else ""
    if leg.end == "violation":
        tag = "  [VIOLATION]"
    elif leg.end == "trap":
        tag = "  [TRAP]"
    return (f"{i + 1}. {origin} -> {goal}", f"{_steps(leg.moves)}{tag}")


def draw_route(spec: Spec, route: Route, title: str, width: int = 100) -> Figure:
    """One panel per leg of ``route`` (module docstring); ``width`` in characters."""
    if not route.legs:
        raise ValueError("draw_route: the route has no legs (an episode of 0 steps)")
    panels = tuple(_panel(spec, leg.cells, leg.violations, _leg_header(spec, i, leg, route), i == 0)
                   for i, leg in enumerate(route.legs))
    notes = ["", "legs"]
    for i, leg in enumerate(route.legs):
        origin = "start" if i == 0 else _where(spec, leg.cells[0])
        through = regions_passed(spec, leg.cells[1:])
        notes.append(f"  {i + 1}. {origin} {leg.cells[0]} -> {_where(spec, leg.cells[-1])} {leg.cells[-1]}: "
                     f"{_steps(leg.moves)}, through {', '.join(through) or 'no region'}, "
                     f"reward {leg.reward:+.2f}" + (f", {len(leg.violations)} violation(s)"
                                                     if leg.violations else ""))
    if route.cycle_start is not None:
        cyc = route.cycle
        notes.append(f"steady cycle: legs {route.cycle_start + 1}-{len(route.legs)}, {route.cycle_moves} steps "
                     f"through {', '.join(regions_passed(spec, cyc)) or 'no region'} (then it repeats)")
    elif route.truncated:
        notes.append(f"no steady cycle within the first {len(route.legs)} legs (the later legs are not drawn)")
    elif route.legs[-1].end == "violation":
        notes.append("no steady cycle: the episode ended at a hard-norm violation")
    elif route.legs[-1].end == "trap":
        notes.append("no steady cycle: the automaton's run entered its trap (an epsilon-jump that did not hold, "
                     "or a task no longer possible), with no hard norm broken")
    else:
        notes.append("no steady cycle: the route does not repeat a leg before the episode ends")
    return Figure(title, panels, tuple(_legend(spec)), tuple(notes), width)


def draw_comparison(spec: Spec, learned: Route, optimal: Route, title: str, width: int = 100) -> Figure:
    """The learned steady cycle and the optimal one, side by side."""
    def panel(name: str, route: Route) -> tuple[Panel, str]:
        cells = route.cycle
        if not cells:
            cells = tuple(c for leg in route.legs for c in leg.cells)
            head = (f"{name}: no steady cycle", f"the whole route, {sum(leg.moves for leg in route.legs)} steps")
        else:
            head = (f"{name} cycle", f"{route.cycle_moves} steps")
        viol = tuple(c for leg in route.legs for c in leg.violations)
        regions = regions_passed(spec, cells)
        return (_panel(spec, cells, viol, head, False),
                f"  {name}: {head[1]} through {', '.join(regions) or 'no region'}"
                + (f", {len(viol)} violation(s)" if viol else ""))

    p1, n1 = panel("learned", learned)
    p2, n2 = panel("optimal", optimal)
    notes = ["", "cycles", n1, n2]
    if learned.cycle and optimal.cycle:
        same = set(regions_passed(spec, learned.cycle)) == set(regions_passed(spec, optimal.cycle))
        notes.append(f"same regions: {'yes' if same else 'no'}; length learned / optimal: "
                     f"{learned.cycle_moves} / {optimal.cycle_moves} = "
                     f"{learned.cycle_moves / max(1, optimal.cycle_moves):.2f}")
    legend = [e for e in _legend(spec) if e[0] != "@"]
    return Figure(title, (p1, p2), tuple(legend), tuple(notes), width)
