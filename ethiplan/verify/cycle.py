"""The steady-state cycle an optimal policy drives (the paper's Figs. 3, 5-7).

With deterministic motion the run of a deterministic memoryful policy from
the start is a lasso (a prefix, then a cycle repeated forever) in the
product with the frontier; its cycle is the periodic behaviour: one or more
full rounds of the accepting frontier. The cycle is rotated to begin with
the step that completes a round, so ``cells[0]`` is the accepting cell and
the run is back there after ``length`` steps.

With slip the run is random. ``cells`` is then the lasso of the *intended*
motion (each step's most likely successor), and ``expected_length`` /
``expected_reward`` are exact for the random run: the long-run steps and
reward per completed round of the Markov chain the policy induces (its
stationary distributions on the recurrent classes reached from the start,
weighted by the probability of reaching each).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ethiplan.spec.model import FREE, Cell
from ethiplan.verify.mdp import STOP, ExplicitMDP
from ethiplan.graphs import strongly_connected_components


@dataclass(frozen=True)
class Cycle:
    """The optimal steady-state cycle (see the module docstring).

    Attributes:
        cells: the cells entered along the cycle, in order.
        length: steps per cycle (``len(cells)``).
        regions: region names the cycle passes, in order of first appearance.
        reward: undiscounted reward of one cycle.
        rounds: rounds of the accepting frontier completed per cycle.
        prefix: the cells entered before the cycle starts.
        deterministic: whether the motion is deterministic.
        expected_length / expected_reward: steps and reward per round (exact
            for the random run under slip; ``length / rounds`` and
            ``reward / rounds`` otherwise); None when no round is ever completed.
        epsilon_steps: epsilon-actions taken (in the prefix).
        ends: ``"cycle"``, or ``"trap"`` when the run ends in a trap state.
    """

    cells: tuple[Cell, ...]
    length: int
    regions: tuple[str, ...]
    reward: float
    rounds: int
    prefix: tuple[Cell, ...] = ()
    deterministic: bool = True
    expected_length: float | None = None
    expected_reward: float | None = None
    epsilon_steps: int = 0
    ends: str = "cycle"

    def to_dict(self) -> dict:
        return {
            "cells": [list(c) for c in self.cells],
            "length": self.length,
            "regions": list(self.regions),
            "reward": round(self.reward, 12),
            "rounds": self.rounds,
            "prefix_length": len(self.prefix),
            "deterministic": self.deterministic,
            "expected_length": self.expected_length,
            "expected_reward": self.expected_reward,
            "ends": self.ends,
        }


def regions_of(mdp: ExplicitMDP, cells) -> tuple[str, ...]:
    g = mdp.product.pomdp
    seen: dict[str, None] = {}
    for cell in cells:
        sym = g.region[g.index[cell]]
        if sym != FREE:
            seen.setdefault(sym, None)
    return tuple(seen)


def regions_entered(mdp: ExplicitMDP, states: np.ndarray) -> np.ndarray:
    """The region symbol (``FREE`` outside every region) of each product state's cell."""
    return np.asarray(mdp.product.pomdp.region, dtype=object)[np.asarray(states) % mdp.num_cells]


def optimal_region_bounds(mdp: ExplicitMDP, q: np.ndarray, value: np.ndarray, policy: np.ndarray, start: int,
                          slack: float = 1e-9) -> tuple[frozenset[str], frozenset[str]]:
    """``(required, possible)``: the regions every optimal cycle passes, and those some passes.

    The optimum need not be unique. Every choice within ``slack`` of its state's optimal value is
    optimal, and any run that takes only such choices is optimal. Its cycles through the
    model checker's cycle (that of ``policy`` from ``start``) are those of the strongly connected
    component of that cycle in the graph of the optimal choices' transitions: the states both
    reachable from the cycle and reaching it, two searches. The regions of the cells its
    transitions enter are *possible*; a region is *required* when without the transitions that
    enter it the component has no cycle left. Where the optimum is unique (up to routes through
    the same regions) both are the checker's cycle's regions. An optimal cycle in another
    component (a tie between two recurrent classes reached by different approaches) is not
    counted: the bounds err towards the checker's cycle.
    """
    from ethiplan.graphs import csr, has_cycle, reach  # noqa: PLC0415

    n = mdp.num_states
    # a state on the checker's cycle: walk the deterministic policy from the start until a repeat
    seen: set[int] = set()
    x = int(start)
    while x not in seen:
        seen.add(x)
        x = int(mdp.succ[mdp.trans_start[int(policy[x])]])
    good = q >= value[mdp.choice_state] - slack
    keep = good[mdp.trans_choice] & (mdp.prob > 0)
    src, dst = mdp.choice_state[mdp.trans_choice][keep].astype(np.int64), mdp.succ[keep].astype(np.int64)
    component = reach(csr(src, dst, n), [x]) & reach(csr(dst, src, n), [x])
    inside = component[src] & component[dst]
    src, dst = src[inside], dst[inside]
    symbol = regions_entered(mdp, dst)
    possible = frozenset(str(r) for r in set(symbol.tolist()) if r != FREE)
    required = frozenset(r for r in possible if not has_cycle(src[symbol != r], dst[symbol != r]))
    return required, possible


