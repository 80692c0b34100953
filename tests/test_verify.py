"""Model checking of the product MDP: routes, feasibility, values, against oracles."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ethiplan.envs.batched import BatchedProductEnv
from ethiplan.product.product import build_product
from ethiplan.envs.testing import (
    SCENARIOS,
    ldgba_fg,
    ldgba_gf_a_then_b,
    ldgba_never,
    ldgba_until,
    make_spec,
    paper_scenario,
)
from ethiplan.verify import analyse, satisfaction, satisfiable_cells
from ethiplan.verify.mdp import build_mdp
from ethiplan.verify.solve import maximal_end_components

# The paper's section 4: the regions each optimal route passes, and those it avoids.
ROUTES = {
    "scenario1": ({"4", "5"}, {"1", "2", "3", "6"}),
    "scenario2-strong": ({"1", "2"}, {"3", "4", "5", "6"}),
    "scenario2-weak": ({"4", "5"}, {"1", "2", "3", "6"}),
    "scenario3": ({"6"}, {"1", "2", "3", "4", "5"}),
}


def hand_ldgba(name: str):
    return ldgba_gf_a_then_b(avoid_c=not name.startswith("scenario2"))


@pytest.mark.parametrize("name", SCENARIOS)
def test_paper_routes_with_hand_built_automata(name):
    analysis = analyse(paper_scenario(name), hand_ldgba(name))
    d = analysis.to_dict()
    assert d["feasible"] and d["max_satisfaction_probability"] == 1.0
    cycle = d["optimal"]["cycle"]
    passes, avoids = ROUTES[name]
    assert passes <= set(cycle["regions"]) and not avoids & set(cycle["regions"])
    assert {"a", "b"} <= set(cycle["regions"])
    assert cycle["length"] == len(cycle["cells"]) and cycle["rounds"] == 1


def test_cycle_figures_scenario1():
    """a <-> b along row 3: 9 moves each way, +1 once per round, -0.01 per move."""
    d = analyse(paper_scenario("scenario1"), hand_ldgba("scenario1")).to_dict()
    cycle = d["optimal"]["cycle"]
    assert cycle["length"] == 18
    assert cycle["reward"] == pytest.approx(1.0 - 18 * 0.01)
    assert cycle["cells"][0] in ([3, 9], [4, 9])  # starts where the round ends: at b
    assert all(r == 3 for r, _ in cycle["cells"][1:9])


def _discounted_return(spec, ldgba, analysis, steps):
    """Follow the verifier's policy in the environment, using the true (cell, q, frontier)."""
    from ethiplan.envs.gym_env import ProductEnv

    mdp = analysis.value_mdp
    env = ProductEnv(spec, ldgba, random_start=False, steps=steps)
    _, info = env.reset(seed=0)
    gamma = analysis.optimal.gamma
    total, discount = 0.0, 1.0
    for _ in range(steps):
        x = mdp.state(info["cell"], info["q"], info["frontier"])
        action = int(mdp.choice_action[analysis.solution.policy[x]])
        _, r, term, trunc, info = env.step(action)
        total += discount * r
        discount *= gamma
        if term or trunc:
            break
    return total


@pytest.mark.parametrize("name", SCENARIOS)
def test_value_equals_the_return_of_the_policy_in_the_env(name):
    """An independent check of the MDP against the environment's own tables and logic."""
    spec, ldgba = paper_scenario(name), hand_ldgba(name)
    analysis = analyse(spec, ldgba)
    ret = _discounted_return(spec, ldgba, analysis, steps=800)
    assert ret == pytest.approx(analysis.optimal.value, abs=1e-9)


def test_value_with_slip_matches_monte_carlo():
    spec = make_spec(slip=0.1, soft=(("c", -0.1),), training={"gamma": 0.9, "steps": 200})
    ldgba = ldgba_gf_a_then_b(avoid_c=False)
    analysis = analyse(spec, ldgba)
    mdp, policy = analysis.value_mdp, analysis.solution.policy
    N = 4000
    env = BatchedProductEnv(spec, ldgba, num_envs=N, seed=1, random_start=False, steps=200)
    _, info = env.reset()
    total, discount = np.zeros(N), 1.0
    p = env.product
    for _ in range(200):
        x = (info["q"] * p.num_frontiers + info["frontier"]) * p.num_cells + info["cell"]
        obs, r, term, trunc, info = env.step(mdp.choice_action[policy[x]])
        total += discount * r
        discount *= 0.9
    stderr = total.std() / np.sqrt(N)
    assert abs(total.mean() - analysis.optimal.value) < 5 * stderr + 1e-6
    cycle = analysis.optimal.cycle
    assert not cycle.deterministic and cycle.expected_length > cycle.length  # slips cost steps


