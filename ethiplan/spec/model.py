"""The validated meaning of a ``.eth`` spec, as frozen dataclasses.

Everything downstream (the LTL compiler, the POMDP, the product, the learner)
reads a :class:`Spec` and never the syntax tree. Positions into the source are
kept (``Span``) so later stages can still point at the text when they find a
problem (an unknown proposition, an infeasible hard norm).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass, field
from typing import Literal

Cell = tuple[int, int]
"""A grid cell as (row, column); row 0 is the top row."""

Label = frozenset[str]
"""A set of label names (the atomic propositions true in a cell)."""

FREE = "."
OBSTACLE = "#"


@dataclass(frozen=True)
class Span:
    """Where a construct stands in the spec source (1-based line and column).

    ``end_column`` is one past the construct's last character (Lark's convention).
    """

    line: int
    column: int
    end_line: int
    end_column: int


@dataclass(frozen=True)
class Grid:
    """The map: a rectangle of cell symbols.

    ``.`` is free, ``#`` an obstacle, any other token a free cell that belongs
    to the region of that name.
    """

    rows: tuple[tuple[str, ...], ...]

    @property
    def height(self) -> int:
        return len(self.rows)

    @property
    def width(self) -> int:
        return len(self.rows[0]) if self.rows else 0

    def symbol(self, cell: Cell) -> str:
        r, c = cell
        return self.rows[r][c]

    def in_bounds(self, cell: Cell) -> bool:
        r, c = cell
        return 0 <= r < self.height and 0 <= c < self.width

    def is_free(self, cell: Cell) -> bool:
        return self.in_bounds(cell) and self.symbol(cell) != OBSTACLE

    @functools.cached_property
    def free_cells(self) -> tuple[Cell, ...]:
        """Free cells in row-major order: the POMDP's state numbering (computed once)."""
        return tuple(
            (r, c)
            for r in range(self.height)
            for c in range(self.width)
            if self.rows[r][c] != OBSTACLE
        )

    @functools.cached_property
    def regions(self) -> tuple[str, ...]:
        """Region symbols in order of first appearance (row-major; computed once)."""
        seen: dict[str, None] = {}
        for row in self.rows:
            for sym in row:
                if sym not in (FREE, OBSTACLE):
                    seen.setdefault(sym, None)
        return tuple(seen)

    def region_cells(self, region: str) -> tuple[Cell, ...]:
        return tuple(cell for cell in self.free_cells if self.symbol(cell) == region)


@dataclass(frozen=True)
class LabelDef:
    """``name: region region ...`` in the ``labels`` section."""

    name: str
    regions: tuple[str, ...]
    span: Span | None = None


@dataclass(frozen=True)
class LtlText:
    """An LTL formula as written in the spec (Spot syntax), with its position.

    ``span`` points at the formula's first character in the .eth file, so an
    LTL error at (line, column) of the formula text maps back into the file.
    """

    text: str
    span: Span | None = None


@dataclass(frozen=True)
class SoftNorm:
    """``soft LABEL REWARD``: eq. (3), R_s added on each step into a LABEL cell."""

    label: str
    reward: float
    span: Span | None = None


@dataclass(frozen=True)
class Motion:
    """``motion deterministic`` (slip 0) or ``motion slip P``.

    With probability ``slip`` the agent moves to a uniformly random free
    neighbour (in the action neighbourhood) instead of the intended cell.
    """

    slip: float = 0.0

    @property
    def deterministic(self) -> bool:
        return self.slip == 0.0


@dataclass(frozen=True)
class Observation:
    """``observation P [neighbours 4|8]``.

    The true cell with probability ``accuracy``, else a uniformly random free
    cell of the ``neighbours``-neighbourhood; a cell with no free neighbour is
    always observed truly.
    """

    accuracy: float = 1.0
    neighbours: Literal[4, 8] = 4


FRONTIERS = ("task", "all")
"""The values of ``rewards { frontier ... }`` (:class:`Rewards`)."""

FORMER_REWARDS: dict[str, tuple[object, str]] = {"frontier": ("all", "2026-12-18T12:07:31Z")}
"""Reward settings whose default changed: the former default and when the new one landed (UTC). A run
folder whose ``run.json`` predates the record of the model it trained on (``spec_model``) and was
created before that time trained with the former default where its spec leaves the setting out."""


@dataclass(frozen=True)
class Rewards:
    """``rewards { accept R; step C; frontier task|all }``: R_acc of eq. (6), the action cost, and
    which acceptance sets the accepting frontier pays for (:mod:`ethiplan.product.product`)."""

    accept: float = 1.0
    step: float = -0.01
    frontier: str = "task"
    """``task``: the task's sets pay and the hard norms' sets close each round; ``all``: one frontier
    over every set, eq. (6) as written."""


@dataclass(frozen=True)
class Spec:
    """A parsed and validated spec.

    ``start`` is a tuple of cells, or the string ``"random"`` (uniform over the
    free cells). ``training`` holds the resolved ``training`` section: every
    known option with its default filled in (see ``ethiplan.spec.options``).
    """

    name: str
    grid: Grid
    start: tuple[Cell, ...] | Literal["random"]
    labels: tuple[LabelDef, ...]
    actions: Literal[4, 8]
    motion: Motion
    observation: Observation
    task: LtlText
    hard: tuple[LtlText, ...] = ()
    soft: tuple[SoftNorm, ...] = ()
    rewards: Rewards = Rewards()
    training: dict = field(default_factory=dict, hash=False, compare=False)
    automaton: str | None = None
    """``task automaton "FILE.hoa"``: the task's HOA file, resolved against the spec's
    folder (``task.text`` keeps the directive as written); None for an LTL task."""
    path: str = "<spec>"
    source: str = field(default="", repr=False, compare=False)
    spans: dict = field(default_factory=dict, hash=False, compare=False, repr=False)
    """Section keyword -> the Span of that section in ``source`` (``hard``/``soft``:
    their own spans are on each LtlText/SoftNorm); empty for a Spec built in code."""

    @property
    def label_names(self) -> tuple[str, ...]:
        return tuple(label.name for label in self.labels)

    def labels_of(self, cell: Cell) -> Label:
        """L(s): every label whose regions contain the cell."""
        sym = self.grid.symbol(cell)
        return frozenset(label.name for label in self.labels if sym in label.regions)

    def error(self, message: str, span: Span | None = None, hint: str | None = None):
        """A :class:`~ethiplan.errors.SpecError` located at ``span`` of this spec's source.

        For later stages that find a problem in a valid spec (an infeasible hard
        norm, say) and want to point at the text as the parser does.
        """
        from ethiplan.errors import SourceLocation, SpecError

        location = None
        if span is not None:
            one_line = span.end_line == span.line
            length = max(1, span.end_column - span.column) if one_line else 1
            location = SourceLocation(span.line, span.column, length)
        return SpecError(message, path=self.path, source=self.source or None, location=location, hint=hint)

    def hard_text(self) -> str:
        """The hard norms' conjunction, ``(hard_1) & ... & (hard_n)`` ("" without hard norms)."""
        return " & ".join(f"({h.text})" for h in self.hard)

    def formula_text(self) -> str:
        """The formula compiled: ``(task) & (hard_1) & ... & (hard_n)``."""
        parts = [self.task.text, *(h.text for h in self.hard)]
        return " & ".join(f"({p})" for p in parts) if len(parts) > 1 else parts[0]
