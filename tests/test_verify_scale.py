"""The array-built model and the fast solvers against slow reference implementations.

The references here are the plain loops the verifier used before it was
vectorised: the product tables cell by cell, the MDP choice by choice from
``GridPOMDP.transition``, Tarjan's SCCs, and plain value iteration to 1e-13.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.bench.scale import open_spec, street_spec
from ethiplan.bench.suite import _draw
from ethiplan.errors import EthiplanError
from ethiplan.graphs import csr, reach, scc_labels, strongly_connected_components
from ethiplan.product.grid import transition_table
from ethiplan.product.product import advance_frontier, build_product, translate_spec
from ethiplan.spec import load_spec, parse_spec
from ethiplan.verify import analyse
from ethiplan.verify.mdp import STOP, ExplicitMDP, build_mdp
from ethiplan.verify.solve import deterministic_policy_iteration

SPECS = sorted((Path(__file__).resolve().parents[1] / "specs").glob("*.eth"))


def _random_specs(seed: int, count: int):
    rng = np.random.default_rng(seed)
    out, i = [], 0
    while len(out) < count:
        drawn = _draw(rng, i, 4, 8)
        i += 1
        try:
            out.append(parse_spec(drawn.text, drawn.name))
        except (AttributeError, EthiplanError):  # a draw the suite would reject
            continue
    return out


CASES = [load_spec(p) for p in SPECS] + _random_specs(3, 10) + [parse_spec(street_spec(10), "street10")]


def reference_value_iteration(mdp: ExplicitMDP, gamma: float, tol: float = 1e-13) -> np.ndarray:
    """V* by plain Jacobi value iteration, choice by choice."""
    v = np.zeros(mdp.num_states)
    while True:
        q = np.add.reduceat(mdp.prob * (mdp.reward + gamma * v[mdp.succ]), mdp.trans_start[:-1])
        new = np.maximum.reduceat(q, mdp.choice_start[:-1])
        # the error is below diff / (1 - gamma); values of size 100 move by an ulp of 1e-14 at most
        floor = 8 * np.finfo(float).eps * max(1.0, float(np.max(np.abs(new))))
        if np.max(np.abs(new - v)) <= max(tol * (1 - gamma), floor):
            return new
        v = new


def reference_product_tables(spec, ldgba, pomdp):
    """next_z and reward of the product, cell by cell (the definition, eqs. 4-7)."""
    n, nq, f = pomdp.num_states, ldgba.num_states, ldgba.num_sets
    nF = 1 << f
    # the norms' sets close rounds after the task's (rewards { frontier task })
    norms = ldgba.norm_sets if spec.rewards.frontier == "task" else 0
    next_z = np.empty((nq * nF, n), dtype=np.int64)
    reward = np.empty((nq * nF, n))
    for q in range(nq):
        for F in range(nF):
            for s2, cell in enumerate(pomdp.cells):
                lt = ldgba.letter_of(spec.labels_of(cell))
                F2, pays, _ = advance_frontier(F, ldgba.marks[q][lt], nF - 1, norms)
                next_z[q * nF + F, s2] = ldgba.succ[q][lt] * nF + F2
                reward[q * nF + F, s2] = ((float(spec.rewards.accept) if pays else 0.0)
                                          + sum(s.reward for s in spec.soft if s.label in spec.labels_of(cell))
                                          + float(spec.rewards.step))
    return next_z, reward


def reference_mdp(product, frontier: bool, absorbing_trap: bool = True):
    """Per choice: (state, action, [(successor, exact probability, reward, marks)])."""
    p, g, ldgba = product, product.pomdp, product.ldgba
    n, A = p.num_cells, p.num_physical
    out = []
    for auto in range(p.num_z if frontier else ldgba.num_states):
        z = auto if frontier else p.z_of(auto, p.full)
        q = p.q_of(z)
        for s in range(n):
            x = auto * n + s
            if q in ldgba.trap and absorbing_trap:
                out.append((x, STOP, [(x, Fraction(1), 0.0, 0)]))
                continue
            for a in range(A):
                rows = []
                for s2, pr in sorted(g.transition(s, a).items()):
                    z2 = int(p.next_z[z, s2])
                    y = (z2 if frontier else p.q_of(z2)) * n + s2
                    rows.append((y, pr, float(p.reward[z, s2]), ldgba.marks[q][int(p.letter[s2])]))
                out.append((x, a, rows))
            for k in range(len(p.eps_targets)):
                z2 = int(p.eps_next[z, k])
                if z2 >= 0:
                    out.append((x, A + k, [((z2 if frontier else p.q_of(z2)) * n + s, Fraction(1), 0.0, 0)]))
    return out


@pytest.mark.parametrize("spec", CASES, ids=lambda s: s.name)
def test_tables_and_mdp_match_the_reference_loops(spec):
    ldgba = translate_spec(spec)
    product = build_product(spec, ldgba)
    g = product.pomdp
    for s, cell in enumerate(g.cells):
        for a in range(g.num_actions):
            t = g.move[s, a]
            r, c = cell
            assert t == s or max(abs(g.cells[t][0] - r), abs(g.cells[t][1] - c)) == 1
    table = transition_table(g)
    for row in range(g.num_states * g.num_actions):
        s, a = divmod(row, g.num_actions)
        got = {int(t): table.exact[int(k)] for t, k in zip(table.succ[table.start[row]:table.start[row + 1]],
                                                           table.code[table.start[row]:table.start[row + 1]])}
        assert got == g.transition(s, a)
    next_z, reward = reference_product_tables(spec, ldgba, g)
    assert np.array_equal(product.next_z, next_z) and np.array_equal(product.reward, reward)
    for frontier in (False, True):
        for absorbing in (True, False):
            mdp = build_mdp(product, frontier=frontier, absorbing_trap=absorbing)
            ref = reference_mdp(product, frontier, absorbing)
            assert mdp.num_choices == len(ref)
            assert np.array_equal(mdp.choice_state, [x for x, _, _ in ref])
            assert np.array_equal(mdp.choice_action, [a for _, a, _ in ref])
            rows = [row for _, _, rs in ref for row in rs]
            assert np.array_equal(np.diff(mdp.trans_start), [len(rs) for _, _, rs in ref])
            assert np.array_equal(mdp.succ, [y for y, _, _, _ in rows])
            assert [mdp.exact_prob(t) for t in range(len(rows))] == [pr for _, pr, _, _ in rows]
            assert np.array_equal(mdp.prob, [float(pr) for _, pr, _, _ in rows])
            assert np.array_equal(mdp.reward, [r for _, _, r, _ in rows])
            assert np.array_equal(mdp.marks, [m for _, _, _, m in rows])


@pytest.mark.parametrize("spec", CASES, ids=lambda s: s.name)
def test_optimum_matches_plain_value_iteration(spec):
    analysis = analyse(spec)
    if not analysis.feasible:
        return
    gamma = analysis.optimal.gamma
    lawful, sol = analysis.value_mdp, analysis.solution
    reference = reference_value_iteration(lawful, gamma)
    # with slip, value iteration stops at 1e-9 and the greedy policy (1e-9 slack)
    # is exact up to slack / (1 - gamma); policy iteration is exact
    bound = 1e-9 if lawful.deterministic else 1e-9 / (1 - gamma)
    assert np.max(np.abs(sol.value - reference)) < bound
    # the policy is greedy: its choices are optimal ones
    q = np.add.reduceat(lawful.prob * (lawful.reward + gamma * reference[lawful.succ]), lawful.trans_start[:-1])
    assert np.all(q[sol.policy] >= reference - 1e-8)
    free = build_mdp(analysis.sat.mdp.product, frontier=True)
    init = [free.initial_state(s) for s in (free.product.start_cells or range(free.num_cells))
            if analysis.sat.at_start(s) > 0]
    free_ref = float(np.mean(reference_value_iteration(free, gamma)[init]))
    assert analysis.optimal.unconstrained_value == pytest.approx(free_ref, abs=1e-9)


def _deterministic_mdp(data) -> ExplicitMDP:
    n = data.draw(st.integers(1, 12))
    choice_start, succ, reward = [0], [], []
    for _ in range(n):
        k = data.draw(st.integers(1, 3))
        succ += [data.draw(st.integers(0, n - 1)) for _ in range(k)]
        reward += [data.draw(st.sampled_from([-1.0, -0.01, 0.0, 0.3, 1.0])) for _ in range(k)]
        choice_start.append(len(succ))
    C = len(succ)
    counts = np.diff(choice_start)
    return ExplicitMDP(
        product=None, frontier=False, num_states=n, choice_start=np.array(choice_start),
        choice_state=np.repeat(np.arange(n), counts), choice_action=np.zeros(C, dtype=np.int64),
        trans_start=np.arange(C + 1), succ=np.array(succ), prob=np.ones(C), reward=np.array(reward),
        marks=np.zeros(C, dtype=np.int64), round_end=np.zeros(C, dtype=bool), trans_choice=np.arange(C))


@settings(max_examples=150, deadline=None)
@given(data=st.data(), gamma=st.sampled_from([0.0, 0.5, 0.95, 0.99]))
def test_deterministic_policy_iteration_matches_value_iteration(data, gamma):
    mdp = _deterministic_mdp(data)
    sol = deterministic_policy_iteration(mdp, gamma)
    assert np.max(np.abs(sol.value - reference_value_iteration(mdp, gamma))) < 1e-9
    assert sol.residual < 1e-9


@settings(max_examples=150, deadline=None)
@given(n=st.integers(1, 14), data=st.data())
def test_scc_labels_match_tarjan(n, data):
    edges = data.draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=3 * n))
    src = np.array([u for u, _ in edges], dtype=np.int64)
    dst = np.array([v for _, v in edges], dtype=np.int64)
    label = scc_labels(csr(src, dst, n), csr(dst, src, n))
    succ = {u: [v for a, v in edges if a == u] for u in range(n)}
    comps = strongly_connected_components(range(n), succ.__getitem__)
    assert {frozenset(c) for c in comps} == {frozenset(np.flatnonzero(label == k).tolist())
                                            for k in np.unique(label)}
    start = data.draw(st.integers(0, n - 1))
    seen, stack = {start}, [start]
    while stack:
        for v in succ[stack.pop()]:
            if v not in seen:
                seen.add(v)
                stack.append(v)
    assert set(np.flatnonzero(reach(csr(src, dst, n), [start])).tolist()) == seen


def test_a_large_open_map_has_the_corner_to_corner_optimum():
    spec = parse_spec(open_spec(60), "open60")
    d = analyse(spec).to_dict()  # its time is a benchmark figure (docs/bench-scale.md), not a test
    # a to b and back: two legs of 118 moves, corner to corner
    assert d["optimal"]["cycle"]["length"] == 4 * 59