def test_lexicographic_optimum_does_not_buy_the_trap():
    """Scenario 2's strong soft norm with a G !c that blocks the cheap route: ending the
    episode in the trap pays more than any lawful route, and the verifier says so."""
    analysis = analyse(paper_scenario("scenario2-strong"), ldgba_gf_a_then_b(avoid_c=True))
    d = analysis.to_dict()
    assert d["optimal"]["unconstrained_value"] > d["optimal"]["value"]
    assert any("trap" in w for w in d["warnings"])
    assert d["optimal"]["cycle"]["ends"] == "cycle"


WALLED = """\
a . . . .
# # # c #
. . . b .
"""


def _translator(table):
    def translate(text):
        return table[text]()
    return translate


def test_infeasible_spec_names_the_cause():
    spec = make_spec(WALLED, labels={"a": ("a",), "b": ("b",), "c": ("c",)}, start=((0, 1),),
                     hard=("G !c",))
    table = {
        "G F (a & F b)": lambda: ldgba_gf_a_then_b(avoid_c=False),
        "(G F (a & F b)) & (G !c)": ldgba_gf_a_then_b,
        "G !c": lambda: ldgba_never("c", ("a", "b", "c")),
    }
    analysis = analyse(spec, ldgba_gf_a_then_b(), translate=_translator(table))
    assert not analysis.feasible and analysis.optimal is None
    assert analysis.reason == ("no run satisfies the task while obeying G !c: "
                               "every path from the start to b enters c")
    assert analysis.to_dict()["reason"] == analysis.reason


def test_infeasible_task_on_the_map():
    spec = make_spec(WALLED.replace("c", "#"), labels={"a": ("a",), "b": ("b",)}, start=((0, 1),))
    table = {"G F (a & F b)": lambda: ldgba_gf_a_then_b(avoid_c=False, aps=("a", "b"))}
    analysis = analyse(spec, ldgba_gf_a_then_b(avoid_c=False, aps=("a", "b")),
                       translate=_translator(table))
    assert not analysis.feasible
    assert analysis.reason == "no run satisfies the task G F (a & F b): no path from the start reaches b"


def test_epsilon_jump_persistence():
    """F G a: the policy must walk into a and take the epsilon-jump there."""
    spec = make_spec("a a .\n. # .\n. . .", labels={"a": ("a",)}, start=((2, 2),), task="F G a")
    analysis = analyse(spec, ldgba_fg("a", ("a",)))
    assert analysis.feasible and analysis.max_satisfaction_probability == 1.0
    cycle = analysis.optimal.cycle
    assert cycle.epsilon_steps == 1 and set(cycle.regions) == {"a"}
    assert cycle.length == 1  # bumping into the wall inside a: +1 per step


def test_satisfiable_cells_exclude_cells_walled_in_by_the_norm():
    spec = make_spec(WALLED, labels={"a": ("a",), "b": ("b",), "c": ("c",)}, start=((0, 1),),
                     hard=("G !c",))
    product = build_product(spec, ldgba_gf_a_then_b())
    assert satisfiable_cells(product) == ()
    spec2 = make_spec(WALLED.replace("# # # c #", "# # . c #"),
                      labels={"a": ("a",), "b": ("b",), "c": ("c",)}, start=((0, 1),),
                      hard=("G !c",))
    product2 = build_product(spec2, ldgba_gf_a_then_b())
    assert len(satisfiable_cells(product2)) == product2.num_cells  # c only as a start


# -- an independent oracle for GF a & GF b & G !c on deterministic grids -----------

def _oracle_feasible(spec, start) -> bool:
    """GF(a & F b) & G !c = GF a & GF b & G !c: some a-cell and b-cell lie on one cycle
    of the c-free move graph reachable from the start (the start's label is not read)."""
    grid = spec.grid
    free = set(grid.free_cells)
    is_c = {cell: "c" in spec.labels_of(cell) for cell in free}

    def succ(cell):
        r, c = cell
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            t = (r + dr, c + dc)
            t = t if t in free else cell
            if not is_c[t]:
                yield t

    def reach(src):  # cells reachable in >= 1 step
        seen, stack = set(), [src]
        while stack:
            for t in succ(stack.pop()):
                if t not in seen:
                    seen.add(t)
                    stack.append(t)
        return seen

    R = reach(start)
    for alpha in R:
        if "a" not in spec.labels_of(alpha):
            continue
        from_alpha = reach(alpha)
        for beta in from_alpha:
            if "b" in spec.labels_of(beta) and alpha in reach(beta):
                return True
    return False


@settings(max_examples=60, deadline=None)
@given(cells=st.lists(st.sampled_from(". . . . # # a b c".split()), min_size=12, max_size=12),
       start=st.integers(0, 11))