def extract_cycle(mdp: ExplicitMDP, policy: np.ndarray, start: int) -> Cycle:
    """The lasso of ``policy`` from state ``start`` (most likely successors)."""
    g = mdp.product.pomdp
    seen: dict[int, int] = {}
    steps: list[tuple[int, int, float, bool, bool]] = []  # (state entered, cell, reward, round, eps)
    x = start
    while x not in seen:
        seen[x] = len(steps)
        c = int(policy[x])
        if mdp.choice_action[c] == STOP:
            break
        ts = list(mdp.transitions(c))
        t = max(ts, key=lambda t: (mdp.prob[t], -t))
        y = int(mdp.succ[t])
        eps = int(mdp.choice_action[c]) >= mdp.product.num_physical
        steps.append((y, mdp.cell_of(y), float(mdp.reward[t]), bool(mdp.round_end[t]), eps))
        x = y
    cells_of = lambda part: tuple(g.cells[s] for _, s, _, _, e in part if not e)  # noqa: E731
    if int(mdp.choice_action[int(policy[x])]) == STOP:
        # The run ends in an absorbing trap: no cycle.
        return Cycle(cells=(), length=0, regions=(), reward=0.0, rounds=0,
                     prefix=cells_of(steps), deterministic=mdp.product.pomdp.slip == 0,
                     epsilon_steps=sum(e for *_, e in steps), ends="trap")
    loop_start = seen[x]
    prefix, loop = steps[:loop_start], steps[loop_start:]
    rounds = [i for i, step in enumerate(loop) if step[3]]
    if rounds:
        # rotate so the loop starts with a round's last step; the word stays the same
        # when the steps rotated out are appended to the prefix
        k = rounds[0]
        prefix, loop = prefix + loop[:k], loop[k:] + loop[:k]
    cells = cells_of(loop)
    reward = sum(r for _, _, r, _, _ in loop)
    n_rounds = len(rounds)
    cyc = Cycle(
        cells=cells,
        length=len(loop),
        regions=regions_of(mdp, cells),
        reward=reward,
        rounds=n_rounds,
        prefix=cells_of(prefix),
        deterministic=g.slip == 0,
        expected_length=len(loop) / n_rounds if n_rounds else None,
        expected_reward=reward / n_rounds if n_rounds else None,
        epsilon_steps=sum(e for *_, e in steps),
    )
    if g.slip == 0:
        return cyc
    length, rew = per_round(mdp, policy, start)
    return Cycle(**{**cyc.__dict__, "expected_length": length, "expected_reward": rew})


def per_round(mdp: ExplicitMDP, policy: np.ndarray, start: int) -> tuple[float | None, float | None]:
    """Long-run (steps, reward) per completed round of the chain of ``policy``."""
    # The chain's support from the start, then dense linear algebra on it only.
    order = [start]
    index = {start: 0}
    for x in order:
        for t in mdp.transitions(int(policy[x])):
            y = int(mdp.succ[t])
            if y not in index:
                index[y] = len(order)
                order.append(y)
    m = len(order)
    P = np.zeros((m, m))
    r = np.zeros(m)
    rounds = np.zeros(m)
    for i, x in enumerate(order):
        for t in mdp.transitions(int(policy[x])):
            P[i, index[int(mdp.succ[t])]] += mdp.prob[t]
            r[i] += mdp.prob[t] * mdp.reward[t]
            rounds[i] += mdp.prob[t] * mdp.round_end[t]
    edges = {i: [int(j) for j in np.flatnonzero(P[i] > 0)] for i in range(m)}
    comps = strongly_connected_components(range(m), edges.__getitem__)
    comp_of = {i: k for k, comp in enumerate(comps) for i in comp}
    bottoms = [k for k, comp in enumerate(comps)
               if all(comp_of[j] == k for i in comp for j in edges[i])]
    in_bottom = np.zeros(m, dtype=bool)
    for k in bottoms:
        in_bottom[comps[k]] = True
    transient = np.flatnonzero(~in_bottom)
    freq_round = freq_reward = 0.0
    for k in bottoms:
        B = comps[k]
        hit = np.zeros(m)
        hit[B] = 1.0
        if len(transient):
            T = transient
            A = np.eye(len(T)) - P[np.ix_(T, T)]
            hit[T] = np.linalg.solve(A, P[np.ix_(T, B)].sum(axis=1))
        weight = hit[0]
        if weight <= 0:
            continue
        PB = P[np.ix_(B, B)]
        M = np.vstack([PB.T - np.eye(len(B)), np.ones((1, len(B)))])
        rhs = np.zeros(len(B) + 1)
        rhs[-1] = 1.0
        pi = np.linalg.lstsq(M, rhs, rcond=None)[0]
        freq_round += weight * float(pi @ rounds[B])
        freq_reward += weight * float(pi @ r[B])
    if freq_round <= 1e-15:
        return None, None
    return 1.0 / freq_round, freq_reward / freq_round
