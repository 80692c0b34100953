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

from ethiplan.verify.mdp import ExplicitMDP


@dataclass(frozen=True)
class EndComponent:
    """A maximal end component: its states and, per state, its choices."""

    states: frozenset[int]
    choices: dict[int, tuple[int, ...]]


def _any_per_choice(mdp: ExplicitMDP, bad_trans: np.ndarray) -> np.ndarray:
    """Per choice: whether any of its transitions is flagged."""
    return np.bincount(mdp.trans_choice, weights=bad_trans, minlength=mdp.num_choices) > 0


def end_component_arrays(mdp: ExplicitMDP, states=None) -> tuple[np.ndarray, np.ndarray]:
    """The MECs as arrays: ``(mec, inside)``.

    ``mec[x]`` numbers the MEC of state ``x`` (-1 if in none); ``inside[c]``
    says whether choice ``c`` belongs to its state's MEC (all its successors
    in it). The refinement of BK08 Alg. 47 on the whole graph at once: drop
    choices that leave the candidate set and states left without a choice,
    split into SCCs, drop choices that leave their SCC, and repeat until no
    choice is dropped.
    """
    from ethiplan.graphs import csr, scc_labels  # noqa: PLC0415

    N = mdp.num_states
    alive = np.ones(N, dtype=bool)
    if states is not None:
        alive[:] = False
        alive[np.asarray(list(states), dtype=np.int64)] = True
    src = mdp.choice_state[mdp.trans_choice]
    ok = alive[mdp.choice_state] & ~_any_per_choice(mdp, ~alive[mdp.succ])
    comp = np.full(N, -1, dtype=np.int64)
    redo = alive.copy()  # the states whose SCCs are to be (re)computed
    while True:
        # states without a choice die, and so do the choices that can enter them
        while True:
            count = np.bincount(mdp.choice_state[ok], minlength=N)
            dead = alive & (count == 0)
            if not dead.any():
                break
            alive &= ~dead
            if (comp[dead] >= 0).any():
                redo |= alive & np.isin(comp, np.unique(comp[dead & (comp >= 0)]))
            ok &= ~_any_per_choice(mdp, dead[mdp.succ])
        redo &= alive
        if not redo.any():
            break
        t_ok = ok[mdp.trans_choice]
        fwd = csr(src[t_ok], mdp.succ[t_ok], N)
        bwd = csr(mdp.succ[t_ok], src[t_ok], N)
        comp[redo] = scc_labels(fwd, bwd, redo)[redo] + int(comp.max()) + 1
        out = comp[mdp.succ] != comp[src]
        leaves = _any_per_choice(mdp, out) & ok
        ok &= ~leaves
        # Dropping a choice whose transitions all leave keeps its SCC strongly
        # connected; one with a transition inside (slip) may not: redo that SCC.
        inner = leaves[mdp.trans_choice] & ~out
        redo = np.zeros(N, dtype=bool)
        if inner.any():
            redo = alive & np.isin(comp, np.unique(comp[src[inner]]))
    mec = np.full(N, -1, dtype=np.int64)
    if alive.any():
        _, mec[alive] = np.unique(comp[alive], return_inverse=True)
    return mec, ok


def maximal_end_components(mdp: ExplicitMDP, states=None) -> list[EndComponent]:
    """The MECs of ``mdp`` (restricted to ``states`` if given)."""
    mec, inside = end_component_arrays(mdp, states)
    out: dict[int, dict[int, list[int]]] = {}
    for x in np.flatnonzero(mec >= 0).tolist():
        out.setdefault(int(mec[x]), {})[x] = [c for c in mdp.choices(x) if inside[c]]
    return [EndComponent(frozenset(ch), {x: tuple(cs) for x, cs in ch.items()}) for ch in out.values()]


