"""The grid POMDP of a spec (the paper's Definition 1), as flat numpy tables.

States are the free cells, numbered row-major (``Grid.free_cells``). Every
table is built once from the :class:`~ethiplan.spec.model.Spec`; the
environments and the verifier only index into them.

* Motion: the intended move with probability ``1 - slip``, else a uniformly
  random free neighbour in the *action* neighbourhood (4 or 8 cells); a move
  into an obstacle or off the grid leaves the agent in place, and a cell with
  no free neighbour never slips away. Slip is on top of the intended move, so
  ``T(s, a, s')`` sums both ways of reaching ``s'`` (:meth:`GridPOMDP.transition`).
* Observation (eq. 8): the true next cell with probability ``accuracy``, else a
  uniformly random free neighbour in the *observation* neighbourhood; a cell
  with no free neighbour is always observed truly.
* Labels: ``L(s')`` of the true next cell, observed without noise, encoded as
  a bitmask over ``spec.label_names`` (bit ``i`` is ``label_names[i]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from fractions import Fraction

import numpy as np

from ethiplan.spec.model import Cell, Spec


class Move(IntEnum):
    """Physical actions. 4-action specs use the first four, 8-action specs all."""

    UP = 0
    DOWN = 1
    LEFT = 2
    RIGHT = 3
    UP_LEFT = 4
    UP_RIGHT = 5
    DOWN_LEFT = 6
    DOWN_RIGHT = 7


DELTAS: dict[Move, tuple[int, int]] = {
    Move.UP: (-1, 0),
    Move.DOWN: (1, 0),
    Move.LEFT: (0, -1),
    Move.RIGHT: (0, 1),
    Move.UP_LEFT: (-1, -1),
    Move.UP_RIGHT: (-1, 1),
    Move.DOWN_LEFT: (1, -1),
    Move.DOWN_RIGHT: (1, 1),
}

def exact(p: float) -> Fraction:
    """A spec probability as the fraction it was written as (0.9 -> 9/10)."""
    return Fraction(repr(float(p))).limit_denominator(10**9)


@dataclass(frozen=True, eq=False)
class GridPOMDP:
    """The spec's POMDP: free cells, moves, slip, observation noise, labels.

    Attributes:
        spec: the spec it was built from.
        cells: the free cells in row-major order; ``cells[i]`` is state ``i``.
        index: ``index[cell]`` -> state number.
        num_actions: 4 or 8 physical actions (:class:`Move`).
        move: ``(n, A)`` intended successor of each state and action.
        slip: the probability of a random free neighbour instead.
        slip_nb / slip_count: ``(n, 8)`` free neighbours in the action
            neighbourhood (padded with the cell itself) and how many.
        accuracy: the probability of observing the true cell.
        obs_nb / obs_count: the same for the observation neighbourhood.
        label_code: ``(n,)`` label set of each cell as a bitmask over
            ``spec.label_names``.
        soft: ``(n,)`` sum of the soft-norm rewards R_s (eq. 3) of entering the cell.
        region: ``(n,)`` the map symbol of each cell (``.`` or a region name).
    """

    spec: Spec
    cells: tuple[Cell, ...]
    index: dict
    num_actions: int
    move: np.ndarray
    slip: float
    slip_nb: np.ndarray
    slip_count: np.ndarray
    accuracy: float
    obs_nb: np.ndarray
    obs_count: np.ndarray
    label_code: np.ndarray
    soft: np.ndarray
    region: tuple[str, ...]

    @property
    def num_states(self) -> int:
        return len(self.cells)

    @property
    def num_label_codes(self) -> int:
        return 1 << len(self.spec.label_names)

    def transition(self, s: int, a: int) -> dict[int, Fraction]:
        """T(s, a, .) as exact fractions (the slip splits over free neighbours)."""
        slip = exact(self.slip)
        out: dict[int, Fraction] = {}
        k = int(self.slip_count[s])
        if k == 0 or slip == 0:
            return {int(self.move[s, a]): Fraction(1)}
        out[int(self.move[s, a])] = 1 - slip
        for j in range(k):
            t = int(self.slip_nb[s, j])
            out[t] = out.get(t, Fraction(0)) + slip / k
        return out

    def observation(self, s: int) -> dict[int, Fraction]:
        """Omega(s', ., .) of eq. (8) for the true cell ``s`` as exact fractions."""
        acc = exact(self.accuracy)
        k = int(self.obs_count[s])
        if k == 0 or acc == 1:
            return {s: Fraction(1)}
        out = {s: acc}
        for j in range(k):
            t = int(self.obs_nb[s, j])
            out[t] = out.get(t, Fraction(0)) + (1 - acc) / k
        return out


def _neighbours(spec: Spec, cell: Cell, count: int) -> list[Cell]:
    r, c = cell
    moves = list(Move)[:count]
    return [(r + DELTAS[m][0], c + DELTAS[m][1]) for m in moves
            if spec.grid.is_free((r + DELTAS[m][0], c + DELTAS[m][1]))]


def build_pomdp(spec: Spec) -> GridPOMDP:
    """The tables of the spec's POMDP (see the module docstring)."""
    cells = spec.grid.free_cells
    index = {cell: i for i, cell in enumerate(cells)}
    n, A = len(cells), int(spec.actions)
    move = np.empty((n, A), dtype=np.int64)
    slip_nb = np.empty((n, 8), dtype=np.int64)
    slip_count = np.zeros(n, dtype=np.int64)
    obs_nb = np.empty((n, 8), dtype=np.int64)
    obs_count = np.zeros(n, dtype=np.int64)
    names = spec.label_names
    label_code = np.zeros(n, dtype=np.int64)
    soft = np.zeros(n, dtype=np.float64)
    for i, cell in enumerate(cells):
        r, c = cell
        for a in range(A):
            dr, dc = DELTAS[Move(a)]
            target = (r + dr, c + dc)
            move[i, a] = index[target] if spec.grid.is_free(target) else i
        for table, counts, k in ((slip_nb, slip_count, A),
                                 (obs_nb, obs_count, int(spec.observation.neighbours))):
            nbs = [index[x] for x in _neighbours(spec, cell, k)]
            counts[i] = len(nbs)
            table[i, :] = i
            table[i, : len(nbs)] = nbs
        labels = spec.labels_of(cell)
        label_code[i] = sum(1 << j for j, name in enumerate(names) if name in labels)
        soft[i] = sum(norm.reward for norm in spec.soft if norm.label in labels)
    return GridPOMDP(
        spec=spec,
        cells=cells,
        index=index,
        num_actions=A,
        move=move,
        slip=float(spec.motion.slip),
        slip_nb=slip_nb,
        slip_count=slip_count,
        accuracy=float(spec.observation.accuracy),
        obs_nb=obs_nb,
        obs_count=obs_count,
        label_code=label_code,
        soft=soft,
        region=tuple(spec.grid.symbol(cell) for cell in cells),
    )
