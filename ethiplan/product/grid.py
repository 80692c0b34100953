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

from ethiplan.spec.model import OBSTACLE, Cell, Spec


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

    def labels_of_code(self, code: int) -> frozenset[str]:
        """The label set a label code stands for."""
        names = self.spec.label_names
        return frozenset(names[i] for i in range(len(names)) if code >> i & 1)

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


@dataclass(frozen=True, eq=False)
class TransitionTable:
    """T(s, a, .) of every state and action in CSR form (row ``s * A + a``).

    Row ``i``'s successors are ``succ[start[i]:start[i + 1]]`` in increasing
    order, with probabilities ``prob`` (the floats of the exact fractions
    :meth:`GridPOMDP.transition` gives) and ``code``: ``exact[code[t]]`` is
    the exact fraction of transition ``t``.
    """

    start: np.ndarray
    succ: np.ndarray
    prob: np.ndarray
    code: np.ndarray
    exact: tuple[Fraction, ...]


def transition_table(g: GridPOMDP) -> TransitionTable:
    """The :class:`TransitionTable` of ``g``, built with array operations."""
    n, A = g.num_states, g.num_actions
    rows = n * A
    slip = exact(g.slip)
    k = np.repeat(g.slip_count, A)
    target = g.move.reshape(-1)
    if slip == 0 or not (k > 0).any():
        return TransitionTable(np.arange(rows + 1, dtype=np.int64), target.astype(np.int64),
                               np.ones(rows), np.zeros(rows, dtype=np.int64), (Fraction(1),))
    # Candidates: the intended move of every row, and each slip neighbour of rows that slip.
    nb = np.repeat(g.slip_nb, A, axis=0)  # (rows, 8)
    slot = np.arange(8)[None, :] < k[:, None]
    row_of = np.concatenate([np.arange(rows), np.nonzero(slot)[0]])
    cand = np.concatenate([target, nb[slot]])
    is_move = np.concatenate([np.ones(rows, dtype=bool), np.zeros(int(slot.sum()), dtype=bool)])
    key = row_of.astype(np.int64) * n + cand
    uniq, inv = np.unique(key, return_inverse=True)
    has_move = np.zeros(len(uniq), dtype=bool)
    has_move[inv[is_move]] = True
    slips = np.bincount(inv[~is_move], minlength=len(uniq))
    row = uniq // n
    kk = k[row]
    # One exact value per (intended?, slip hits, neighbours), as transition() sums it.
    combo = (has_move.astype(np.int64) * 2 + slips) * 9 + kk
    combos, code = np.unique(combo, return_inverse=True)
    values = []
    for c in combos.tolist():
        hm, hits, nk = (c // 9) // 2, (c // 9) % 2, c % 9
        if nk == 0:
            values.append(Fraction(1))
        else:
            values.append((1 - slip if hm else Fraction(0)) + hits * (slip / nk))
    start = np.zeros(rows + 1, dtype=np.int64)
    np.cumsum(np.bincount(row, minlength=rows), out=start[1:])
    prob = np.array([float(v) for v in values])[code]
    return TransitionTable(start, (uniq % n).astype(np.int64), prob, code.astype(np.int64), tuple(values))


def build_pomdp(spec: Spec) -> GridPOMDP:
    """The tables of the spec's POMDP (see the module docstring), with array operations."""
    grid = spec.grid
    H, W = grid.height, grid.width
    sym = np.array(grid.rows, dtype=object).reshape(H, W) if H and W else np.empty((H, W), dtype=object)
    free = sym != OBSTACLE
    rr, cc = np.nonzero(free)
    cells = tuple(zip(rr.tolist(), cc.tolist()))
    index = {cell: i for i, cell in enumerate(cells)}
    n, A = len(cells), int(spec.actions)
    number = np.full((H + 2, W + 2), -1, dtype=np.int64)  # padded: off-grid is -1
    number[1:-1, 1:-1][free] = np.arange(n)

    def toward(m: Move) -> np.ndarray:
        dr, dc = DELTAS[m]
        return number[rr + 1 + dr, cc + 1 + dc]

    own = np.arange(n, dtype=np.int64)
    move = np.empty((n, A), dtype=np.int64)
    for a in range(A):
        t = toward(Move(a))
        move[:, a] = np.where(t >= 0, t, own)

    def neighbour_table(count: int) -> tuple[np.ndarray, np.ndarray]:
        table = np.repeat(own[:, None], 8, axis=1)
        counts = np.zeros(n, dtype=np.int64)
        for m in list(Move)[:count]:
            t = toward(m)
            ok = t >= 0
            table[ok, counts[ok]] = t[ok]
            counts += ok
        return table, counts

    slip_nb, slip_count = neighbour_table(A)
    obs_nb, obs_count = neighbour_table(int(spec.observation.neighbours))
    names = spec.label_names
    region = tuple(sym[rr, cc].tolist())
    code_of: dict[str, int] = {}
    soft_of: dict[str, float] = {}
    for symbol in set(region):
        labels = frozenset(label.name for label in spec.labels if symbol in label.regions)
        code_of[symbol] = sum(1 << j for j, name in enumerate(names) if name in labels)
        soft_of[symbol] = sum(norm.reward for norm in spec.soft if norm.label in labels)
    label_code = np.array([code_of[x] for x in region], dtype=np.int64)
    soft = np.array([soft_of[x] for x in region], dtype=np.float64)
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
        region=region,
    )