def accepting_states(mdp: ExplicitMDP, mecs: list[EndComponent] | None = None) -> np.ndarray:
    """A bool mask of the states of accepting MECs (see the module docstring)."""
    ldgba = mdp.product.ldgba
    full = (1 << ldgba.num_sets) - 1
    if mecs is not None:
        mec = np.full(mdp.num_states, -1, dtype=np.int64)
        inside = np.zeros(mdp.num_choices, dtype=bool)
        for i, m in enumerate(mecs):
            mec[list(m.states)] = i
            for cs in m.choices.values():
                inside[list(cs)] = True
    else:
        mec, inside = end_component_arrays(mdp)
    k = int(mec.max()) + 1 if len(mec) else 0
    if k == 0:
        return np.zeros(mdp.num_states, dtype=bool)
    q = mdp.q_of_states()
    nq = ldgba.num_states
    bad_q = np.array([i in ldgba.trap or i not in ldgba.deterministic for i in range(nq)])
    member = mec >= 0
    bad = np.bincount(mec[member], weights=bad_q[q[member]], minlength=k) > 0
    t_in = inside[mdp.trans_choice]
    owner = mec[mdp.choice_state[mdp.trans_choice[t_in]]]
    marks = mdp.marks[t_in]
    good = ~bad
    for i in range(ldgba.num_sets):
        if full >> i & 1:
            good &= np.bincount(owner, weights=(marks >> i) & 1, minlength=k) > 0
    return member & good[np.maximum(mec, 0)]


