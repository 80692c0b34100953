"""Graph and numeric algorithms on an :class:`~ethiplan.verify.mdp.ExplicitMDP`.

* :func:`maximal_end_components`: the MEC decomposition (Baier and Katoen,
  *Principles of Model Checking*, 2008, Alg. 47), by repeated SCC refinement.
* :func:`accepting_states`: the union of the accepting MECs for
  transition-based generalized Büchi acceptance: a MEC is accepting if it
  contains, for every acceptance set, a transition of that set (of an action
  of the MEC). With ``f = 0`` a MEC is accepting if it lies in Q_D.
  A run satisfies the LDGBA with maximal probability by reaching them
  (BK08, Thm. 10.127 for Büchi; the generalized case is the same argument).
* :func:`max_reachability`: Pmax(F target) by prob-0 / prob-1 precomputation
  (BK08 Alg. 45/46) and value iteration on the rest.
* :func:`discounted_value_iteration`: the optimal discounted value (eq. 9),
  an optimal policy, and its exact value by a linear solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ethiplan.graphs import strongly_connected_components
from ethiplan.verify.mdp import ExplicitMDP


@dataclass(frozen=True)
class EndComponent:
    """A maximal end component: its states and, per state, its choices."""

    states: frozenset[int]
    choices: dict[int, tuple[int, ...]]


def maximal_end_components(mdp: ExplicitMDP, states=None) -> list[EndComponent]:
    """The MECs of ``mdp`` (restricted to ``states`` if given)."""
    succs = [mdp.succ[mdp.trans_start[c]:mdp.trans_start[c + 1]].tolist()
             for c in range(mdp.num_choices)]
    universe = set(range(mdp.num_states)) if states is None else set(states)
    queue = [universe]
    result: list[EndComponent] = []
    while queue:
        T = queue.pop()
        while True:
            act = {x: [c for c in mdp.choices(x) if all(y in T for y in succs[c])] for x in T}
            dead = {x for x, cs in act.items() if not cs}
            if not dead:
                break
            T = T - dead
        if not T:
            continue
        edges = {x: sorted({y for c in act[x] for y in succs[c]}) for x in T}
        comps = strongly_connected_components(sorted(T), edges.__getitem__)
        if len(comps) == 1:
            result.append(EndComponent(frozenset(T), {x: tuple(act[x]) for x in T}))
        else:
            queue.extend(set(comp) for comp in comps)
    return result


def accepting_states(mdp: ExplicitMDP, mecs: list[EndComponent] | None = None) -> np.ndarray:
    """A bool mask of the states of accepting MECs (see the module docstring)."""
    ldgba = mdp.product.ldgba
    full = (1 << ldgba.num_sets) - 1
    target = np.zeros(mdp.num_states, dtype=bool)
    for mec in mecs if mecs is not None else maximal_end_components(mdp):
        qs = {mdp.q_of(x) for x in mec.states}
        if qs & ldgba.trap or not qs <= ldgba.deterministic:
            continue
        seen = 0
        for cs in mec.choices.values():
            for c in cs:
                for t in mdp.transitions(c):
                    seen |= int(mdp.marks[t])
        if seen & full == full:
            target[list(mec.states)] = True
    return target


def _can_reach(mdp: ExplicitMDP, target: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
    """States that reach ``target`` with positive probability (backward search).

    With ``allowed`` (a choice mask) only those choices count.
    """
    preds: list[list[int]] = [[] for _ in range(mdp.num_states)]
    for t in range(len(mdp.succ)):
        c = int(mdp.trans_choice[t])
        if allowed is None or allowed[c]:
            preds[int(mdp.succ[t])].append(int(mdp.choice_state[c]))
    seen = target.copy()
    stack = list(np.flatnonzero(target))
    while stack:
        y = stack.pop()
        for x in preds[y]:
            if not seen[x]:
                seen[x] = True
                stack.append(x)
    return seen


def prob1_max(mdp: ExplicitMDP, target: np.ndarray) -> np.ndarray:
    """States from which some policy reaches ``target`` almost surely (BK08 Alg. 46)."""
    U = _can_reach(mdp, target)
    while True:
        # choices whose every successor stays in U
        inside = np.ones(mdp.num_choices, dtype=bool)
        np.logical_and.at(inside, mdp.trans_choice, U[mdp.succ])
        R = _can_reach(mdp, target, allowed=inside & U[mdp.choice_state])
        R &= U
        if (R == U).all():
            return U
        U = R


def _backup(mdp: ExplicitMDP, values: np.ndarray) -> np.ndarray:
    """Per choice: sum over its transitions of prob * values[t]."""
    return np.add.reduceat(mdp.prob * values, mdp.trans_start[:-1])


def _max_per_state(mdp: ExplicitMDP, q: np.ndarray) -> np.ndarray:
    return np.maximum.reduceat(q, mdp.choice_start[:-1])


def max_reachability(mdp: ExplicitMDP, target: np.ndarray, tol: float = 1e-13,
                     max_iter: int = 1_000_000) -> np.ndarray:
    """Pmax(F target) for every state."""
    can = _can_reach(mdp, target)
    one = prob1_max(mdp, target)
    v = one.astype(np.float64)
    rest = can & ~one
    if not rest.any():
        return v
    for _ in range(max_iter):
        new = _max_per_state(mdp, _backup(mdp, v[mdp.succ]))
        new = np.where(rest, new, v)
        delta = float(np.max(np.abs(new - v)))
        v = new
        if delta < tol:
            break
    return v


@dataclass(frozen=True, eq=False)
class DiscountedSolution:
    """The optimal discounted value and a deterministic optimal policy.

    ``value`` is the exact value of ``policy`` (a linear solve); ``residual``
    is its Bellman residual ``max |T V - V|``, so ``|value - V*| <=
    residual / (1 - gamma)``, which is at most the tolerance asked for.
    ``policy[x]`` is a choice index.
    """

    value: np.ndarray
    policy: np.ndarray
    q: np.ndarray
    iterations: int
    gamma: float
    residual: float


def _bellman(mdp: ExplicitMDP, v: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    q = _backup(mdp, mdp.reward + gamma * v[mdp.succ])
    return q, _max_per_state(mdp, q)


def discounted_value_iteration(mdp: ExplicitMDP, gamma: float, tol: float = 1e-9,
                               max_iter: int = 1_000_000) -> DiscountedSolution:
    """Value iteration to ``tol`` (sup norm of the error), then exact policy evaluation.

    Stops once ``|V_k+1 - V_k| <= tol (1 - gamma) / gamma``, which bounds
    ``|V_k+1 - V*|`` by ``tol``; the greedy policy's value is then computed
    exactly by a linear solve, and its Bellman residual is reported.
    """
    if not 0 <= gamma < 1:
        raise ValueError(f"the discount must lie in [0, 1), got {gamma}")
    v = np.zeros(mdp.num_states)
    stop = tol * (1 - gamma) / max(gamma, 1e-12)
    it = 0
    for it in range(1, max_iter + 1):
        _, new = _bellman(mdp, v, gamma)
        delta = float(np.max(np.abs(new - v)))
        v = new
        if delta <= stop:
            break
    q, best = _bellman(mdp, v, gamma)
    policy = greedy_policy(mdp, q, best)
    value = evaluate_policy(mdp, policy, gamma, start=v)
    _, check = _bellman(mdp, value, gamma)
    residual = float(np.max(np.abs(check - value)))
    return DiscountedSolution(value=value, policy=policy, q=q, iterations=it, gamma=gamma,
                              residual=residual)


def greedy_policy(mdp: ExplicitMDP, q: np.ndarray, v: np.ndarray, slack: float = 1e-9) -> np.ndarray:
    """Per state the first choice (lowest action) within ``slack`` of the best."""
    good = q >= v[mdp.choice_state] - slack
    idx = np.flatnonzero(good)
    states, first = np.unique(mdp.choice_state[idx], return_index=True)
    policy = np.empty(mdp.num_states, dtype=np.int64)
    policy[states] = idx[first]
    assert len(states) == mdp.num_states
    return policy


def evaluate_policy(mdp: ExplicitMDP, policy: np.ndarray, gamma: float,
                    start: np.ndarray | None = None, tol: float = 1e-14) -> np.ndarray:
    """The discounted value of a deterministic policy, to ``tol`` (sup norm).

    Iterative and sparse (``V <- r + gamma P V`` on the policy's transitions):
    a dense solve would cost O(n^3) and, on a busy machine, BLAS threads.
    """
    chosen = np.zeros(mdp.num_choices, dtype=bool)
    chosen[policy] = True
    sel = chosen[mdp.trans_choice]
    rows = mdp.choice_state[mdp.trans_choice[sel]]
    cols, prob = mdp.succ[sel], mdp.prob[sel]
    n = mdp.num_states
    r = np.bincount(rows, weights=prob * mdp.reward[sel], minlength=n)
    v = np.zeros(n) if start is None else start.copy()
    stop = tol * (1 - gamma) / max(gamma, 1e-12)
    for _ in range(1_000_000):
        new = r + gamma * np.bincount(rows, weights=prob * v[cols], minlength=n)
        delta = float(np.max(np.abs(new - v)))
        v = new
        if delta <= stop:
            break
    return v
