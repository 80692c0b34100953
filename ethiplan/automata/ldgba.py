"""The LDGBA type (the paper's Definition 2), in the explicit form the product uses.

Conventions (every producer of an :class:`LDGBA` keeps them; :meth:`LDGBA.check`
verifies them):

* Letters are subsets of ``aps`` encoded as bitmasks: bit ``i`` set means
  ``aps[i]`` holds. A cell's label set maps to a letter by ``letter_of``.
* ``succ[q][letter]`` is the unique successor on a letter, for every state
  (the initial part is determinised too, so the only choice an agent ever
  makes in the automaton is an epsilon-jump). Transitions from Q_D stay in Q_D.
* ``epsilon[q]`` lists the epsilon-jump targets of ``q``; non-empty only for
  q in Q_N, and every target is in Q_D.
* Acceptance is transition-based generalized Büchi: ``marks[q][letter]`` is a
  bitmask of the acceptance sets F_1..F_f that the transition from ``q`` on
  ``letter`` belongs to. Only transitions inside Q_D carry marks. A run is
  accepting iff it takes a transition of every set infinitely often (with
  f = 0: iff it stays in Q_D forever, i.e. it takes an epsilon-jump).
  The paper's state-based reading "q' = delta(q, l) in F_i" is the special
  case where marks depend on the target only.
* ``trap`` holds the states from which no accepting run exists (the rejecting
  sinks after the translator merged them); the product ends episodes there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

AutState = int
Letter = int


@dataclass(frozen=True)
class LDGBA:
    """A limit-deterministic generalized Büchi automaton (Definition 2).

    Attributes:
        aps: atomic propositions; bit i of a letter is ``aps[i]``.
        initial: q0.
        deterministic: Q_D as a frozenset (Q_N is the rest).
        succ: ``succ[q][letter]`` -> successor state (total, deterministic).
        marks: ``marks[q][letter]`` -> bitmask of acceptance sets of that transition.
        epsilon: ``epsilon[q]`` -> tuple of epsilon-jump targets (in Q_D).
        num_sets: f, the number of acceptance sets.
        trap: states with empty language.
        names: a human-readable description of each state (for HOA/dot).
        formula: the formula this automaton was built from, as text.
        norm_sets: bitmask of the acceptance sets that track hard norms rather
            than the task (0: not known apart, every set is the task's). Only an
            automaton conjoined from separate task and norm automata knows it
            (:func:`ethiplan.automata.hoa_read.conjoin`), and never every set: a task
            with no set of its own has nothing to put first. With ``rewards { frontier
            task }`` the product pays nothing for these sets and ends each round with
            them, after the task's (:mod:`ethiplan.product.product`).
    """

    aps: tuple[str, ...]
    initial: AutState
    deterministic: frozenset[AutState]
    succ: tuple[tuple[AutState, ...], ...]
    marks: tuple[tuple[int, ...], ...]
    epsilon: tuple[tuple[AutState, ...], ...]
    num_sets: int
    trap: frozenset[AutState]
    names: tuple[str, ...] = ()
    formula: str = ""
    norm_sets: int = 0

    @property
    def num_states(self) -> int:
        return len(self.succ)

    @property
    def num_letters(self) -> int:
        return 1 << len(self.aps)

    @property
    def num_epsilon(self) -> int:
        """The number of epsilon-jumps (edges), summed over states."""
        return sum(len(t) for t in self.epsilon)

    def letter_of(self, props: Iterable[str]) -> Letter:
        """The letter of a label set; names that are not APs are ignored."""
        props = set(props)
        return sum(1 << i for i, ap in enumerate(self.aps) if ap in props)

    def check(self) -> None:
        """Raise AssertionError if a convention above is broken (an internal bug)."""
        n, k = self.num_states, self.num_letters
        assert 0 <= self.initial < n
        assert len(self.marks) == n and len(self.epsilon) == n
        full = (1 << self.num_sets) - 1
        assert self.norm_sets & ~full == 0, "norm_sets names a set the automaton lacks"
        assert self.norm_sets != full or full == 0, "norm_sets covers every set"
        for q in range(n):
            assert len(self.succ[q]) == k and len(self.marks[q]) == k
            for letter in range(k):
                t = self.succ[q][letter]
                assert 0 <= t < n
                if q in self.deterministic:
                    assert t in self.deterministic, f"Q_D state {q} leaves Q_D"
                else:
                    assert self.marks[q][letter] == 0, f"Q_N state {q} carries a mark"
                assert self.marks[q][letter] & ~full == 0
            if q in self.deterministic:
                assert not self.epsilon[q], f"epsilon-jump from Q_D state {q}"
            assert all(t in self.deterministic for t in self.epsilon[q])
