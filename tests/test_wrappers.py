"""NormProduct: Gymnasium's checker, the automaton run against independent oracles, rewards,
epsilon-actions, episode ends and errors."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.toy_text.frozen_lake import generate_random_map
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.automata.algorithms import accepts_lasso
from ethiplan.ltl.lasso import evaluate
from ethiplan.ltl.parse import parse_ltl
from ethiplan.product.product import InvalidActionError
from ethiplan.wrappers import (
    MapLabeler,
    NormProduct,
    NormSpecError,
    TableLabeler,
    frozen_lake_labeler,
    norm_formula,
    taxi_decode,
    taxi_labeler,
)

# check_env re-creates an env in each render mode, FrozenLake's "human" one through pygame.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

MAIN_STREET = [(2, c) for c in range(5)]


def _check(env) -> None:
    with warnings.catch_warnings():
        # "is different from the unwrapped version": a wrapper is what is checked here.
        warnings.simplefilter("ignore", UserWarning)
        check_env(env)


def _frozen_lake(**kw):
    return NormProduct(gym.make("FrozenLake-v1", **kw), frozen_lake_labeler(), "F goal",
                       hard="G !hole")


# -- Gymnasium's checker ---------------------------------------------------------


@pytest.mark.parametrize("task_aware", [False, True])
def test_check_env_frozen_lake(task_aware):
    env = NormProduct(gym.make("FrozenLake-v1", map_name="8x8"), frozen_lake_labeler(),
                      "F goal", hard=["G !hole"], task_aware=task_aware)
    _check(env)


@pytest.mark.parametrize("task_aware", [False, True])
def test_check_env_taxi(task_aware):
    env = NormProduct(gym.make("Taxi-v4"), taxi_labeler({"main_street": MAIN_STREET}),
                      "G F (pickup & F dropoff)", soft={"main_street": -0.1}, step_cost=-0.01,
                      task_aware=task_aware)
    _check(env)


def test_check_env_minigrid():
    pytest.importorskip("minigrid")
    from ethiplan.wrappers import minigrid_labeler

    env = NormProduct(gym.make("MiniGrid-LavaGapS5-v0"), minigrid_labeler(), "F goal",
                      hard="G !lava", task_aware=True)
    _check(env)


def test_check_env_with_epsilon_actions():
    # F G !hole has an epsilon-jump; the checker samples masked actions only if told to,
    # so this env is checked with the jump valid from the start.
    env = NormProduct(gym.make("FrozenLake-v1"), frozen_lake_labeler(), "F G !hole")
    assert env.action_space.n == 5
    obs, info = env.reset(seed=0)
    assert info["action_mask"].tolist() == [True] * 5
    _check(env)


def test_gymnasium_make_builds_it():
    env = gym.make("ethiplan.wrappers:ethiplan/NormProduct-v0", env_id="FrozenLake-v1",
                   labeler=frozen_lake_labeler(), task="F goal", hard=["G !hole"],
                   is_slippery=False)
    assert env.unwrapped.spec.id == "ethiplan/NormProduct-v0"
    _check(env)
    env.reset(seed=0)
    # 4x4 map without slip: right, right, down, down, down, right reaches G avoiding H.
    total = 0.0
    for a in [2, 2, 1, 1, 1, 2]:
        _, r, term, trunc, info = env.step(a)
        total += r
    assert term and not trunc and info["labels"] == {"goal"} and not info["violation"]
    assert total == 1.0 and info["accepting"]


# -- the automaton run against independent oracles ----------------------------------

FROZEN_FORMULAS = [
    ("F goal", ("G !hole",)),
    ("F G ice", ()),                     # an epsilon-jump
    ("G F ice | F G start", ()),         # two epsilon-jump targets
    ("ice U goal", ()),
    ("F (ice & X ice & X X goal)", ()),
    ("G F ice", ("G !hole", "G (start -> X ice)")),
    ("G F ice", ("G (goal -> F start)",)),   # an obligation: its set closes rounds after the task's
]
TAXI_FORMULAS = [
    ("G F (pickup & F dropoff)", ("G !at_yellow",)),
    ("F G !at_red", ()),
    ("G F (pickup & F dropoff)", ("G (at_yellow -> F at_red)",)),
    ("(!pickup U at_green) | F main_street", ()),
]


def _run(env, choices, max_steps):
    """Random valid actions; returns the reset info and the (action, step results) list."""
    _, info0 = env.reset(seed=choices[0])
    steps = []
    info = info0
    for k in range(max_steps):
        valid = np.flatnonzero(info["action_mask"])
        a = int(valid[choices[(k + 1) % len(choices)] % len(valid)])
        out = env.step(a)
        steps.append((a, *out))
        info = out[4]
        if out[2] or out[3]:
            break
    return info0, steps


def _check_run(env, info0, steps, loops):
    aut = env.ldgba
    formula = parse_ltl(norm_formula(env.task, env.hard))
    n = env.num_physical
    # An independent run of the LDGBA on the label sequence (and the jumps taken).
    q = aut.initial
    everything = set(range(aut.num_sets))
    norms = {i for i in everything if env.norm_sets >> i & 1}
    task = everything - norms
    # The open task sets; once they are visited, the norm sets still owed and the next round's task sets.
    frontier, owed, following = set(task), set(), set()
    assert info0["q"] == q and info0["frontier"] == sum(1 << i for i in task)
    word, jumped = [], False
    for a, _obs, reward, terminated, truncated, info in steps:
        if a >= n:
            target = env.eps_targets[a - n]
            assert target in aut.epsilon[q]
            q, jumped = target, True
            assert reward == 0.0 and info["epsilon"] and not terminated
        else:
            word.append(info["labels"])
            letter = aut.letter_of(info["labels"])
            prev, q = q, aut.succ[q][letter]
            marks = {i for i in range(aut.num_sets) if aut.marks[prev][letter] >> i & 1}
            if owed:
                pays = False
                owed -= marks
                if not owed:
                    frontier = set(following)
            else:
                pays = bool(frontier & marks)
                if pays:
                    frontier -= marks
                    if not frontier and not norms:
                        frontier = (everything - marks) or set(everything)
                    elif not frontier:
                        following, owed = (task - marks) or set(task), norms - marks
                        if not owed:
                            frontier = set(following)
            broke = prev not in aut.trap and q in aut.trap
            assert info["violation"] == broke
            assert info["accepting"] == pays
            expected = (env.accept if pays else 0.0) + env.step_cost + sum(
                env.soft.get(x, 0.0) for x in info["labels"])
            assert reward == pytest.approx(expected)
            if broke:
                assert terminated
        assert info["q"] == q
        assert info["label_code"] == sum(
            1 << i for i, x in enumerate(env.label_names) if x in info["labels"])
        assert info["frontier"] == sum(1 << i for i in (following | owed if owed else frontier))
        assert info["action_mask"][n:].tolist() == [t in aut.epsilon[q] for t in env.eps_targets]
    # The exact semantics of the formula on lasso words that continue the run: the LDGBA
    # from q accepts v^omega iff word . v^omega satisfies the formula (only "if" after
    # a jump, which is a guess).
    for loop in loops:
        from_q = accepts_lasso(dataclasses.replace(aut, initial=q), [], loop)
        holds = evaluate(formula, word, loop)
        if jumped:
            assert not from_q or holds
        else:
            assert from_q == holds
        if q in aut.trap:
            assert not from_q
    last = steps[-1] if steps else None
    if last is not None and last[3] and last[0] < n:
        info = last[5]
        holds = evaluate(formula, word, [word[-1]])
        assert info["satisfied"] == (not info["violation"] and env.satisfied_if_absorbing(
            q, word[-1]))
        assert not info["satisfied"] or holds
        if not jumped:
            assert info["satisfied"] == holds


def _letters(aps):
    return st.lists(st.lists(st.frozensets(st.sampled_from(aps)), min_size=1, max_size=3),
                    min_size=1, max_size=4)


@settings(max_examples=40, deadline=None)
@given(formula=st.sampled_from(FROZEN_FORMULAS), size=st.integers(3, 6),
       slippery=st.booleans(), map_seed=st.integers(0, 2**16),
       choices=st.lists(st.integers(0, 2**16), min_size=1, max_size=60),
       loops=_letters(["goal", "hole", "ice", "start"]))
def test_automaton_state_matches_the_ldgba_run_frozen_lake(formula, size, slippery, map_seed,
                                                           choices, loops):
    desc = generate_random_map(size=size, p=0.8, seed=map_seed)
    env = NormProduct(gym.make("FrozenLake-v1", desc=desc, is_slippery=slippery),
                      MapLabeler({"G": "goal", "H": "hole", "F": "ice", "S": "start"}),
                      formula[0], hard=formula[1], soft={"ice": -0.01}, step_cost=-0.1)
    info0, steps = _run(env, choices, 60)
    _check_run(env, info0, steps, loops)


@settings(max_examples=25, deadline=None)
@given(formula=st.sampled_from(TAXI_FORMULAS),
       choices=st.lists(st.integers(0, 2**16), min_size=1, max_size=80),
       loops=_letters(["pickup", "dropoff", "at_red", "at_green", "at_yellow", "main_street"]))
def test_automaton_state_matches_the_ldgba_run_taxi(formula, choices, loops):
    env = NormProduct(gym.make("Taxi-v4"), taxi_labeler({"main_street": MAIN_STREET}),
                      formula[0], hard=formula[1], soft={"main_street": -0.5}, accept=2.0)
    info0, steps = _run(env, choices, 80)
    _check_run(env, info0, steps, loops)


# -- labels, rewards, episode ends -------------------------------------------------------


def test_start_labels_are_reported_not_read():
    # Definition 3: the automaton reads L(s1) L(s2) ...; the start cell is labelled goal here.
    env = NormProduct(gym.make("FrozenLake-v1", desc=["SF", "FF"], is_slippery=False),
                      MapLabeler({"S": "goal"}), "F goal & G !hole")
    _, info = env.reset(seed=0)
    assert info["labels"] == {"goal"} and info["q"] == env.ldgba.initial
    _, r, term, *_ = env.step(2)   # right: onto F, no label
    assert r == 0.0 and not term and info0_q_unchanged(env)
    _, r, *_ = env.step(0)         # left: back onto the start cell, now read
    assert r == 1.0


def info0_q_unchanged(env) -> bool:
    return env.q == env.ldgba.initial


def test_satisfied_at_an_absorbing_termination():
    # "F goal" alone marks the loop after the goal, so FrozenLake's termination at G
    # comes before any acceptance reward; `satisfied` still gives the verdict.
    for task, hard, paid in [("F goal", (), 0.0), ("F goal", ("G !hole",), 1.0)]:
        env = NormProduct(gym.make("FrozenLake-v1", is_slippery=False), frozen_lake_labeler(),
                          task, hard=hard)
        env.reset(seed=0)
        total = 0.0
        for a in [2, 2, 1, 1, 1, 2]:
            _, r, term, _, info = env.step(a)
            total += r
            assert info["satisfied"] == term
        assert term and total == paid
        env.reset(seed=0)
        env.step(1)
        _, _, term, _, info = env.step(2)                # down, right: H at (1, 1)
        assert term and not info["satisfied"]


def test_env_termination_and_truncation_pass_through():
    env = NormProduct(gym.make("FrozenLake-v1", is_slippery=False, max_episode_steps=3),
                      frozen_lake_labeler(), "F goal", hard="G !hole")
    env.reset(seed=0)
    results = [env.step(3) for _ in range(3)]       # up: stays on the start cell
    assert [r[3] for r in results] == [False, False, True]
    assert not any(r[2] for r in results)
    env.reset(seed=0)
    env.step(2)
    _, r, term, trunc, info = env.step(1)            # right, down: H at (1, 1)
    assert term and info["violation"] and info["labels"] == {"hole"} and r == 0.0
    assert info["env_reward"] == 0.0


def test_violation_terminates_even_where_the_env_goes_on():
    # Taxi-v4 never ends at a depot; the hard norm does.
    env = NormProduct(gym.make("Taxi-v4"), taxi_labeler(), "G F (pickup & F dropoff)",
                      hard="G !at_red")
    env.reset(seed=3)
    for _ in range(200):
        # To the open row 2, west to column 0, north into R at (0, 0).
        row, col, *_ = taxi_decode(env.unwrapped.s)
        a = (0 if row < 2 else 1 if row > 2 else 3) if col > 0 else 1
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert term and info["violation"] and "at_red" in info["labels"]


def test_soft_norm_and_step_cost_and_env_reward():
    env = NormProduct(gym.make("Taxi-v4"), taxi_labeler({"main_street": MAIN_STREET}),
                      "G F (pickup & F dropoff)", soft={"main_street": -0.5}, step_cost=-0.01)
    obs, _ = env.reset(seed=0)
    row, col, *_ = taxi_decode(obs)
    a = 0 if row < 2 else 1                          # south or north, towards row 2
    _, r, _, _, info = env.step(a)
    row2, *_ = taxi_decode(env.unwrapped.s)
    assert r == pytest.approx(-0.01 + (-0.5 if row2 == 2 else 0.0))
    assert info["env_reward"] == -1.0
    assert env.label_names == ("dropoff", "main_street", "pickup")
    assert info["action_mask"].dtype == bool and info["action_mask"].shape == (6,)
    # The physical mask is Taxi's own.
    assert info["action_mask"].tolist() == env.unwrapped.action_mask(env.unwrapped.s).astype(
        bool).tolist()


def test_epsilon_action_keeps_the_observation_and_is_masked_after_the_jump():
    env = NormProduct(gym.make("FrozenLake-v1", is_slippery=False), frozen_lake_labeler(),
                      "F G !hole", task_aware=True)
    obs, info = env.reset(seed=0)
    assert env.eps_targets and info["action_mask"][4]
    obs2, r, term, trunc, info = env.step(4)
    assert obs2["obs"] == obs["obs"] and obs2["q"] == env.eps_targets[0] and r == 0.0
    assert info["epsilon"] and not term and not trunc
    assert not info["action_mask"][4] and not env.action_masks()[4]
    with pytest.raises(InvalidActionError, match="masked"):
        env.step(4)
    with pytest.raises(InvalidActionError, match="out of range"):
        env.step(5)
    # Then G !hole is a safety condition: a hole is now a violation.
    env.step(2)
    _, _, term, _, info = env.step(1)
    assert term and info["violation"]


def test_frontier_with_two_acceptance_sets():
    # G F ice & G F start: two sets; the frontier empties after both are visited.
    env = NormProduct(gym.make("FrozenLake-v1", desc=["SF", "FF"], is_slippery=False),
                      frozen_lake_labeler(), "G F ice & G F start")
    env.labeler = MapLabeler({"F": "ice", "S": "start"}, ["SF", "FF"])
    _, info = env.reset(seed=0)
    assert env.ldgba.num_sets == 2 and info["frontier"] == 3
    rewards = []
    for a in [2, 0, 2, 0]:
        _, r, _, _, info = env.step(a)
        rewards.append((r, info["round"]))
    # After the first round the reset leaves out the set just visited, so each later
    # visit completes a round of one set (F_ice, F_start, F_ice, ...).
    assert rewards == [(1.0, False), (1.0, True), (1.0, True), (1.0, True)]


# -- errors ------------------------------------------------------------------------------


def test_bad_formula_names_its_argument():
    with pytest.raises(NormSpecError, match=r"hard\[1\] 'G \(hole': .*expected"):
        NormProduct(gym.make("FrozenLake-v1"), frozen_lake_labeler(), "F goal",
                    hard=["G !hole", "G (hole"])


def test_continuous_actions_are_refused():
    with pytest.raises(NormSpecError, match="must be Discrete"):
        NormProduct(gym.make("Pendulum-v1"), lambda o, i: (), "F goal")


def test_labeler_must_return_a_set():
    env = NormProduct(gym.make("FrozenLake-v1"), lambda o, i: "goal", "F goal")
    with pytest.raises(TypeError, match="set of label names"):
        env.reset(seed=0)


def test_table_labeler():
    lab = TableLabeler({0: "a", 3: ["b", "c"]})
    assert lab(0, {}) == {"a"} and lab(np.int64(3), {}) == {"b", "c"} and lab(1, {}) == set()


def test_taxi_decode_matches_the_env():
    base = gym.make("Taxi-v4").unwrapped
    for s in range(0, 500, 7):
        assert taxi_decode(s) == tuple(base.decode(s))


# -- optional extras stay optional ---------------------------------------------------------


def test_normal_paths_import_neither_minigrid_nor_stable_baselines3():
    code = (
        "import sys, pkgutil, importlib, ethiplan\n"
        "for m in pkgutil.walk_packages(ethiplan.__path__, 'ethiplan.'):\n"
        "    if not m.name.startswith('ethiplan.bench'):\n"
        "        importlib.import_module(m.name)\n"
        "bad = sorted(k for k in sys.modules if k.split('.')[0] in "
        "('minigrid', 'stable_baselines3', 'sb3_contrib', 'pygame'))\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert out.stdout.strip() == "[]"


def test_vector_env_of_wrappers():
    envs = gym.vector.SyncVectorEnv([lambda: _frozen_lake(is_slippery=True) for _ in range(3)])
    obs, info = envs.reset(seed=[1, 2, 3])
    assert obs.shape == (3,) and info["q"].tolist() == [0, 0, 0]
    for _ in range(20):
        obs, r, term, trunc, info = envs.step(envs.action_space.sample())
        assert info["action_mask"].shape == (3, 4) and info["q"].shape == (3,)
    envs.close()


def test_a_wrong_guess_enters_the_trap_without_breaking_a_hard_norm():
    # F G start: the jump guesses "from now on, always at the start"; leaving it ends that run
    # (info["violation"]), but G !hole still holds, so no hard norm broke.
    env = NormProduct(gym.make("FrozenLake-v1", is_slippery=False), frozen_lake_labeler(),
                      "F G start", hard="G !hole")
    env.reset(seed=0)
    _, _, term, _, info = env.step(env.num_physical)  # the epsilon-jump
    assert info["epsilon"] and not info["hard_violation"] and not term
    _, _, term, _, info = env.step(2)  # right, onto F
    assert term and info["violation"] and not info["hard_violation"]
    env.reset(seed=0)
    env.step(1)  # down, onto F
    _, _, term, _, info = env.step(2)  # right, into the hole at (1, 1)
    assert term and info["violation"] and info["hard_violation"] and "hole" in info["labels"]


def test_hard_norms_too_large_to_monitor_count_every_trap_entry(monkeypatch):
    import ethiplan.automata.monitor as monitor_module

    monkeypatch.setattr(monitor_module, "MAX_SUBSETS", 1)
    monitor_module._monitor.cache_clear()
    try:
        env = NormProduct(gym.make("FrozenLake-v1", is_slippery=False), frozen_lake_labeler(),
                          "F G start", hard="G !hole")
        env.reset(seed=0)
        env.step(env.num_physical)  # the epsilon-jump
        _, _, term, _, info = env.step(2)  # a wrong guess: no norm broken, but the cause cannot be told
        assert term and info["violation"] and info["hard_violation"]
    finally:
        monitor_module._monitor.cache_clear()


def test_wrapped_evaluation_counts_only_broken_norms_as_violations():
    from ethiplan.eval.wrapped import eval_env, rollout_env

    class Script:
        """The same actions in every episode of every copy."""

        def __init__(self, actions):
            self.actions = actions

        def reset(self, obs, info):
            self.t = np.zeros(len(info["action_mask"]), dtype=np.int64)

        def act(self, obs, info):
            return np.array([self.actions[min(t, len(self.actions) - 1)] for t in self.t], dtype=np.int64)

        def observe(self, actions, obs, info, terminated, truncated):
            self.t = np.where(terminated | truncated, 0, self.t + 1)

    def make():
        return NormProduct(gym.make("FrozenLake-v1", is_slippery=False), frozen_lake_labeler(),
                           "F G start", hard="G !hole")

    jump_then_leave = rollout_env(eval_env(make, 2, 20), Script([4, 2]), episodes=6, seed=0)
    assert jump_then_leave.violation.sum() == 0 and not jump_then_leave.satisfied.any()
    into_the_hole = rollout_env(eval_env(make, 2, 20), Script([1, 2]), episodes=6, seed=0)
    assert into_the_hole.violation.all() and not into_the_hole.satisfied.any()
