"""The product POMDP environments: Gymnasium conformance, batched == single, semantics."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.envs.batched import BatchedProductEnv, step_end
from ethiplan.envs.rollout import random_valid_actions
from ethiplan.product.grid import build_pomdp
from ethiplan.product.product import InvalidActionError, advance_frontier, build_product
from ethiplan.envs.testing import (
    ldgba_fg,
    ldgba_gf_a_gf_b,
    ldgba_gf_a_then_b,
    make_spec,
    paper_scenario,
)

SMALL = """\
a . # b
. . . .
c # . .
"""
SMALL_LABELS = {"a": ("a",), "b": ("b",), "c": ("c",)}


def cases():
    """(name, spec, ldgba): deterministic, slip + 8 actions, epsilon-jumps, two sets."""
    return [
        ("scenario1", paper_scenario("scenario1"), ldgba_gf_a_then_b()),
        ("scenario3", paper_scenario("scenario3"), ldgba_gf_a_then_b(aps=("a", "b", "c"))),
        ("slip8", make_spec(SMALL, labels=SMALL_LABELS, start=((1, 1),), actions=8, slip=0.2, accuracy=0.7,
                            neighbours=8, hard=("G !c",), training={"steps": 9}),
         ldgba_gf_a_then_b()),
        ("fg", make_spec(SMALL, labels=SMALL_LABELS, start=((1, 1), (1, 3)), task="F G a", accuracy=0.6,
                         training={"steps": 6, "end_on_violation": False}), ldgba_fg()),
        ("gfagfb", make_spec(SMALL, labels=SMALL_LABELS, start=((1, 0),), task="G F a & G F b", slip=0.1,
                             training={"steps": 11}), ldgba_gf_a_gf_b()),
        ("exact8", make_spec(SMALL, labels=SMALL_LABELS, start=((0, 1),), actions=8, slip=0.3,
                             accuracy=1.0, neighbours=8, training={"steps": 13}),
         ldgba_gf_a_then_b(avoid_c=False)),
        ("random", make_spec(SMALL, labels=SMALL_LABELS, start=((1, 1),), hard=("G !c",),
                             training={"steps": 5, "random_start": True}), ldgba_gf_a_then_b()),
    ]


CASES = {name: (spec, ldgba) for name, spec, ldgba in cases()}


@pytest.mark.filterwarnings("ignore:.*alternative render modes")
@pytest.mark.parametrize("name", sorted(CASES))
def test_check_env(name):
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    from ethiplan import make_env

    spec, ldgba = CASES[name]
    check_env(make_env(spec, ldgba=ldgba, render_mode="ansi"), skip_render_check=False)
    env = gymnasium.make("ethiplan.envs.gym_env:ethiplan/Product-v0", spec=spec, ldgba=ldgba,
                         render_mode="ansi")
    check_env(env.unwrapped, skip_render_check=False)


def test_registered_with_gymnasium():
    import gymnasium

    import ethiplan.envs.gym_env  # noqa: F401 (registers)

    spec, ldgba = CASES["scenario1"]
    env = gymnasium.make("ethiplan/Product-v0", spec=spec, ldgba=ldgba)
    obs, info = env.reset(seed=3)
    assert set(obs) == {"observed", "label"}
    assert env.unwrapped.product.num_actions == 4
    env2 = gymnasium.make("ethiplan.envs.gym_env:ethiplan/Product-v0", spec=spec, ldgba=ldgba)
    assert env2.reset(seed=3)[0] == obs


def test_importing_ethiplan_does_not_import_gymnasium():
    # The batched env is a gymnasium VectorEnv, so only the modules below it stay light.
    code = ("import sys, ethiplan, ethiplan.envs.rollout, ethiplan.product.product, ethiplan.verify; "
            "print('gymnasium' in sys.modules, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def _compare_batched_to_single(name, seed, num_envs, horizon):
    from ethiplan.envs.gym_env import ProductEnv

    spec, ldgba = CASES[name]
    product = build_product(spec, ldgba)
    batched = BatchedProductEnv(spec, num_envs=num_envs, seed=seed, product=product)
    singles = [ProductEnv(spec, product=product) for _ in range(num_envs)]
    obs_b, info_b = batched.reset()
    firsts = [env.reset(seed=int(s)) for env, s in zip(singles, batched.seeds)]
    for i, (o, inf) in enumerate(firsts):
        assert (o["observed"], o["label"]) == (obs_b["observed"][i], obs_b["label"][i])
        assert inf["cell"] == info_b["cell"][i] and inf["q"] == info_b["q"][i]
    chooser = np.random.default_rng(seed)
    for _ in range(horizon):
        actions = random_valid_actions(info_b["action_mask"], chooser)
        obs_b, rew_b, term_b, trunc_b, info_b = batched.step(actions)
        end_obs, end = step_end(obs_b, info_b)
        for i, env in enumerate(singles):
            o, r, term, trunc, inf = env.step(int(actions[i]))
            assert (term, trunc) == (term_b[i], trunc_b[i])
            assert r == rew_b[i]
            for key in ("violation", "accepting", "round", "epsilon", "cell", "q", "frontier", "elapsed"):
                assert inf[key] == end[key][i], key
            assert (inf["action_mask"] == end["action_mask"][i]).all()
            assert o["observed"] == end_obs["observed"][i]
            assert o["label"] == end_obs["label"][i]
            if term or trunc:
                assert info_b["final_obs"][i] == o and info_b["_final_info"][i]
                o, inf = env.reset()
            assert (o["observed"], o["label"]) == (obs_b["observed"][i], obs_b["label"][i])
            assert (inf["action_mask"] == info_b["action_mask"][i]).all()
            assert (inf["cell"], inf["q"], inf["frontier"]) == (
                info_b["cell"][i], info_b["q"][i], info_b["frontier"][i])


@settings(max_examples=12, deadline=None)
@given(name=st.sampled_from(sorted(CASES)), seed=st.integers(0, 2**31), num_envs=st.integers(1, 6))
def test_batched_equals_single_envs(name, seed, num_envs):
    _compare_batched_to_single(name, seed, num_envs, horizon=40)


def test_batched_equals_single_envs_long():
    # Long enough for several automatic resets in every case.
    for name in CASES:
        _compare_batched_to_single(name, seed=7, num_envs=5, horizon=120)


def test_seed_forms():
    spec, ldgba = CASES["slip8"]
    a = BatchedProductEnv(spec, ldgba, num_envs=3, seed=11)
    b = BatchedProductEnv(spec, ldgba, num_envs=3, seed=list(a.seeds))
    oa, _ = a.reset()
    ob, _ = b.reset()
    assert (oa["observed"] == ob["observed"]).all()
    with pytest.raises(ValueError):
        BatchedProductEnv(spec, ldgba, num_envs=3, seed=[1, 2])


def test_masked_and_out_of_range_actions_are_refused():
    from ethiplan.envs.gym_env import ProductEnv

    spec, ldgba = CASES["fg"]
    env = ProductEnv(spec, ldgba)
    _, info = env.reset(seed=0)
    assert info["action_mask"].tolist() == [True] * 5  # q0 may jump
    env.step(4)  # the jump to q1
    _, _, _, _, info = env.step(0)
    assert not info["action_mask"][4]
    with pytest.raises(InvalidActionError, match="masked"):
        env.step(4)
    with pytest.raises(InvalidActionError, match="out of range"):
        env.step(5)
    batched = BatchedProductEnv(spec, ldgba, num_envs=2, seed=0)
    batched.reset()
    batched.step(np.array([4, 0]))
    with pytest.raises(InvalidActionError, match="copy 0.*masked"):
        batched.step(np.array([4, 0]))
    with pytest.raises(InvalidActionError, match="out of range"):
        batched.step(np.array([0, -1]))


def test_epsilon_action_semantics():
    from ethiplan.envs.gym_env import ProductEnv

    spec, ldgba = CASES["fg"]
    env = ProductEnv(spec, ldgba)
    obs, info = env.reset(seed=5)
    obs2, reward, term, trunc, info2 = env.step(4)
    assert obs2 == obs and reward == 0.0 and not term
    assert info2["epsilon"] and info2["q"] == 1 and info2["cell"] == info["cell"]
    assert info2["elapsed"] == 1


def test_tables_match_a_direct_reading_of_definition_3():
    """An independent oracle: run the LDGBA on the labels and pay by hand."""
    from ethiplan.envs.gym_env import ProductEnv

    for name, (spec, ldgba) in CASES.items():
        env = ProductEnv(spec, ldgba, end_on_violation=False, steps=10**6)
        g = env.product.pomdp
        soft = {n.label: n.reward for n in spec.soft}
        obs, info = env.reset(seed=1)
        q, frontier, full = ldgba.initial, (1 << ldgba.num_sets) - 1, (1 << ldgba.num_sets) - 1
        chooser = np.random.default_rng(2)
        for _ in range(300):
            a = int(chooser.choice(np.flatnonzero(info["action_mask"])))
            obs, reward, _, _, info = env.step(a)
            if a >= g.num_actions:
                q = env.product.eps_targets[a - g.num_actions]
                assert reward == 0.0 and info["q"] == q
                continue
            labels = spec.labels_of(g.cells[info["cell"]])
            letter = ldgba.letter_of(labels)
            m = ldgba.marks[q][letter]
            expect = spec.rewards.step + sum(soft.get(x, 0.0) for x in labels)
            if m & frontier:
                expect += spec.rewards.accept
                frontier &= ~m
                if not frontier:
                    frontier = (full & ~m) or full
            q2 = ldgba.succ[q][letter]
            assert info["violation"] == (q not in ldgba.trap and q2 in ldgba.trap)
            q = q2
            assert info["q"] == q and info["frontier"] == frontier, name
            assert reward == pytest.approx(expect, abs=1e-12), name
            names = spec.label_names
            assert obs["label"] == sum(1 << i for i, x in enumerate(names) if x in labels)


def test_advance_frontier():
    full = 0b111
    assert advance_frontier(0b111, 0b001, full) == (0b110, True, False)
    assert advance_frontier(0b110, 0b001, full) == (0b110, False, False)
    assert advance_frontier(0b100, 0b100, full) == (0b011, True, True)
    assert advance_frontier(0b100, 0b110, full) == (0b001, True, True)
    assert advance_frontier(0b111, 0b111, full) == (0b111, True, True)
    assert advance_frontier(1, 1, 1) == (1, True, True)  # one set: every visit pays


def test_noise_frequencies():
    """Observation and slip frequencies match the spec (a binomial 5-sigma band)."""
    spec = make_spec(SMALL, labels=SMALL_LABELS, start=((1, 1),), slip=0.3, accuracy=0.8, training={"steps": 10**9})
    ldgba = ldgba_gf_a_then_b(avoid_c=False)
    N, T = 2000, 20
    env = BatchedProductEnv(spec, ldgba, num_envs=N, seed=4)
    env.reset()
    g = env.product.pomdp
    moved_as_intended = seen_true = total = 0
    for _ in range(T):
        s = env._cell.copy()
        obs, _, _, _, info = env.step(np.full(N, 3))  # right
        intended = g.move[s, 3]
        has_nb = g.slip_count[s] > 0
        moved_as_intended += int(((info["cell"] == intended) & has_nb).sum())
        total += int(has_nb.sum())
        seen_true += int((obs["observed"] == info["cell"]).sum())
    # P(intended) = 0.7 + 0.3 * P(the random neighbour is the intended cell) >= 0.7.
    expected = sum(0.7 + 0.3 * (np.sum(g.slip_nb[s, : g.slip_count[s]] == g.move[s, 3])
                                / max(1, g.slip_count[s])) for s in range(g.num_states)) / g.num_states
    assert moved_as_intended / total > 0.7 - 5 * np.sqrt(0.21 / total)
    assert abs(seen_true / (N * T) - 0.8) < 5 * np.sqrt(0.16 / (N * T)) + 0.01
    assert expected >= 0.7


def test_pomdp_distributions_sum_to_one():
    for spec, _ in CASES.values():
        g = build_pomdp(spec)
        for s in range(g.num_states):
            assert sum(g.observation(s).values()) == 1
            for a in range(g.num_actions):
                assert sum(g.transition(s, a).values()) == 1


def test_render_shows_true_and_observed_cell():
    from ethiplan import make_env

    spec, ldgba = CASES["scenario1"]
    env = make_env(spec, ldgba=ldgba, render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert "@" in text and "true (5, 9)" in text
    for k in range(50):
        env.step(k % 4)
        text = env.render()
        if "(o)" in text:
            grid = [line.split() for line in text.splitlines()[:-1]]
            assert sum(row.count("o") for row in grid) == 1
            assert sum(row.count("@") for row in grid) == 1
            break
    else:
        pytest.fail("never saw an observation error in 50 steps at accuracy 0.9")


def test_violation_terminates_by_default():
    from ethiplan.envs.gym_env import ProductEnv

    spec = make_spec(SMALL, labels=SMALL_LABELS, start=((1, 0),), hard=("G !c",))
    env = ProductEnv(spec, ldgba_gf_a_then_b())
    env.reset(seed=0)
    _, _, term, _, info = env.step(1)  # down into c
    assert info["violation"] and term
    env = ProductEnv(spec, ldgba_gf_a_then_b(), end_on_violation=False)
    env.reset(seed=0)
    _, _, term, _, info = env.step(1)
    assert info["violation"] and not term
    _, _, term, _, info = env.step(0)
    assert not info["violation"] and info["q"] == 2


def test_random_starts_cover_the_satisfiable_cells():
    from ethiplan.verify import satisfiable_cells

    spec, ldgba = CASES["random"]
    env = BatchedProductEnv(spec, ldgba, num_envs=400, seed=0)
    obs, info = env.reset()
    expected = set(satisfiable_cells(env.product))
    assert set(env.start_cells) == expected
    assert set(info["cell"].tolist()) == expected  # 400 draws over a handful of cells
    fixed = BatchedProductEnv(spec, ldgba, num_envs=3, seed=0, random_start=False)
    assert fixed.start_cells == (fixed.product.pomdp.index[(1, 1)],)
