"""Bad-prefix monitors: which finite label words no infinite continuation can save.

A finite word ``w`` is a *bad prefix* of a formula when every infinite word
that starts with ``w`` violates it (Kupferman and Vardi, "Model checking of
safety properties", 2001). On an LDGBA (:mod:`ethiplan.automata.ldgba`) that
is exact and cheap: follow *every* run at once (the deterministic successor of
each state, and each epsilon-jump whenever one is open), and ``w`` is bad iff
every state reached is a trap (empty language). A policy's own run takes one
guess; this monitor takes all of them, so it tells a broken norm (no guess
could save the word) from a guess that did not hold (another guess could).

:class:`PrefixMonitor` is that subset construction, determinised over the
letters a grid can show and kept as numpy tables, so a batch of rollouts is
monitored with one table lookup per step.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache

import numpy as np

from ethiplan.automata.ldgba import LDGBA

MAX_SUBSETS = 1 << 14
"""The most reachable subsets a monitor builds (LDGBAs of norms have a handful)."""


class MonitorTooLarge(ValueError):
    """The monitor of an automaton would need more than :data:`MAX_SUBSETS` subsets."""


class PrefixMonitor:
    """The deterministic subset automaton of an LDGBA over a set of letters.

    Attributes:
        letters: the letters it reads (others raise ``KeyError`` in :meth:`column`).
        next: ``(num_states, len(letters))`` the subset after reading each letter.
        bad: ``(num_states,)`` whether a subset holds traps only (the word read is a bad prefix).
        initial: the subset of the empty word (state 0).
    """

    initial = 0

    def __init__(self, ldgba: LDGBA, letters: Iterable[int]) -> None:
        self.letters = tuple(sorted(set(int(x) for x in letters)))
        column = {x: k for k, x in enumerate(self.letters)}
        self._column = column

        def closure(states: Iterable[int]) -> frozenset[int]:
            out = set(states)
            for q in tuple(out):
                out.update(ldgba.epsilon[q])
            return frozenset(out)

        start = closure([ldgba.initial])
        index = {start: 0}
        order = [start]
        rows: list[list[int]] = []
        while len(rows) < len(order):
            subset = order[len(rows)]
            row = []
            for x in self.letters:
                succ = closure(ldgba.succ[q][x] for q in subset)
                if succ not in index:
                    if len(order) >= MAX_SUBSETS:
                        raise MonitorTooLarge(f"the monitor of {ldgba.formula or 'this automaton'} needs more "
                                         f"than {MAX_SUBSETS} subsets")
                    index[succ] = len(order)
                    order.append(succ)
                row.append(index[succ])
            rows.append(row)
        self.next = np.array(rows, dtype=np.int64).reshape(len(order), len(self.letters))
        self.bad = np.array([subset <= ldgba.trap for subset in order], dtype=bool)

    @property
    def num_states(self) -> int:
        return len(self.bad)

    def column(self, letter: int) -> int:
        """The column of :attr:`next` that reads ``letter``."""
        return self._column[int(letter)]

    def columns(self, letters: np.ndarray) -> np.ndarray:
        """:meth:`column` of each letter of an int array."""
        lookup = np.full(max(self.letters, default=0) + 1, -1, dtype=np.int64)
        lookup[list(self.letters)] = np.arange(len(self.letters))
        return lookup[np.asarray(letters, dtype=np.int64)]

    def run(self, columns: np.ndarray, moved: np.ndarray) -> np.ndarray:
        """The monitor's state after each step of a batch of words.

        Args:
            columns: int ``(T, E)``: the :meth:`column` of the letter read at
                each step of each of ``E`` words.
            moved: bool ``(T, E)``: whether step ``t`` reads a letter (an
                epsilon-action of the product reads none).

        Returns:
            int ``(T + 1, E)``: row 0 is :attr:`initial`, row ``t + 1`` the
            state after step ``t``.
        """
        T, E = columns.shape
        state = np.zeros((T + 1, E), dtype=np.int64)
        for t in range(T):
            state[t + 1] = np.where(moved[t], self.next[state[t], columns[t]], state[t])
        return state


@lru_cache(maxsize=64)
def translated(formula: str) -> LDGBA:
    """The LDGBA of formula text, translated once per text (an LDGBA is immutable, so its users share it)."""
    from ethiplan.automata.translate import translate  # noqa: PLC0415 (the translator loads on first use)

    return translate(formula)


@lru_cache(maxsize=32)
def _monitor(ldgba: LDGBA, letters: tuple[int, ...]) -> PrefixMonitor:
    return PrefixMonitor(ldgba, letters)


def monitor_of(ldgba: LDGBA, letters: Iterable[int]) -> PrefixMonitor:
    """The :class:`PrefixMonitor` of ``ldgba`` over ``letters``, cached per automaton and alphabet."""
    return _monitor(ldgba, tuple(sorted(set(int(x) for x in letters))))


def formula_monitor(formula: str, label_sets: Iterable[frozenset[str]]) -> tuple[PrefixMonitor, dict]:
    """The :class:`PrefixMonitor` of an LTL formula over the label sets a grid shows, and each set's column.

    Cached per formula and alphabet (evaluations monitor the same norms again and again).
    """
    ldgba = translated(formula)
    letter = {frozenset(s): ldgba.letter_of(s) for s in label_sets}
    monitor = monitor_of(ldgba, letter.values())
    return monitor, {s: monitor.column(x) for s, x in letter.items()}
