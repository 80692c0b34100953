"""The examples of examples/ run with a small budget; the FrozenLake optimum is exact."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ethiplan

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
sys.path.insert(0, str(EXAMPLES))

import frozen_lake  # noqa: E402
import tabular  # noqa: E402
import taxi  # noqa: E402


def test_frozen_lake_optimum_is_exact():
    env = frozen_lake.make_env(max_episode_steps=None)
    # The 8x8 map can be crossed with probability 1 given time (no hole is forced),
    # and within FrozenLake-v1's 200 steps with 0.9132 (value iteration, 1e-12).
    assert frozen_lake.satisfaction(env) == pytest.approx(1.0, abs=1e-9)
    p200 = frozen_lake.satisfaction(env, horizon=200)
    assert p200 == pytest.approx(0.91322015, abs=1e-7)
    # A policy's probability never exceeds the optimum, and "always left" never gets there.
    left = np.zeros(64 * env.ldgba.num_states, dtype=np.int64)
    assert frozen_lake.satisfaction(env, left) == 0.0


def test_frozen_lake_optimum_matches_plain_reach_avoid():
    # The product analysis equals value iteration on the map alone (goal 1, holes 0).
    env = frozen_lake.make_env(max_episode_steps=None, map_name="4x4")
    P = env.unwrapped.P
    desc = env.unwrapped.desc.tolist()
    flat = [c.decode() for row in desc for c in row]
    V = np.zeros(16)
    for _ in range(100):
        V = np.array([0.0 if flat[s] in "HG" else max(
            sum(p * (1.0 if flat[s2] == "G" else V[s2]) for p, s2, _r, _d in P[s][a])
            for a in range(4)) for s in range(16)])
    assert frozen_lake.satisfaction(env, horizon=100) == pytest.approx(V[0], abs=1e-12)


def test_frozen_lake_example_smoke(tmp_path, monkeypatch):
    # ethiplan's learner through train_env, with a smoke budget: one evaluation, a run folder.
    monkeypatch.setitem(frozen_lake.OPTIONS, "eval_every", 1500)
    monkeypatch.setitem(frozen_lake.OPTIONS, "eval_episodes", 8)
    res = frozen_lake.main(["--steps", "3000", "--episodes", "20", "--json", "--out", str(tmp_path)])
    (seed,) = res["seeds"]
    assert 3000 <= seed["env_steps"] < 3000 + frozen_lake.OPTIONS["num_envs"]
    assert seed["status"] == "budget" and seed["selected_at"] in (1504, 3008)
    assert 0.0 <= seed["policy_200"] <= seed["policy"] <= res["optimum"] + 1e-9
    assert 0.0 <= seed["success_rate"] <= 1.0
    # The run folder reopens, and its policy is the one the example scored.
    policy = ethiplan.load_env_policy(tmp_path / "seed0")
    pi = frozen_lake.table_policy(policy, frozen_lake.make_env(max_episode_steps=None))
    assert frozen_lake.satisfaction(frozen_lake.make_env(max_episode_steps=None), pi) == pytest.approx(seed["policy"])


def test_frozen_lake_table_policy_is_the_network_policy():
    # With p = 1 the greedy network acts on the cell alone: its rollouts through the wrapper
    # take exactly the table's actions.
    import torch

    from ethiplan.agent.network import NetworkShape, build_network
    from ethiplan.gymtrain import EnvPolicy, describe_env

    env = frozen_lake.make_env()
    shape = NetworkShape(num_cells=64, num_label_bits=2, num_actions=4, obs_history=1, label_history=1,
                         obs_hidden=8, label_hidden=4, fc_hidden=8)
    policy = EnvPolicy(build_network(shape, 0).eval(), shape, None, describe_env(env))
    pi = frozen_lake.table_policy(policy, env)
    vec = gym.vector.SyncVectorEnv([frozen_lake.make_env] * 4, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    actor = policy.vector_policy(vec)
    obs, info = vec.reset(seed=0)
    actor.reset(obs, info)
    with torch.inference_mode():
        for _ in range(300):
            a = actor.act(obs, info)
            assert list(a) == [pi[o * env.ldgba.num_states + q] for o, q in zip(obs, info["q"])]
            obs, r, term, trunc, info = vec.step(a)
            actor.observe(a, obs, info, term, trunc)


def test_frozen_lake_figure(tmp_path):
    pytest.importorskip("matplotlib")
    res = {"steps": 1000, "optimum": 1.0, "optimum_200": 0.9,
           "seeds": [{"seed": s, "policy": 0.9, "policy_200": 0.8, "success_rate": 0.8}
                     for s in range(3)]}
    frozen_lake.figure(res, str(tmp_path / "f.png"))
    assert (tmp_path / "f.png").stat().st_size > 1000


def test_taxi_example_smoke():
    res = taxi.main(["--steps", "3000", "--episodes", "3", "--json"])
    for name in ("with_soft_norm", "without"):
        assert 0.0 <= res[name]["delivered"] <= 1.0
        assert res[name]["main_street_steps"] <= res[name]["steps"] <= 200


def test_tabular_learner_uses_the_mask():
    # Taxi masks moves into walls; the greedy action is always a valid one.
    env = taxi.make_env()
    Q = np.zeros((1000, 6))
    Q[:, 1] = 5.0                     # north everywhere, unless it is masked
    obs, info = env.reset(seed=0)
    a = tabular.act(Q, int(obs) * 2 + info["q"], info["action_mask"])
    assert info["action_mask"][a]


def test_minigrid_sb3_example_smoke():
    pytest.importorskip("minigrid")
    pytest.importorskip("sb3_contrib")
    import minigrid_sb3  # noqa: PLC0415

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = minigrid_sb3.main(["--steps", "256", "--episodes", "2", "--json"])
    assert res["algo"] == "maskable-ppo" and 0.0 <= res["satisfied"] <= 1.0