def _can_reach(mdp: ExplicitMDP, target: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
    """States that reach ``target`` with positive probability (backward search).

    With ``allowed`` (a choice mask) only those choices count.
    """
    from ethiplan.graphs import csr, reach  # noqa: PLC0415

    src = mdp.choice_state[mdp.trans_choice]
    dst = mdp.succ
    if allowed is not None:
        keep = allowed[mdp.trans_choice]
        src, dst = src[keep], dst[keep]
    return reach(csr(dst, src, mdp.num_states), np.flatnonzero(target)) | target


def prob1_max(mdp: ExplicitMDP, target: np.ndarray) -> np.ndarray:
    """States from which some policy reaches ``target`` almost surely (BK08 Alg. 46)."""
    U = _can_reach(mdp, target)
    while True:
        # choices whose every successor stays in U
        inside = ~_any_per_choice(mdp, ~U[mdp.succ])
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
    """The optimal discounted value and a greedy optimal policy with its exact value.

    With deterministic motion (one successor per choice) by policy iteration
    (:func:`deterministic_policy_iteration`); otherwise by value iteration to
    ``tol`` (sup norm of the error): it stops once ``|V_k+1 - V_k| <= tol (1 -
    gamma) / gamma``, which bounds ``|V_k+1 - V*|`` by ``tol``. Either way the
    policy is the greedy one (lowest action within 1e-9 of the best), its value
    is computed exactly, and its Bellman residual is reported.
    """
    if not 0 <= gamma < 1:
        raise ValueError(f"the discount must lie in [0, 1), got {gamma}")
    if mdp.deterministic:
        return deterministic_policy_iteration(mdp, gamma)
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


def evaluate_deterministic(mdp: ExplicitMDP, policy: np.ndarray, gamma: float) -> np.ndarray:
    """The discounted value of ``policy`` on a deterministic MDP, by pointer doubling.

    The policy's chain is a functional graph ``x -> succ(policy[x])``. After
    ``k`` doublings ``V(x) = acc(x) + gamma**(2**k) V(jump(x))``, where ``acc``
    sums the first ``2**k`` discounted rewards; the remainder is dropped once
    ``gamma**(2**k)`` is below 1e-18 of the value's bound. O(n log(1 / (1 - gamma))).
    """
    jump = mdp.succ[policy].astype(np.int64)
    acc = mdp.reward[policy].astype(np.float64)
    g = gamma
    while g > 1e-18:
        acc = acc + g * acc[jump]
        jump = jump[jump]
        g = g * g
    return acc


_SLICE = 1 << 18
"""Choices per slice of a backup round (bounds the round's temporary arrays)."""


def deterministic_policy_iteration(mdp: ExplicitMDP, gamma: float, eps: float | None = None,
                                   max_rounds: int = 10_000_000) -> DiscountedSolution:
    """Policy iteration for a deterministic MDP, seeded by asynchronous value iteration.

    Values start at a lower bound of V* with ``V <= T V`` (a self-loop
    forever where the first choice is one, else the worst reward forever).
    Bellman backups are then applied only to the choices whose successor
    rose by more than ``eps`` in the previous round, so a change
    spreads as a wave at a cost per round proportional to the wave; values
    only rise and stay lower bounds. The greedy policy of the result is
    evaluated exactly (:func:`evaluate_deterministic`); where a choice still
    improves on it, the wave restarts there. Every policy evaluated is at
    least as good as the last, so this ends with a policy whose exact value
    admits no improving choice: V*. ``iterations`` counts the rounds of backups.
    """
    from ethiplan.graphs import csr, distinct, expand  # noqa: PLC0415

    N = mdp.num_states
    if N == 0:
        e = np.zeros(0)
        return DiscountedSolution(e, np.zeros(0, dtype=np.int64), e, 0, gamma, 0.0)
    r, y, owner = mdp.reward, mdp.succ, mdp.choice_state
    scale = max(1.0, float(np.max(np.abs(r)))) / (1 - gamma)
    eps = 1e-7 * scale if eps is None else eps
    first = mdp.choice_start[:-1]
    index = np.int32 if len(y) < 2**31 - 1 else np.int64
    preds = csr(y, np.arange(len(y), dtype=index), N)  # state -> the choices that enter it

    def backup(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = values[y]
        q *= gamma
        q += r
        return q, np.maximum.reduceat(q, first)

    stamp = np.empty(N, dtype=np.int64)
    # a lower bound with V <= T V: a state whose first choice loops on itself
    # is worth at least that loop forever, any other at least the worst reward forever
    loops = y[first] == np.arange(N)
    v = np.where(loops, r[first] / (1 - gamma), float(np.min(r)) / (1 - gamma))
    ch = np.arange(len(y), dtype=index)
    rounds = evaluations = 0
    policy = None
    while True:
        while len(ch) and rounds < max_rounds:
            rounds += 1
            moved = []
            # in slices, so that a round over every choice needs little memory
            for lo in range(0, len(ch), _SLICE):
                c = ch[lo:lo + _SLICE]
                q = v[y[c]]
                q *= gamma
                q += r[c]
                st = owner[c]
                old = v[st]
                np.maximum.at(v, st, q)
                moved.append(st[v[st] - old > eps])
            moved = distinct(np.concatenate(moved), stamp)
            ch = expand(preds, moved)
        q, best = backup(v)
        candidate = greedy_policy(mdp, q, best, slack=0.0)
        if policy is not None and np.array_equal(candidate, policy):
            # the wave changed no decision: end with the policy's exact value
            v = evaluate_deterministic(mdp, policy, gamma)
            q, best = backup(v)
            break
        policy = candidate
        del q
        v = evaluate_deterministic(mdp, policy, gamma)
        q, best = backup(v)
        improving = best > v + 1e-12 * scale
        evaluations += 1
        if not improving.any() or rounds >= max_rounds or evaluations >= 10_000:
            break
        # restart the wave where a choice beats the policy; values stay lower bounds
        better = np.flatnonzero(improving)
        v[better] = best[better]
        ch = expand(preds, better)
    final = greedy_policy(mdp, q, best)
    value = v if np.array_equal(final, policy) else evaluate_deterministic(mdp, final, gamma)
    residual = float(np.max(np.abs(backup(value)[1] - value)))
    return DiscountedSolution(value=value, policy=final, q=q, iterations=rounds, gamma=gamma,
                              residual=residual)


def greedy_policy(mdp: ExplicitMDP, q: np.ndarray, v: np.ndarray, slack: float = 1e-9) -> np.ndarray:
    """Per state the first choice (lowest action) within ``slack`` of the best."""
    idx = np.flatnonzero(q >= v[mdp.choice_state] - slack)
    # choices are sorted by state: the first good one of each state starts a run
    owner = mdp.choice_state[idx]
    head = np.ones(len(idx), dtype=bool)
    head[1:] = owner[1:] != owner[:-1]
    assert int(head.sum()) == mdp.num_states
    policy = np.empty(mdp.num_states, dtype=np.int64)
    policy[owner[head]] = idx[head]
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