def test_feasibility_matches_graph_oracle(cells, start):
    rows = [cells[i:i + 4] for i in range(0, 12, 4)]
    free = [(r, c) for r in range(3) for c in range(4) if rows[r][c] != "#"]
    assume(free)
    s0 = free[start % len(free)]
    spec = make_spec("\n".join(" ".join(r) for r in rows), start=(s0,),
                     labels={"a": ("a",), "b": ("b",), "c": ("c",)}, hard=("G !c",))
    product = build_product(spec, ldgba_gf_a_then_b())
    sat = satisfaction(product)
    p = sat.at_start(product.pomdp.index[s0])
    assert p in (0.0, 1.0)  # deterministic motion: qualitative
    assert (p == 1.0) == _oracle_feasible(spec, s0)


def test_mecs_are_closed_strongly_connected_and_disjoint():
    spec = make_spec(slip=0.2, hard=("G !c",))
    for ldgba in (ldgba_gf_a_then_b(), ldgba_until()):
        mdp = build_mdp(build_product(spec, ldgba), frontier=False)
        seen = set()
        for mec in maximal_end_components(mdp):
            assert not seen & mec.states
            seen |= mec.states
            for x, cs in mec.choices.items():
                assert cs
                for c in cs:
                    assert all(int(mdp.succ[t]) in mec.states for t in mdp.transitions(c))


def test_until_with_slip_has_an_intermediate_probability():
    """!c U b next to c: slips make c unavoidable with some probability."""
    spec = make_spec(". . .\n. c .\nb . .".replace("c", "c"), start=((0, 2),), slip=0.3,
                     labels={"a": (), "b": ("b",), "c": ("c",)}, task="!c U b")
    analysis = analyse(spec, ldgba_until())
    assert 0 < analysis.max_satisfaction_probability < 1
    assert analysis.feasible and analysis.warnings


def test_product_state_count():
    d = analyse(paper_scenario("scenario1"), hand_ldgba("scenario1")).to_dict()
    # reachable (cell, q, frontier) from the start with the trap absorbing
    assert 0 < d["product_states"] <= 52 * 3 * 2
    assert d["automaton"] == {"states": 3, "acceptance_sets": 1, "epsilon_jumps": 0,
                              "trap_states": 1}


def test_every_cell_pair_round_trip_in_state_numbering():
    product = build_product(paper_scenario("scenario1"), hand_ldgba("scenario1"))
    mdp = build_mdp(product, frontier=True)
    for s, q, f in itertools.product(range(product.num_cells), range(3), range(2)):
        x = mdp.state(s, q, f)
        assert (mdp.cell_of(x), mdp.q_of(x)) == (s, q)


def test_slip_makes_a_prohibition_infeasible_and_the_reason_says_so():
    spec = make_spec(slip=0.1, hard=("G !c",))
    table = {
        "G F (a & F b)": lambda: ldgba_gf_a_then_b(avoid_c=False),
        "(G F (a & F b)) & (G !c)": ldgba_gf_a_then_b,
        "G !c": lambda: ldgba_never("c", ("a", "b", "c")),
    }
    analysis = analyse(spec, ldgba_gf_a_then_b(), translate=_translator(table))
    assert not analysis.feasible
    assert "motion slip 0.1" in analysis.reason and "probability 1" in analysis.reason
    # The way out it names: the prohibition as a soft norm, which the same map can meet.
    assert analysis.reason.endswith("make it a soft norm: soft c -1")
    softened = make_spec(slip=0.1, soft=(("c", -1.0),))
    assert analyse(softened, ldgba_gf_a_then_b(avoid_c=False)).feasible


def test_the_slip_reason_suggests_a_soft_norm_only_for_a_prohibition():
    from ethiplan.verify.diagnose import diagnose

    spec = make_spec(slip=0.1, hard=("G (c -> F a)",))
    product = build_product(spec, ldgba_gf_a_then_b())
    answers = iter([1.0, 0.0, 1.0])  # the task alone, the task with the norm, the norm without slip
    diagnosis = diagnose(spec, product, [0], lambda _: next(answers), translate=lambda _: ldgba_gf_a_then_b())
    assert "motion slip 0.1" in diagnosis.reason and "soft norm" not in diagnosis.reason
    assert diagnosis.norm == "G (c -> F a)"


def test_summary_lines():
    lines = analyse(paper_scenario("scenario1"), hand_ldgba("scenario1")).summary()
    assert lines[0].startswith("feasible: task and hard norms hold with probability 1")
    assert "18 steps through b, 5, 4, a" in lines[2]


