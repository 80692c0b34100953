"""Graph algorithms on explicit automata: SCCs, emptiness, inclusion, minimisation.

They work on a plain mutable form (:class:`Raw`) that the translator builds and
then turns into an :class:`~ethiplan.automata.ldgba.LDGBA`; the same helpers
back the acceptance checks of the tests (lasso words) and ``automaton_summary``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

from ethiplan.graphs import explore, predecessors, strongly_connected_components
from ethiplan.graphs import reachable as graph_reachable


@dataclass
class Raw:
    """An LDGBA under construction: the same conventions as ``LDGBA``, mutable lists."""

    num_letters: int
    num_sets: int
    succ: list[list[int]] = field(default_factory=list)
    marks: list[list[int]] = field(default_factory=list)
    epsilon: list[list[int]] = field(default_factory=list)
    is_det: list[bool] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    initial: int = 0
    trap: int = -1

    @property
    def n(self) -> int:
        return len(self.succ)


def accepting_sccs(n: int, labelled: Sequence[Sequence[tuple[int, int]]], full: int,
                   allowed: Sequence[bool] | None = None) -> list[list[int]]:
    """SCCs with an internal edge whose internal marks cover ``full``.

    ``labelled[v]`` lists (target, marks); nodes with ``allowed[v]`` false are left out.
    """
    ok = allowed if allowed is not None else [True] * n
    edges = [[w for w, _ in labelled[v] if ok[w]] if ok[v] else [] for v in range(n)]
    found = []
    for comp in strongly_connected_components(range(n), edges.__getitem__):
        if not ok[comp[0]]:
            continue
        members = set(comp)
        seen_edge = False
        acc = 0
        for v in comp:
            for w, m in labelled[v]:
                if w in members:
                    seen_edge = True
                    acc |= m
        if seen_edge and acc & full == full:
            found.append(comp)
    return found


def nonempty_states(raw: Raw) -> list[bool]:
    """Which states have a non-empty language (letter and epsilon edges both count)."""
    n, full = raw.n, (1 << raw.num_sets) - 1
    labelled = [[(raw.succ[q][l], raw.marks[q][l]) for l in range(raw.num_letters)]
                if raw.is_det[q] else [] for q in range(n)]
    good = [False] * n
    for comp in accepting_sccs(n, labelled, full, raw.is_det):
        for v in comp:
            good[v] = True
    preds = predecessors(range(n), lambda q: [*raw.succ[q], *raw.epsilon[q]])
    for q in graph_reachable([q for q in range(n) if good[q]], lambda v: preds.get(v, ())):
        good[q] = True
    return good


class Inclusion:
    """Exact language inclusion between states of the deterministic part (memoised).

    ``budget`` bounds the product states explored over all calls; once it is
    spent, unknown pairs answer False ("not shown included"), which every
    caller treats as "keep the automaton as it is", so only sizes change.
    """

    def __init__(self, raw: Raw, budget: int | None = None) -> None:
        self.raw = raw
        self._memo: dict[tuple[int, int], bool] = {}
        self.budget = budget

    def __call__(self, p: int, q: int) -> bool:
        """Whether L(p) is a subset of L(q), for p, q in Q_D."""
        if p == q:
            return True
        key = (p, q)
        r = self._memo.get(key)
        if r is None:
            r = self._compute(p, q)
            self._memo[key] = r
        return r

    def _compute(self, p: int, q: int) -> bool:
        raw = self.raw
        full = (1 << raw.num_sets) - 1

        def moves(pair: tuple[int, int]):
            a, b = pair
            for sa, sb, ma, mb in set(zip(raw.succ[a], raw.succ[b], raw.marks[a], raw.marks[b])):
                yield (sa, sb), (ma, mb)

        found = explore((p, q), moves, self.budget)
        if found is None:  # the budget is spent: "not shown included"
            self.budget = -1
            return False
        pairs, product_edges = found
        if self.budget is not None:
            self.budget -= len(pairs)
        edges = [[(j, ma, mb) for j, (ma, mb) in out] for out in product_edges]
        n = len(pairs)
        # L(p) \ L(q) is non-empty iff some cycle takes every mark of p's run and
        # avoids one acceptance set k of q's run.
        for k in range(raw.num_sets):
            bit = 1 << k
            labelled = [[(j, m1) for j, m1, m2 in edges[v] if not m2 & bit] for v in range(n)]
            if accepting_sccs(n, labelled, full):
                return False
        return True


def reachable(raw: Raw) -> list[int]:
    """States reachable from the initial one, in breadth-first order."""
    return graph_reachable([raw.initial], lambda q: [*raw.succ[q], *raw.epsilon[q]])


def quotient(raw: Raw, block: Sequence[int], keep: Sequence[int] | None = None) -> Raw:
    """The automaton on blocks: ``block[q]`` names q's class; representatives are
    the first member of each class in ``keep`` order (default: breadth-first
    from the initial state), renumbered so the initial state is 0."""
    order = keep if keep is not None else reachable(raw)
    rep: dict[int, int] = {}
    for q in order:
        rep.setdefault(block[q], q)
    new_id = {b: i for i, b in enumerate(rep)}
    out = Raw(raw.num_letters, raw.num_sets)
    for b, q in rep.items():
        out.succ.append([new_id[block[t]] for t in raw.succ[q]])
        out.marks.append(list(raw.marks[q]))
        eps = []
        for t in raw.epsilon[q]:
            nt = new_id[block[t]]
            if nt not in eps:
                eps.append(nt)
        out.epsilon.append(eps)
        out.is_det.append(raw.is_det[q])
        out.names.append(raw.names[q] if raw.names else "")
    out.initial = new_id[block[raw.initial]]
    out.trap = new_id[block[raw.trap]] if raw.trap >= 0 and block[raw.trap] in new_id else -1
    return out


def bisimulation_blocks(raw: Raw) -> list[int]:
    """The coarsest partition where equivalent states agree on Q_N/Q_D, marks,
    successor classes and epsilon-target classes (merging them keeps the language)."""
    n = raw.n
    block = [(1 if raw.is_det[q] else 0) + (2 if q == raw.trap else 0) for q in range(n)]
    while True:
        sigs: dict[tuple, int] = {}
        new = [0] * n
        for q in range(n):
            sig = (block[q],
                   tuple(zip((block[t] for t in raw.succ[q]), raw.marks[q])),
                   frozenset(block[t] for t in raw.epsilon[q]))
            new[q] = sigs.setdefault(sig, len(sigs))
        if len(set(new)) == len(set(block)):
            return new
        block = new


def lasso_product_accepts(n_states: int, num_sets: int, initial: int, prefix_len: int,
                          letters: Sequence[int], moves, in_det=None) -> bool:
    """Lasso acceptance on the product of a word with an automaton.

    ``moves(q, letter)`` yields (target, marks, consumes) triples: a letter move
    (consumes=True) or an epsilon move. Accepting: a reachable SCC whose internal
    edges carry every set (with no sets: a cycle inside ``in_det``).
    """
    n = len(letters)
    nxt = [i + 1 for i in range(n - 1)] + [prefix_len]

    def word_moves(node: tuple[int, int]):
        pos, q = node
        for t, m, consumes in moves(q, letters[pos]):
            yield ((nxt[pos], t) if consumes else (pos, t)), m

    nodes, edges = explore((0, initial), word_moves)
    full = (1 << num_sets) - 1
    allowed = None
    if in_det is not None and num_sets == 0:
        allowed = [in_det(q) for _, q in nodes]
    return bool(accepting_sccs(len(nodes), edges, full, allowed))


def accepts_lasso(aut, prefix: Sequence[Iterable[str]], loop: Sequence[Iterable[str]]) -> bool:
    """Whether an :class:`~ethiplan.automata.ldgba.LDGBA` accepts ``prefix . loop^omega``,
    epsilon-jumps included (some jump point must lead to an accepting run)."""
    letters = [aut.letter_of(x) for x in list(prefix) + list(loop)]

    def moves(q: int, letter: int):
        yield aut.succ[q][letter], aut.marks[q][letter], True
        for t in aut.epsilon[q]:
            yield t, 0, False

    return lasso_product_accepts(aut.num_states, aut.num_sets, aut.initial, len(prefix),
                                 letters, moves, lambda q: q in aut.deterministic)
