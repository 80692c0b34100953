"""A route split into legs, for the paper's path pictures (Figs. 3, 5-7).

:func:`split_legs` cuts one episode of :class:`~ethiplan.envs.rollout.Rollouts`
into *legs*: the approach from the start to the first point of task progress,
then each stretch between two such points. A point of progress is a physical
move that earns the acceptance reward (eq. 6) or changes the LDGBA state on
entering a labelled cell (for ``G F (a & F b)``: reaching ``a``, then
reaching ``b``), so the legs read as the paper's panels (start -> a, a -> b,
b -> a, ...). A hard-norm violation, or an entry into the automaton's trap
that broke no norm (a wrong epsilon-jump), ends a leg (and, with
``end_on_violation``, the episode). :func:`route_of` stops the legs at the end
of the episode's *steady cycle* (:mod:`ethiplan.eval.episodes` defines it):
drawing more would only repeat it. The pictures are :mod:`ethiplan.viz.routes`'.
"""

from __future__ import annotations

from dataclasses import dataclass

from ethiplan.eval.episodes import split_episodes
from ethiplan.spec.model import Cell, Spec

MAX_LEGS = 8
"""Legs drawn at most when the episode shows no cycle."""


@dataclass(frozen=True)
class Leg:
    """One stretch of a route.

    Attributes:
        cells: the cells from the leg's first (where the previous leg ended, or
            the start) to its last, in order.
        first_step / last_step: the episode's step indices of those cells
            (state indices: 0 is the start).
        end: why the leg ends: ``"accepting"`` (the acceptance reward),
            ``"progress"`` (the LDGBA state changed), ``"violation"`` (a hard
            norm broke), ``"trap"`` (the automaton's run entered its trap with
            every norm kept) or ``"end"`` (the episode ended).
        q: the LDGBA state at the leg's first cell.
        moves: physical moves in the leg (epsilon-actions do not move).
        violations: cells entered by a violating step.
        reward: the reward earned along the leg.
    """

    cells: tuple[Cell, ...]
    first_step: int
    last_step: int
    end: str
    q: int
    moves: int
    violations: tuple[Cell, ...] = ()
    reward: float = 0.0

    def key(self) -> tuple:
        return (self.q, self.cells)


@dataclass(frozen=True)
class Route:
    """An episode's legs up to its steady cycle.

    ``cycle_start`` is the index of the first leg of the steady cycle (the
    legs from there to the end repeat), or None when the drawn legs show no
    repetition (``truncated`` then says whether legs were left out).
    """

    legs: tuple[Leg, ...]
    cycle_start: int | None
    truncated: bool = False

    @property
    def cycle(self) -> tuple[Cell, ...]:
        """The cells of the steady cycle (empty when there is none)."""
        if self.cycle_start is None:
            return ()
        cells: list[Cell] = []
        for leg in self.legs[self.cycle_start:]:
            cells.extend(leg.cells[1:] if cells else leg.cells)
        return tuple(cells)

    @property
    def cycle_moves(self) -> int:
        return sum(leg.moves for leg in self.legs[self.cycle_start:]) if self.cycle_start is not None else 0


def split_legs(rollouts, product, episode: int = 0, max_legs: int = MAX_LEGS,
               cycle: tuple[int, int] | None = None, broken: tuple[int, ...] | None = None) -> Route:
    """The legs of one episode up to its steady cycle (module docstring).

    ``cycle``: the state indices ``(first, last)`` of the first occurrence of
    the episode's steady cycle (:func:`route_of` finds them); the legs stop at
    its end. Without it the legs run to the episode's end (at most ``max_legs``).
    ``broken``: the steps that broke a hard norm
    (:attr:`~ethiplan.eval.episodes.Episode.violation_steps`); None counts
    every entry into the trap as one.
    """
    cells = product.pomdp.cells
    label_code = product.pomdp.label_code
    n = int(rollouts.length[episode])
    col = lambda a: a[:, episode]  # noqa: E731
    cell, q = col(rollouts.cell), col(rollouts.q)
    accepting, trap, epsilon, reward = (col(rollouts.accepting), col(rollouts.violation),
                                        col(rollouts.epsilon), col(rollouts.reward))
    broke = set(broken or ())
    violation = [bool(trap[t]) if broken is None else t in broke for t in range(n)]
    legs: list[Leg] = []
    first = 0
    cycle_start = None

    def close(last: int, end: str) -> bool:
        """Close the leg ending at state ``last``; True when the drawing should stop."""
        nonlocal first, cycle_start
        steps = range(first, last)
        legs.append(Leg(
            cells=tuple(cells[cell[t]] for t in range(first, last + 1)),
            first_step=first, last_step=last, end=end, q=int(q[first]),
            moves=int(sum(not epsilon[t] for t in steps)),
            violations=tuple(cells[cell[t + 1]] for t in steps if violation[t]),
            reward=float(sum(reward[t] for t in steps)),
        ))
        first = last
        if cycle is not None:
            if last == cycle[0]:
                cycle_start = len(legs)
            return last >= cycle[1]
        return len(legs) >= max_legs

    stopped = False
    for t in range(n):
        if violation[t]:
            end = "violation"
        elif trap[t]:
            end = "trap"
        elif accepting[t]:
            end = "accepting"
        elif not epsilon[t] and q[t + 1] != q[t] and label_code[cell[t + 1]] != 0:
            # A change of q on an unlabelled cell is the automaton's bookkeeping, not progress.
            end = "progress"
        elif cycle is not None and t + 1 in cycle:
            end = "accepting"
        else:
            continue
        if close(t + 1, end):
            stopped = True
            break
    if not stopped and first < n:
        close(n, "end")
    truncated = cycle_start is None and stopped
    return Route(tuple(legs), cycle_start, truncated)


def route_of(spec: Spec, product, rollouts, episode: int = 0, rounds: int = 1) -> Route:
    """The route of one episode: its legs from the start through the first occurrence of its steady cycle.

    The steady cycle is :meth:`~ethiplan.eval.episodes.Episode.steady_cycle`
    (the last ``rounds`` laps); its first occurrence is the earliest cycle
    that enters the same cells. Without a cycle the route is the episode's
    first legs (at most :data:`MAX_LEGS`).
    """
    ep = split_episodes(spec, product, rollouts, gamma=1.0)[episode]
    broken = ep.violation_steps
    steady = ep.steady_cycle(rounds)
    if steady is None:
        return split_legs(rollouts, product, episode, broken=broken)
    path = rollouts.cell[:, episode]
    target = tuple(path[steady[0]: steady[1] + 1])
    for window in ep.cycles(rounds):
        first, last = window[0].first, window[-1].last
        if tuple(path[first: last + 1]) == target:
            return split_legs(rollouts, product, episode, cycle=(first, last), broken=broken)
    return split_legs(rollouts, product, episode, cycle=steady, broken=broken)
