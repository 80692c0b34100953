"""Drawing a spec's map as text: obstacles, regions, labels, start, and overlays.

:func:`draw_map` returns a :class:`Picture`, a grid of styled glyphs plus a
legend. ``Picture.plain()`` is the ASCII form (files, pipes, golden tests);
``Picture.segments()`` yields ``(text, style)`` pairs whose styles are rich
style strings, so the CLI can colour it without this module importing rich.
Later stages draw over the map with :class:`Overlay` (a learned path, say:
:func:`path_overlay` turns a cell sequence into ``<>^v`` arrows).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

from ethiplan.spec.model import FREE, OBSTACLE, Cell, Spec
from ethiplan.viz.palette import label_colours

START = "@"

STYLE_OBSTACLE = "bold white on grey30"
STYLE_FREE = "grey50"
STYLE_UNLABELLED = "bold"
STYLE_START = "bold black on bright_white"
STYLE_OVERLAY = "bold magenta"


@dataclass(frozen=True)
class Overlay:
    """Glyphs drawn over some cells, and the legend line that explains them."""

    glyphs: Mapping[Cell, str]
    legend: str = ""
    style: str = STYLE_OVERLAY
    key: str = "*"
    """The glyph shown next to ``legend`` in the legend."""


_ARROWS = {(-1, 0): "^", (1, 0): "v", (0, -1): "<", (0, 1): ">", (-1, 1): "/", (1, -1): "/", (-1, -1): "\\", (1, 1): "\\"}


def path_overlay(path: Sequence[Cell], legend: str = "path", style: str = STYLE_OVERLAY) -> Overlay:
    """Arrows along a cell path: ``^ v < >`` (``/ \\`` for diagonals), ``o`` for a stay, ``*`` at the end.

    A cell visited more than once shows the move made on its last visit.
    """
    glyphs: dict[Cell, str] = {}
    for here, there in zip(path, path[1:]):
        step = (there[0] - here[0], there[1] - here[1])
        glyphs[here] = _ARROWS.get(step, "o")
    if path:
        glyphs[path[-1]] = "*"
    return Overlay(glyphs, legend=legend, style=style, key=">")


@dataclass(frozen=True)
class Picture:
    """A drawn map: ``cells[r][c]`` is ``(glyph, style)``; the legend explains them."""

    title: str
    cells: tuple[tuple[tuple[str, str], ...], ...]
    legend: tuple[tuple[str, str, str], ...]
    """``(glyph, style, description)`` lines."""
    notes: tuple[str, ...] = field(default=())
    """Extra lines under the legend (the labels and their cells)."""

    @property
    def cell_width(self) -> int:
        return max(len(glyph) for row in self.cells for glyph, _ in row)

    def segments(self) -> Iterator[tuple[str, str]]:
        """The picture as ``(text, style)`` pieces; style ``""`` is plain."""
        w = self.cell_width
        height, width = len(self.cells), len(self.cells[0])
        margin = len(str(height - 1))
        yield self.title + "\n\n", "bold"
        header = " ".join(str(c if w > 1 else c % 10).rjust(w) for c in range(width))
        yield " " * (margin + 2) + header + "\n", "dim"
        for r, row in enumerate(self.cells):
            yield str(r).rjust(margin) + "  ", "dim"
            for c, (glyph, style) in enumerate(row):
                yield glyph.ljust(w), style
                if c + 1 < width:
                    yield " ", ""
            yield "\n", ""
        yield "\n", ""
        yield from legend_segments(self.legend, self.notes)

    def plain(self) -> str:
        """The picture as plain ASCII text, trailing blanks removed."""
        return plain_text(self.segments())


def legend_segments(legend, notes) -> Iterator[tuple[str, str]]:
    """The (text, style) pieces of a legend (glyph, style, description) and notes."""
    key_width = max(len(glyph) for glyph, _, _ in legend) if legend else 1
    for glyph, style, description in legend:
        yield "  ", ""
        yield glyph.ljust(key_width), style
        yield f"  {description}\n", ""
    for note in notes:
        yield note + "\n", ""


def plain_text(segments) -> str:
    """Styled pieces joined as plain text, trailing blanks removed."""
    text = "".join(text for text, _ in segments)
    return "\n".join(line.rstrip() for line in text.split("\n")).rstrip("\n") + "\n"


def _fmt(cell: Cell) -> str:
    return f"({cell[0]}, {cell[1]})"


def draw_map(spec: Spec, overlays: Sequence[Overlay] = ()) -> Picture:
    """Draw the spec's map with its start cells and any overlays (later ones on top)."""
    grid = spec.grid
    label_style = label_colours(spec)
    region_labels: dict[str, list[str]] = {region: [] for region in grid.regions}
    for label in spec.labels:
        for region in label.regions:
            region_labels.setdefault(region, []).append(label.name)

    def style_of(sym: str) -> str:
        if sym == OBSTACLE:
            return STYLE_OBSTACLE
        if sym == FREE:
            return STYLE_FREE
        names = region_labels.get(sym, [])
        return f"bold {label_style[names[0]]}" if names else STYLE_UNLABELLED

    cells = [[(sym, style_of(sym)) for sym in row] for row in grid.rows]
    starts = () if spec.start == "random" else spec.start
    for r, c in starts:
        cells[r][c] = (START, STYLE_START)
    for overlay in overlays:
        for (r, c), glyph in overlay.glyphs.items():
            if grid.in_bounds((r, c)):
                cells[r][c] = (glyph, overlay.style)

    legend: list[tuple[str, str, str]] = []
    if spec.start == "random":
        legend.append((START, STYLE_START, "start: random (uniform over the free cells; not drawn)"))
    else:
        legend.append((START, STYLE_START, "start " + ", ".join(_fmt(cell) for cell in starts)))
    legend.append((OBSTACLE, STYLE_OBSTACLE, "obstacle"))
    legend.append((FREE, STYLE_FREE, "free"))
    for region, names in region_labels.items():
        n = len(grid.region_cells(region))
        what = "label " + ", ".join(names) if names else "no label"
        legend.append((region, style_of(region), f"region {region} ({n} cell{'s' if n != 1 else ''}): {what}"))
    for overlay in overlays:
        if overlay.legend:
            legend.append((overlay.key, overlay.style, overlay.legend))

    notes = []
    if spec.labels:
        notes.append("")
        notes.append("labels")
        for label in spec.labels:
            n = sum(len(grid.region_cells(region)) for region in label.regions)
            notes.append(f"  {label.name}: {' '.join(label.regions)}  ({n} cell{'s' if n != 1 else ''})")
    title = f"{spec.name}  [{grid.height} x {grid.width}, {len(grid.free_cells)} free cells]"
    return Picture(title, tuple(tuple(row) for row in cells), tuple(legend), tuple(notes))
