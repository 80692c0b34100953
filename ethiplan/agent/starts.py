"""Training episodes that start as if the agent had already seen a few labels.

Random start cells (Algorithm 1, line 7) spread the agent over the grid, but
every episode still starts in the automaton's initial state: the later stages
of a task (reach ``b`` once ``a`` is done; reach ``y`` while ``x`` is owed) are
only met where the earlier stages end, and on a map whose goals lie far apart
their values spread over the map slowly. With ``prefix_starts`` rho, a training
episode starts, with probability rho, after a random *word* of label sets: in
the automaton state (and acceptance frontier) that the word leads to, with the
word as the agent's label window. The task-unaware agent reads the stage of its
task from that window, exactly as it does after walking over those labels.

A word is one the agent could have seen: 1 to k non-empty label sets of the
map, consecutive ones different (as in the label window), each followed by a
step on an unlabelled cell where the map has one (the walk between labelled
cells). Words that break a hard norm or make the task impossible are left out.
The start state is drawn uniformly over the distinct automaton states the
words reach, then uniformly over the words that reach it, so a state reached
by few words is not starved. Evaluations always start at the spec's start with
an empty window. Only a spec's own product env starts this way: behind the
shield (whose belief starts at the spec's start) and on wrapped Gymnasium envs
the option has no effect.
"""

from __future__ import annotations

from collections import defaultdict
from itertools import islice

import numpy as np

MAX_WORDS = 4096


class PrefixStarts:
    """The start states and label windows of words of label sets, and draws from them.

    Args:
        product: the product (:class:`~ethiplan.product.product.Product`).
        k: the label window's length (the words' longest length).
        max_words: the most words enumerated, shortest first.

    Attributes: ``z`` (the distinct automaton parts the words reach) and
    ``windows`` (for each, an ``(m, k)`` array of the label windows that reach it).
    """

    def __init__(self, product, k: int, max_words: int = MAX_WORDS) -> None:
        groups: dict[int, list[tuple[int, ...]]] = defaultdict(list)
        for word, z in islice(_words(product, int(k)), max_words):
            groups[z].append(word)
        self.k = int(k)
        self.z = np.array(sorted(groups), dtype=np.int64)
        self.windows = [self._windows(groups[int(z)]) for z in self.z]

    def _windows(self, words: list[tuple[int, ...]]) -> np.ndarray:
        """The label windows of ``words``: right-aligned, padded with 0 (as :mod:`ethiplan.agent.history`)."""
        out = np.zeros((len(words), self.k), dtype=np.int64)
        for i, word in enumerate(words):
            out[i, self.k - len(word):] = word
        return out

    def __len__(self) -> int:
        return len(self.z)

    def draw(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` start states: their automaton parts ``(n,)`` and label windows ``(n, k)``."""
        which = rng.integers(len(self.z), size=n)
        windows = np.empty((n, self.k), dtype=np.int64)
        for i, w in enumerate(which.tolist()):
            table = self.windows[w]
            windows[i] = table[rng.integers(len(table))]
        return self.z[which], windows


def _words(product, k: int):
    """``(word, z)`` of every word of 1..k label sets the agent could have seen, shortest first."""
    codes = np.asarray(product.pomdp.label_code)
    n = product.num_cells
    # One cell per label set: the automaton reads a cell's letter only.
    cell_of = {int(c): int(np.flatnonzero(codes == c)[0]) for c in np.unique(codes) if c != 0}
    unlabelled = np.flatnonzero(codes == 0)
    walk = () if not len(unlabelled) else (int(unlabelled[0]),)
    frontier = [((), int(product.initial_z))]
    for _ in range(max(k, 0)):
        longer = []
        for word, z in frontier:
            for code, cell in cell_of.items():
                if word and word[-1] == code:
                    continue
                z2, ok = z, True
                for s in (cell, *walk):
                    i = z2 * n + s
                    ok = ok and not product.violation.flat[i]
                    z2 = int(product.next_z.flat[i])
                if not ok or product.trap_z[z2]:
                    continue  # and so is every longer word that starts with it
                longer.append((word + (code,), z2))
                yield word + (code,), z2
        frontier = longer