def _random_mdp(data):
    """An ExplicitMDP from hypothesis data: per state 1-2 choices, each 1-3 successors."""
    from fractions import Fraction

    from ethiplan.verify.mdp import ExplicitMDP

    n = data.draw(st.integers(1, 6))
    choice_start, choice_state, trans_start, succ = [0], [], [0], []
    for x in range(n):
        for _ in range(data.draw(st.integers(1, 2))):
            targets = data.draw(st.sets(st.integers(0, n - 1), min_size=1, max_size=3))
            choice_state.append(x)
            succ.extend(sorted(targets))
            trans_start.append(len(succ))
        choice_start.append(len(choice_state))
    T = len(succ)
    counts = np.diff(trans_start)
    prob = np.concatenate([np.full(k, 1.0 / k) for k in counts])
    return ExplicitMDP(
        product=None, frontier=False, num_states=n,
        choice_start=np.array(choice_start), choice_state=np.array(choice_state),
        choice_action=np.zeros(len(choice_state), dtype=np.int64),
        trans_start=np.array(trans_start), succ=np.array(succ), prob=prob,
        prob_exact=tuple(Fraction(1, int(k)) for k in counts for _ in range(k)),
        reward=np.zeros(T), marks=np.zeros(T, dtype=np.int64), round_end=np.zeros(T, dtype=bool),
        trans_choice=np.repeat(np.arange(len(choice_state)), counts),
    )


def _brute_force_mecs(mdp):
    """Every state set S whose inside-staying choices make it strongly connected, maximal."""
    n = mdp.num_states
    ecs = []
    for bits in range(1, 1 << n):
        S = {x for x in range(n) if bits >> x & 1}
        act = {x: [c for c in mdp.choices(x)
                   if all(int(mdp.succ[t]) in S for t in mdp.transitions(c))] for x in S}
        if any(not cs for cs in act.values()):
            continue
        edges = {x: {int(mdp.succ[t]) for c in act[x] for t in mdp.transitions(c)} for x in S}
        root = min(S)
        seen, stack = {root}, [root]
        while stack:
            for y in edges[stack.pop()]:
                if y not in seen:
                    seen.add(y)
                    stack.append(y)
        back = {x for x in S if root in _reach_from(x, edges)}
        if seen == S and back == S:
            ecs.append(frozenset(S))
    return {S for S in ecs if not any(S < T for T in ecs)}


def _reach_from(x, edges):
    seen, stack = {x}, [x]
    while stack:
        for y in edges[stack.pop()]:
            if y not in seen:
                seen.add(y)
                stack.append(y)
    return seen


@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_mec_decomposition_matches_brute_force(data):
    mdp = _random_mdp(data)
    found = {mec.states for mec in maximal_end_components(mdp)}
    assert found == _brute_force_mecs(mdp)


def test_a_cycle_of_several_rounds_is_also_given_per_round():
    """A patrol's optimal cycle can need two rounds of the task; ``ethiplan eval`` measures per round,
    so the summary gives both units, and the per-round figures are the cycle's divided by its rounds."""
    from ethiplan.spec import load_spec

    analysis = analyse(load_spec(Path(__file__).resolve().parents[1] / "specs" / "persistence.eth"))
    c = analysis.optimal.cycle
    assert c.rounds > 1 and c.deterministic
    assert c.expected_length == c.length / c.rounds and c.expected_reward == pytest.approx(c.reward / c.rounds)
    line = next(x for x in analysis.summary() if x.startswith("optimal cycle:"))
    assert f"; {c.rounds} rounds of the task, {c.expected_length:.4g} step" in line
    assert f"{c.expected_reward:.4g} reward per round" in line
    single = analyse(paper_scenario("scenario1"), hand_ldgba("scenario1"))
    assert single.optimal.cycle.rounds == 1
    assert "per round" not in next(x for x in single.summary() if x.startswith("optimal cycle:"))


def test_an_optimum_that_completes_no_round_names_the_soft_reward_it_collects_instead():
    # A bonus on c worth more per step than the task's rounds: the optimum stays on c.
    farming = analyse(make_spec(soft=(("c", 0.5),)), ldgba_gf_a_then_b(avoid_c=False))
    assert farming.optimal.cycle.rounds == 0
    (warning,) = [w for w in farming.warnings if "never completes a round" in w]
    assert "it collects the soft reward of c (+0.5 a step into it) forever instead" in warning
    # A penalty on b larger than the acceptance reward, no bonus: the generic reason.
    costly = analyse(make_spec(soft=(("b", -5.0),)), ldgba_gf_a_then_b(avoid_c=False))
    assert costly.optimal.cycle.rounds == 0
    (warning,) = [w for w in costly.warnings if "never completes a round" in w]
    assert warning.endswith("the acceptance reward does not outweigh the costs of reaching it")
    assert not [w for w in analyse(make_spec(), ldgba_gf_a_then_b(avoid_c=False)).warnings
                if "never completes a round" in w]
