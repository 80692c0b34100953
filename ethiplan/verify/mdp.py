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

from ethiplan.product.grid import transition_table
from ethiplan.product.product import Product

STOP = -1
"""The action of the single choice of an absorbing trap state."""


@dataclass(frozen=True, eq=False)
class ExplicitMDP:
    """An explicit MDP over product states (see the module docstring).

    ``prob`` holds the transition probabilities as floats; :meth:`exact_prob`
    gives the exact fraction (from ``prob_exact`` when the MDP was built with
    one, else from ``prob_code`` into ``prob_values``).
    """

    product: Product
    frontier: bool
    num_states: int
    choice_start: np.ndarray
    choice_state: np.ndarray
    choice_action: np.ndarray
    trans_start: np.ndarray
    succ: np.ndarray
    prob: np.ndarray
    reward: np.ndarray
    marks: np.ndarray
    round_end: np.ndarray
    trans_choice: np.ndarray
    prob_exact: tuple[Fraction, ...] | None = None
    prob_code: np.ndarray | None = None
    prob_values: tuple[Fraction, ...] = (Fraction(1),)

    @property
    def num_choices(self) -> int:
        return len(self.choice_state)

    @property
    def num_cells(self) -> int:
        return self.product.num_cells

    @property
    def deterministic(self) -> bool:
        """Whether every choice has a single successor."""
        return len(self.succ) == self.num_choices

    def exact_prob(self, t: int) -> Fraction:
        """The exact probability of transition ``t``."""
        if self.prob_exact is not None:
            return self.prob_exact[t]
        if self.prob_code is None:
            return Fraction(float(self.prob[t]))
        return self.prob_values[int(self.prob_code[t])]

    def cell_of(self, x: int) -> int:
        return x % self.num_cells

    def auto_of(self, x: int) -> int:
        """``z`` (frontier model) or ``q`` (plain model) of state ``x``."""
        return x // self.num_cells

    def q_of(self, x: int) -> int:
        a = self.auto_of(x)
        return self.product.q_of(a) if self.frontier else a

    def q_of_states(self) -> np.ndarray:
        """``q`` of every state, as an array."""
        auto = np.arange(self.num_states) // self.num_cells
        return auto // self.product.num_frontiers if self.frontier else auto

    def state(self, cell: int, q: int, frontier: int | None = None) -> int:
        """The state number of (cell, q[, frontier]); a fresh round by default."""
        p = self.product
        if not self.frontier:
            return q * self.num_cells + cell
        f = p.fresh if frontier is None else frontier
        return p.z_of(q, f) * self.num_cells + cell

    def initial_state(self, cell: int) -> int:
        return self.state(cell, self.product.ldgba.initial)

    def choices(self, x: int) -> range:
        return range(int(self.choice_start[x]), int(self.choice_start[x + 1]))

    def transitions(self, c: int) -> range:
        return range(int(self.trans_start[c]), int(self.trans_start[c + 1]))

    def state_graph(self) -> tuple[np.ndarray, np.ndarray]:
        """Every transition as an edge ``(source state, successor)``."""
        return self.choice_state[self.trans_choice], self.succ

    def reachable(self, starts) -> np.ndarray:
        """A bool mask of the states reachable from ``starts``."""
        from ethiplan.graphs import csr, reach  # noqa: PLC0415

        src, dst = self.state_graph()
        return reach(csr(src, dst, self.num_states), np.asarray(list(starts), dtype=np.int64))


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The concatenation of ``arange(s, s + k)`` for each pair, without a Python loop."""
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    ends = np.cumsum(counts)
    offset = np.repeat(starts - (ends - counts), counts)
    return offset + np.arange(total)


def _probabilities(values: tuple[Fraction, ...], code: np.ndarray) -> np.ndarray:
    """The float probability of each transition; a read-only broadcast 1.0 when all are 1."""
    if all(v == 1 for v in values):
        return np.broadcast_to(np.float64(1.0), code.shape)
    return np.array([float(v) for v in values])[code]


def build_mdp(product: Product, *, frontier: bool, absorbing_trap: bool = True) -> ExplicitMDP:
    """The product MDP (see the module docstring), with array operations.

    One block of states per automaton part (``z`` or ``q``); within a block the
    cell transitions come from the grid's :func:`~ethiplan.product.grid.transition_table`
    and the automaton part only relabels them.
    """
    p, ldgba = product, product.ldgba
    n, A = p.num_cells, p.num_physical
    autos = p.num_z if frontier else ldgba.num_states
    table = transition_table(p.pomdp)
    tt_count = np.diff(table.start).reshape(n, A) if n else np.zeros((0, A), dtype=np.int64)
    tt_total = len(table.succ)
    # physical transitions of cell s start at table.start[s * A]; which cell each row is
    tt_cell = np.repeat(np.arange(n), tt_count.sum(axis=1)) if n else np.zeros(0, dtype=np.int64)
    marks_table = np.array(ldgba.marks, dtype=np.int64).reshape(ldgba.num_states, -1)
    cells = np.arange(n, dtype=np.int64)
    # Per automaton part: None (an absorbing trap block) or its valid epsilon-actions.
    plan = []
    for auto in range(autos):
        z = auto if frontier else p.z_of(auto, p.full)
        if p.q_of(z) in ldgba.trap and absorbing_trap:
            plan.append(None)
        else:
            plan.append([k for k in range(len(p.eps_targets)) if int(p.eps_next[z, k]) >= 0])
    per_auto = np.array([1 if eps is None else A + len(eps) for eps in plan], dtype=np.int64)
    trans_auto = np.array([n if eps is None else tt_total + n * len(eps) for eps in plan], dtype=np.int64)
    C, T, N = int(per_auto.sum()) * n, int(trans_auto.sum()), autos * n
    values = (Fraction(1),) + table.exact
    # narrow dtypes: the arrays of a 300 x 300 map's product hold millions of entries
    index = np.int32 if max(N, C, T) < 2**31 - 1 else np.int64
    choice_start = np.zeros(N + 1, dtype=np.int64)
    np.cumsum(np.repeat(per_auto, n), out=choice_start[1:])
    choice_action = np.empty(C, dtype=np.int16)
    counts = np.empty(C, dtype=np.int64)
    succ = np.empty(T, dtype=index)
    code = np.zeros(T, dtype=np.int8 if len(values) < 128 else np.int32)
    reward = np.zeros(T)
    marks = np.zeros(T, dtype=np.int32)
    round_end = np.zeros(T, dtype=bool)
    c0 = t0 = 0
    for auto, eps in enumerate(plan):
        z = auto if frontier else p.z_of(auto, p.full)
        q = p.q_of(z)
        c1, t1 = c0 + int(per_auto[auto]) * n, t0 + int(trans_auto[auto])
        if eps is None:
            choice_action[c0:c1] = STOP
            counts[c0:c1] = 1
            succ[t0:t1] = auto * n + cells
            c0, t0 = c1, t1
            continue
        e = len(eps)
        choice_action[c0:c1] = np.tile(np.array(list(range(A)) + [A + k for k in eps]), n)
        cview = counts[c0:c1].reshape(n, A + e)
        cview[:, :A] = tt_count
        cview[:, A:] = 1
        # physical transition t of cell s lands at t + s * e; cell s's epsilon ones after them
        phys = t0 + np.arange(tt_total) + tt_cell * e
        s2 = table.succ
        z2 = p.next_z[z, s2]
        succ[phys] = (z2 if frontier else z2 // p.num_frontiers) * n + s2
        code[phys] = table.code + 1  # code 0 is the probability 1 of STOP and epsilon choices
        reward[phys] = p.reward[z, s2]
        marks[phys] = marks_table[q, p.letter[s2]]
        round_end[phys] = p.round_end[z, s2]
        if e:
            first = t0 + table.start[(cells + 1) * A] + cells * e
            for j, k in enumerate(eps):
                z2 = int(p.eps_next[z, k])
                succ[first + j] = (z2 if frontier else p.q_of(z2)) * n + cells
        c0, t0 = c1, t1
    trans_start = np.zeros(C + 1, dtype=np.int64)
    np.cumsum(counts, out=trans_start[1:])
    return ExplicitMDP(
        product=product,
        frontier=frontier,
        num_states=N,
        choice_start=choice_start,
        choice_state=np.repeat(np.arange(N, dtype=index), np.diff(choice_start)),
        choice_action=choice_action,
        trans_start=trans_start,
        succ=succ,
        prob=_probabilities(values, code),
        reward=reward,
        marks=marks,
        round_end=round_end,
        trans_choice=np.repeat(np.arange(C, dtype=index), counts),
        prob_code=code,
        prob_values=values,
    )


def restrict(mdp: ExplicitMDP, keep: np.ndarray, *, consume: bool = False) -> ExplicitMDP:
    """The sub-MDP with only the choices where ``keep`` is True (each state keeps one).

    With ``consume`` the arrays of ``mdp`` are released one by one as their
    restricted copies are made (``mdp`` is unusable afterwards), so that the
    two models are never held in full at once.
    """
    per_state = np.add.reduceat(keep.astype(np.int64), mdp.choice_start[:-1])
    assert (per_state > 0).all(), "restrict() would leave a state without a choice"
    choices = np.flatnonzero(keep)
    counts = np.diff(mdp.trans_start)[choices]
    trans = choices if mdp.deterministic else _ranges(mdp.trans_start[choices], counts)

    def take(name: str, rows: np.ndarray):
        old = getattr(mdp, name)
        if old is None:
            return None
        if old.ndim == 1 and len(old) and old.strides[0] == 0:  # a broadcast constant
            new = np.broadcast_to(old[:1], rows.shape)
        else:
            new = old[rows]
        if consume:
            object.__setattr__(mdp, name, None)
        return new

    index = mdp.trans_choice.dtype
    if consume:
        for name in ("trans_start", "trans_choice", "choice_start"):
            object.__setattr__(mdp, name, None)
    fields = {name: take(name, choices) for name in ("choice_state", "choice_action")}
    fields |= {name: take(name, trans) for name in ("succ", "prob", "reward", "marks", "round_end", "prob_code")}
    return ExplicitMDP(
        product=mdp.product,
        frontier=mdp.frontier,
        num_states=mdp.num_states,
        choice_start=np.concatenate([[0], np.cumsum(per_state)]),
        trans_start=np.concatenate([[0], np.cumsum(counts)]),
        trans_choice=np.repeat(np.arange(len(choices), dtype=index), counts),
        prob_exact=None if mdp.prob_exact is None else tuple(mdp.prob_exact[t] for t in trans),
        prob_values=mdp.prob_values,
        **fields,
    )
