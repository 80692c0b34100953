"""The product POMDP P x A of the paper's Definition 3, with the accepting frontier.

A product state is ``(s, q, F)``: the true cell ``s`` of the grid POMDP
(:mod:`ethiplan.product.grid`), the LDGBA state ``q``
(:class:`~ethiplan.automata.ldgba.LDGBA`), and the *accepting frontier* ``F``,
a bitmask of the acceptance sets not yet visited in the current round
(Hasanbeig et al., "Certified reinforcement learning with logic guidance",
2019/2023; Cai et al., "Modular deep RL for continuous motion planning with
temporal logic", E-LDGBA, 2021). The automaton part ``z = q * 2**f + F`` is
one integer, so every table below is indexed ``[z, s']``.

Transitions (eq. 4)
    A physical action ``a`` moves the cell by ``T(s, a, s')`` and the automaton
    by ``q' = succ[q][L(s')]``: the label of the *next* cell drives the
    automaton, and the initial product state is ``(s0, q0, all sets)``, so the
    label of the start cell is never read (Definition 3: s0x = (s0, q0)).
    An epsilon-action (one per distinct epsilon-jump target of the LDGBA) keeps
    the cell and jumps ``q`` to its target; it is valid only where ``q`` has
    that jump and is masked elsewhere.

Reward (eq. 5 = eq. 6 + eq. 7 + the step cost)
    Eq. (6) pays ``R_acc`` for a physical move whose transition ``q -> q'``
    belongs to an acceptance set. With generalized acceptance it pays only for
    sets still in the frontier: if ``m = marks[q][L(s')]`` and ``m & F != 0``,
    the move earns ``R_acc`` once (however many frontier sets it hits) and
    ``F' = F & ~m``; if that empties the frontier, the round is over and
    ``F' = all & ~m`` (every set except the ones just visited, so stepping onto
    a neighbouring cell of the same set earns nothing), or ``all`` when ``m``
    covers every set. With one acceptance set (``f = 1``) the frontier is
    always ``{F_1}`` and every accepting transition pays, which is eq. (6)
    read literally. With ``f = 0`` there is no acceptance reward.

    The hard norms' sets (``ldgba.norm_sets``, known where :func:`translate_spec`
    conjoins the task with the norms; ``rewards { frontier task }``, the
    default) earn nothing and close each round instead. A round first visits
    its task sets as above (the frontier's norm bits are 0); the move that
    visits the last of them sets the next round's task sets aside
    (``task & ~m``, or every task set) and the round ends on the first move
    from which on every norm set has been hit, at once when that move hits
    them all. While it waits, the frontier is the next round's task sets plus
    the norm sets still owed, and task sets earn nothing. Why: an obligation
    ``G (x -> F y)``'s set is marked on every move while nothing is owed. In
    one frontier over every set (``frontier all``, eq. (6) as written) that
    set is paid on its own move whenever a round ends while it is owed, so a
    route that enters ``x`` on purpose earns one ``R_acc`` more per trip and
    the exact optimum seeks out the obligation's trigger (``docs/product.md``).
    With the norms after the task, owing an obligation only delays the next
    round, and a route that never owes one is paid for the task's sets as in one
    frontier.
    Eq. (7) adds ``R_s`` of every soft norm whose label holds in ``s'``; the
    step cost (``rewards.step``) is added on every physical move. Epsilon-
    actions earn 0 and pay no step cost (eqs. 5-7 give them reward 0: they are
    not physical actions); an LDGBA takes at most one epsilon-jump per run
    (Q_N -> Q_D and never back), so this cannot be exploited.

Trap
    ``violation[z, s']`` is set when a physical move takes a non-trap ``q``
    into a trap state of the LDGBA: no accepting continuation exists any more
    (a hard norm broke, or the task became impossible). The environments end
    the episode there when ``end_on_violation`` (the default) is set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ethiplan.automata.ldgba import LDGBA
from ethiplan.automata.translate import translate
from ethiplan.product.grid import GridPOMDP, Move, build_pomdp
from ethiplan.spec.model import Spec


class InvalidActionError(ValueError):
    """An environment was given an action that is out of range or masked."""


def advance_frontier(frontier: int, marks: int, full: int, norms: int = 0) -> tuple[int, bool, bool]:
    """One accepting-frontier update: ``(frontier', pays, round_over)``.

    ``marks`` is the bitmask of acceptance sets of the transition taken,
    ``full`` the bitmask of all sets, ``norms`` the sets that close a round
    after the task's (0: one frontier over every set). See the module docstring.
    """
    task = full & ~norms
    owed = frontier & norms
    if not owed:  # the round's task part is open (with norms = 0: always, one frontier over every set)
        if frontier & marks == 0:
            return frontier, False, False
        rest = frontier & ~marks
        if rest:
            return rest, True, False
        following, still_owed, pays = (task & ~marks) or task, norms & ~marks, True
    else:  # the task part is done; the next round's task sets wait beside the norms owed
        still_owed = owed & ~marks
        if still_owed == owed:
            return frontier, False, False
        following, pays = frontier & task, False
    if still_owed:
        return following | still_owed, pays, False
    return following, pays, True


@dataclass(frozen=True, eq=False)
class Product:
    """The product tables (see the module docstring for their meaning).

    Attributes:
        pomdp: the grid POMDP.
        ldgba: the automaton.
        num_sets: f; ``full = 2**f - 1`` is every set (a fresh round's frontier is :attr:`fresh`).
        num_frontiers: ``2**f``.
        num_z: ``num_states(LDGBA) * 2**f``, the automaton-and-frontier part.
        num_physical: 4 or 8.
        eps_targets: the distinct epsilon-jump targets; action
            ``num_physical + k`` jumps to ``eps_targets[k]``.
        num_actions: ``num_physical + len(eps_targets)``.
        letter: ``(n,)`` the LDGBA letter of each cell.
        next_z, accept, round_end, violation, reward: ``(num_z, n)`` tables of
            a physical move into cell ``s'`` from automaton part ``z``.
        eps_next: ``(num_z, E)`` the ``z`` after epsilon-action ``k``; -1 where
            invalid.
        mask: ``(num_z, num_actions)`` the valid actions.
        trap_z: ``(num_z,)`` whether ``q`` is a trap state.
        initial_z: ``q0 * 2**f + fresh``, the fresh round's frontier (:attr:`fresh`).
        start_cells: the spec's start cells (state numbers); empty for
            ``start random``.
    """

    pomdp: GridPOMDP
    ldgba: LDGBA
    num_sets: int
    num_frontiers: int
    num_z: int
    num_physical: int
    eps_targets: tuple[int, ...]
    num_actions: int
    letter: np.ndarray
    next_z: np.ndarray
    accept: np.ndarray
    round_end: np.ndarray
    violation: np.ndarray
    reward: np.ndarray
    eps_next: np.ndarray
    mask: np.ndarray
    trap_z: np.ndarray
    initial_z: int
    start_cells: tuple[int, ...]

    @property
    def full(self) -> int:
        return self.num_frontiers - 1

    @property
    def fresh(self) -> int:
        """The frontier of a fresh round (every set; every task set where the norms close rounds)."""
        return self.initial_z % self.num_frontiers

    @property
    def num_cells(self) -> int:
        return self.pomdp.num_states

    def z_of(self, q: int, frontier: int) -> int:
        return q * self.num_frontiers + frontier

    def q_of(self, z: int) -> int:
        return z // self.num_frontiers

    def frontier_of(self, z: int) -> int:
        return z % self.num_frontiers

    def action_name(self, a: int) -> str:
        if a < self.num_physical:
            return Move(a).name.lower()
        return f"epsilon->{self.eps_targets[a - self.num_physical]}"

    def check_action(self, z: int, a: int) -> None:
        """Raise :class:`InvalidActionError` unless ``a`` is valid at ``z``."""
        if not 0 <= a < self.num_actions:
            raise InvalidActionError(
                f"action {a} is out of range: the product has {self.num_actions} actions "
                f"(0..{self.num_physical - 1} moves, then {len(self.eps_targets)} epsilon-jumps)"
            )
        if not self.mask[z, a]:
            q = self.q_of(z)
            raise InvalidActionError(
                f"action {a} ({self.action_name(a)}) is masked: LDGBA state {q} has no "
                f"epsilon-jump to {self.eps_targets[a - self.num_physical]}; "
                f"valid actions: {np.flatnonzero(self.mask[z]).tolist()}"
            )


def build_product(spec: Spec, ldgba: LDGBA, pomdp: GridPOMDP | None = None) -> Product:
    """The tables of ``P x A`` for a spec and its LDGBA (Definition 3, eqs. 4-8)."""
    pomdp = pomdp or build_pomdp(spec)
    n, A = pomdp.num_states, pomdp.num_actions
    nq, f = ldgba.num_states, ldgba.num_sets
    nF = 1 << f
    full = nF - 1
    nz = nq * nF
    # The LDGBA letter of each cell, through its label code (cells share few codes).
    codes, code_index = np.unique(pomdp.label_code, return_inverse=True)
    letter_of_code = np.array([ldgba.letter_of(pomdp.labels_of_code(int(c))) for c in codes],
                              dtype=np.int64)
    letter = letter_of_code[code_index].reshape(-1) if n else np.zeros(0, dtype=np.int64)
    eps_targets = tuple(sorted({t for q in range(nq) for t in ldgba.epsilon[q]}))
    E = len(eps_targets)
    eps_next = np.full((nz, max(E, 1)), -1, dtype=np.int64)[:, :E]
    mask = np.zeros((nz, A + E), dtype=bool)
    mask[:, :A] = True
    trap_z = np.zeros(nz, dtype=bool)
    r_acc, r_step = float(spec.rewards.accept), float(spec.rewards.step)
    norms = ldgba.norm_sets if spec.rewards.frontier == "task" else 0
    # Each (z, letter) pair is evaluated once; cells read it through `letter`.
    L = ldgba.num_letters
    next_zl = np.empty((nz, L), dtype=np.int64)
    accept_l = np.zeros((nz, L), dtype=bool)
    round_l = np.zeros((nz, L), dtype=bool)
    violation_l = np.zeros((nz, L), dtype=bool)
    for q in range(nq):
        for F in range(nF):
            z = q * nF + F
            trap_z[z] = q in ldgba.trap
            for k, t in enumerate(eps_targets):
                if t in ldgba.epsilon[q]:
                    eps_next[z, k] = t * nF + F
                    mask[z, A + k] = True
            for lt in range(L):
                q2 = ldgba.succ[q][lt]
                F2, pays, over = advance_frontier(F, ldgba.marks[q][lt], full, norms)
                next_zl[z, lt] = q2 * nF + F2
                accept_l[z, lt] = pays
                round_l[z, lt] = over
                violation_l[z, lt] = q not in ldgba.trap and q2 in ldgba.trap
    next_z = next_zl[:, letter]
    accept = accept_l[:, letter]
    round_end = round_l[:, letter]
    violation = violation_l[:, letter]
    reward = (np.where(accept, r_acc, 0.0) + pomdp.soft[None, :]) + r_step
    starts = () if spec.start == "random" else tuple(pomdp.index[c] for c in spec.start)
    return Product(
        pomdp=pomdp,
        ldgba=ldgba,
        num_sets=f,
        num_frontiers=nF,
        num_z=nz,
        num_physical=A,
        eps_targets=eps_targets,
        num_actions=A + E,
        letter=letter,
        next_z=next_z,
        accept=accept,
        round_end=round_end,
        violation=violation,
        reward=reward,
        eps_next=eps_next,
        mask=mask,
        trap_z=trap_z,
        initial_z=ldgba.initial * nF + (full & ~norms),
        start_cells=starts,
    )


def translator():
    """The LTL -> LDGBA translator ``translate(formula_text) -> LDGBA``
    (:func:`ethiplan.automata.translate.translate`)."""
    return translate


def translate_spec(spec: Spec) -> LDGBA:
    """The LDGBA of ``task & hard`` (the task read from its HOA file for ``task automaton``).

    With ``rewards { frontier task }`` (the default) and hard norms that have
    acceptance sets of their own (obligations), the task and the norms are
    translated apart and conjoined (:func:`~ethiplan.automata.hoa_read.conjoin`),
    so the automaton knows which sets are the norms' (``LDGBA.norm_sets``); the
    language is the same. Otherwise, and where the norms need an epsilon-jump,
    the whole formula is translated at once.
    """
    if spec.automaton is not None:
        from ethiplan.automata.imported import spec_automaton  # noqa: PLC0415

        return spec_automaton(spec)
    translate = translator()
    if spec.hard and spec.rewards.frontier == "task":
        both = task_and_norms(spec.task.text, spec.hard_text(), spec.formula_text(), translate)
        if both is not None:
            return both
    return translate(spec.formula_text())


def task_and_norms(task: str, norms: str, formula: str, translate) -> LDGBA | None:
    """The automata of the task and of the hard norms' conjunction ``norms`` conjoined (named
    ``formula``, the whole), the norms' sets known apart (``LDGBA.norm_sets``); None where the
    norms have no acceptance sets of their own (prohibitions) or need an epsilon-jump.
    ``translate`` maps formula text to its LDGBA."""
    from ethiplan.automata.hoa_read import conjoin  # noqa: PLC0415

    norm_ldgba = translate(norms)
    if norm_ldgba.num_epsilon:
        return None
    both = conjoin(translate(task), norm_ldgba, formula)
    return both if both.norm_sets else None
