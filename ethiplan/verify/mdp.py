"""The fully observable product MDP, as explicit sparse arrays.

The product POMDP of :mod:`ethiplan.product.product` with the observation
dropped: the agent sees its cell, so its optimum is an upper bound for the
POMDP's. Two variants share one builder:

* ``frontier=False``: states ``x = q * n + s`` (cell ``s``, LDGBA state ``q``),
  for the satisfaction probability (only the LDGBA's marks matter);
* ``frontier=True``: states ``x = z * n + s`` with ``z = q * 2**f + F`` as in
  the environment's tables, for the rewards (eq. 5), which depend on the
  accepting frontier ``F``.

Choices are stored in CSR form, sorted by state and then by action:
choices ``choice_start[x]:choice_start[x+1]`` belong to state ``x``; the
transitions of choice ``c`` are ``trans_start[c]:trans_start[c+1]``.
A trap state with ``absorbing_trap`` has the single choice ``STOP``: a
self-loop with reward 0 (the episode ended there).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from ethiplan.product.product import Product

STOP = -1
"""The action of the single choice of an absorbing trap state."""


@dataclass(frozen=True, eq=False)
class ExplicitMDP:
    """An explicit MDP over product states (see the module docstring)."""

    product: Product
    frontier: bool
    num_states: int
    choice_start: np.ndarray
    choice_state: np.ndarray
    choice_action: np.ndarray
    trans_start: np.ndarray
    succ: np.ndarray
    prob: np.ndarray
    prob_exact: tuple[Fraction, ...]
    reward: np.ndarray
    marks: np.ndarray
    round_end: np.ndarray
    trans_choice: np.ndarray

    @property
    def num_choices(self) -> int:
        return len(self.choice_state)

    @property
    def num_cells(self) -> int:
        return self.product.num_cells

    def cell_of(self, x: int) -> int:
        return x % self.num_cells

    def auto_of(self, x: int) -> int:
        """``z`` (frontier model) or ``q`` (plain model) of state ``x``."""
        return x // self.num_cells

    def q_of(self, x: int) -> int:
        a = self.auto_of(x)
        return self.product.q_of(a) if self.frontier else a

    def state(self, cell: int, q: int, frontier: int | None = None) -> int:
        """The state number of (cell, q[, frontier]); a fresh round by default."""
        p = self.product
        if not self.frontier:
            return q * self.num_cells + cell
        f = p.full if frontier is None else frontier
        return p.z_of(q, f) * self.num_cells + cell

    def initial_state(self, cell: int) -> int:
        return self.state(cell, self.product.ldgba.initial)

    def choices(self, x: int) -> range:
        return range(int(self.choice_start[x]), int(self.choice_start[x + 1]))

    def transitions(self, c: int) -> range:
        return range(int(self.trans_start[c]), int(self.trans_start[c + 1]))

    def reachable(self, starts) -> np.ndarray:
        """A bool mask of the states reachable from ``starts``."""
        seen = np.zeros(self.num_states, dtype=bool)
        stack = list(starts)
        seen[stack] = True
        while stack:
            x = stack.pop()
            for c in self.choices(x):
                for t in self.transitions(c):
                    y = int(self.succ[t])
                    if not seen[y]:
                        seen[y] = True
                        stack.append(y)
        return seen


def build_mdp(product: Product, *, frontier: bool, absorbing_trap: bool = True) -> ExplicitMDP:
    """The product MDP (see the module docstring)."""
    p, g, ldgba = product, product.pomdp, product.ldgba
    n, A, nF = p.num_cells, p.num_physical, p.num_frontiers
    autos = p.num_z if frontier else ldgba.num_states
    # T(s, a, .) once per (cell, action); the automaton part only relabels it.
    moves = [[sorted(g.transition(s, a).items()) for a in range(A)] for s in range(n)]
    choice_start = [0]
    choice_state: list[int] = []
    choice_action: list[int] = []
    trans_start = [0]
    succ: list[int] = []
    prob_exact: list[Fraction] = []
    reward: list[float] = []
    marks: list[int] = []
    round_end: list[int] = []

    def add(x: int, action: int, rows) -> None:
        choice_state.append(x)
        choice_action.append(action)
        for y, pr, r, m, e in rows:
            succ.append(y)
            prob_exact.append(pr)
            reward.append(r)
            marks.append(m)
            round_end.append(e)
        trans_start.append(len(succ))

    for auto in range(autos):
        z = auto if frontier else p.z_of(auto, p.full)
        q = p.q_of(z)
        trap = q in ldgba.trap
        for s in range(n):
            x = auto * n + s
            if trap and absorbing_trap:
                add(x, STOP, [(x, Fraction(1), 0.0, 0, 0)])
            else:
                for a in range(A):
                    rows = []
                    for s2, pr in moves[s][a]:
                        z2 = int(p.next_z[z, s2])
                        y = (z2 if frontier else p.q_of(z2)) * n + s2
                        m = ldgba.marks[q][int(p.letter[s2])]
                        rows.append((y, pr, float(p.reward[z, s2]), m, int(p.round_end[z, s2])))
                    add(x, a, rows)
                for k in range(len(p.eps_targets)):
                    z2 = int(p.eps_next[z, k])
                    if z2 >= 0:
                        y = (z2 if frontier else p.q_of(z2)) * n + s
                        add(x, A + k, [(y, Fraction(1), 0.0, 0, 0)])
            choice_start.append(len(choice_state))
    trans_start_arr = np.asarray(trans_start, dtype=np.int64)
    counts = np.diff(trans_start_arr)
    return ExplicitMDP(
        product=product,
        frontier=frontier,
        num_states=autos * n,
        choice_start=np.asarray(choice_start, dtype=np.int64),
        choice_state=np.asarray(choice_state, dtype=np.int64),
        choice_action=np.asarray(choice_action, dtype=np.int64),
        trans_start=trans_start_arr,
        succ=np.asarray(succ, dtype=np.int64),
        prob=np.asarray([float(x) for x in prob_exact], dtype=np.float64),
        prob_exact=tuple(prob_exact),
        reward=np.asarray(reward, dtype=np.float64),
        marks=np.asarray(marks, dtype=np.int64),
        round_end=np.asarray(round_end, dtype=bool),
        trans_choice=np.repeat(np.arange(len(choice_state)), counts),
    )


def restrict(mdp: ExplicitMDP, keep: np.ndarray) -> ExplicitMDP:
    """The sub-MDP with only the choices where ``keep`` is True (each state keeps one)."""
    per_state = np.add.reduceat(keep.astype(np.int64), mdp.choice_start[:-1])
    assert (per_state > 0).all(), "restrict() would leave a state without a choice"
    choices = np.flatnonzero(keep)
    counts = np.diff(mdp.trans_start)[choices]
    trans = np.concatenate([np.arange(mdp.trans_start[c], mdp.trans_start[c + 1]) for c in choices])
    return ExplicitMDP(
        product=mdp.product,
        frontier=mdp.frontier,
        num_states=mdp.num_states,
        choice_start=np.concatenate([[0], np.cumsum(per_state)]),
        choice_state=mdp.choice_state[choices],
        choice_action=mdp.choice_action[choices],
        trans_start=np.concatenate([[0], np.cumsum(counts)]),
        succ=mdp.succ[trans],
        prob=mdp.prob[trans],
        prob_exact=tuple(mdp.prob_exact[t] for t in trans),
        reward=mdp.reward[trans],
        marks=mdp.marks[trans],
        round_end=mdp.round_end[trans],
        trans_choice=np.repeat(np.arange(len(choices)), counts),
    )
