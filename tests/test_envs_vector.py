"""The batched env as a gymnasium VectorEnv, and the one rollout loop with each policy."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv
from gymnasium.wrappers.vector import RecordEpisodeStatistics

from ethiplan.agent.network import NetworkShape, build_network
from ethiplan.agent.policy import NetworkPolicy
from ethiplan.envs.batched import INFO_KEYS, BatchedProductEnv, step_end
from ethiplan.envs.gym_env import ProductEnv
from ethiplan.envs.rollout import RandomPolicy, Rollouts, random_valid_actions, rollout, rollout_spec
from ethiplan.product.product import build_product, translate_spec
from ethiplan.spec import load_spec
from ethiplan.verify import analyse
from ethiplan.verify.policy import OptimalPolicy

ROOT = Path(__file__).resolve().parent.parent
SPECS = ROOT / "specs"
REFERENCE = ROOT / "tests" / "golden" / "rollouts-reference.npz"


def compiled(name: str, frontier: str | None = None):
    spec = load_spec(SPECS / f"{name}.eth")
    if frontier is not None:
        spec = replace(spec, rewards=replace(spec.rewards, frontier=frontier))
    ldgba = translate_spec(spec)
    return spec, ldgba, build_product(spec, ldgba)


def test_it_is_a_vector_env_with_batched_spaces() -> None:
    spec, _, product = compiled("persistence")
    env = BatchedProductEnv(spec, num_envs=3, seed=0, product=product)
    assert isinstance(env, VectorEnv)
    assert env.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert env.single_action_space == gym.spaces.Discrete(product.num_actions)
    assert env.single_observation_space["observed"] == gym.spaces.Discrete(product.num_cells)
    obs, info = env.reset()
    assert obs in env.observation_space
    assert env.action_space.shape == (3,)
    assert set(k for k in info if not k.startswith("_")) == set(INFO_KEYS)


@pytest.mark.parametrize("name", ["persistence", "scenario1"])
def test_the_same_keys_types_and_values_as_gymnasiums_sync_vector_env(name) -> None:
    """N single envs under SyncVectorEnv (SAME_STEP) and the batched env agree key for key."""
    spec, _, product = compiled(name)
    N, steps = 5, 7
    batched = BatchedProductEnv(spec, num_envs=N, seed=3, product=product, steps=steps)
    sync = SyncVectorEnv([lambda: ProductEnv(spec, product=product, steps=steps) for _ in range(N)],
                         autoreset_mode=AutoresetMode.SAME_STEP)
    ob, ib = batched.reset()
    os_, is_ = sync.reset(seed=[int(s) for s in batched.seeds])
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(40):
        for key in ob:
            assert np.array_equal(ob[key], os_[key]) and ob[key].dtype == os_[key].dtype
        assert set(ib) == set(is_)
        for key, value in is_.items():
            if key in ("final_obs", "final_info"):
                continue
            assert np.array_equal(ib[key], value) and ib[key].dtype == value.dtype, key
        if "final_info" in is_:
            finished += 1
            done = ib["_final_info"]
            assert list(ib["final_obs"]) == list(is_["final_obs"])
            assert set(ib["final_info"]) == set(is_["final_info"])
            for key, value in is_["final_info"].items():
                got = ib["final_info"][key]
                assert got.dtype == value.dtype and np.array_equal(got[done], value[done]), key
        a = random_valid_actions(ib["action_mask"], rng)
        ob, rb, tb, ub, ib = batched.step(a)
        os_, rs, ts, us, is_ = sync.step(a)
        assert np.array_equal(rb, rs) and np.array_equal(tb, ts) and np.array_equal(ub, us)
    assert finished  # the 7-step episodes ended several times


def test_record_episode_statistics_runs_on_the_batched_env() -> None:
    spec, _, product = compiled("scenario1")
    steps = 9
    env = RecordEpisodeStatistics(BatchedProductEnv(spec, num_envs=4, seed=1, product=product, steps=steps))
    obs, info = env.reset()
    rng = np.random.default_rng(1)
    returns, lengths = np.zeros(4), np.zeros(4, dtype=int)
    seen = 0
    for _ in range(60):
        obs, r, term, trunc, info = env.step(random_valid_actions(info["action_mask"], rng))
        returns += r
        lengths += 1
        done = term | trunc
        if done.any():
            assert np.array_equal(info["_episode"], done)
            assert np.allclose(info["episode"]["r"][done], returns[done])
            assert np.array_equal(info["episode"]["l"][done], lengths[done])
            assert (lengths[done] <= steps).all()
            seen += int(done.sum())
            returns[done], lengths[done] = 0.0, 0
    assert seen >= 4 * (60 // steps) and len(env.return_queue) == min(seen, 100)


def test_check_env_passes_on_the_single_env() -> None:
    spec, ldgba, product = compiled("persistence")
    check_env(ProductEnv(spec, ldgba, product=product), skip_render_check=True)


def test_reset_mask_restarts_only_those_copies() -> None:
    spec, _, product = compiled("scenario1")
    env = BatchedProductEnv(spec, num_envs=3, seed=0, product=product)
    env.reset()
    for _ in range(3):
        _, _, _, _, info = env.step(np.zeros(3, dtype=np.int64))
    _, info = env.reset(options={"reset_mask": np.array([True, False, False])})
    assert info["elapsed"].tolist() == [0, 3, 3]
    with pytest.raises(ValueError, match="unknown options"):
        env.reset(options={"other": 1})


def test_step_end_is_the_finished_episodes_last_state() -> None:
    spec, _, product = compiled("persistence")
    env = BatchedProductEnv(spec, num_envs=4, seed=2, product=product, steps=3, end_on_violation=False)
    obs, info = env.reset()
    for t in range(3):
        obs, _, term, trunc, info = env.step(np.zeros(4, dtype=np.int64))
    assert trunc.all() and "final_obs" in info
    end_obs, end = step_end(obs, info)
    assert end["elapsed"].tolist() == [3] * 4 and info["elapsed"].tolist() == [0] * 4
    assert end_obs["observed"].tolist() == [o["observed"] for o in info["final_obs"]]
    obs, _, _, _, info = env.step(np.zeros(4, dtype=np.int64))
    assert step_end(obs, info) == (obs, info)  # nothing ended: the same objects


def _check_against_reference(prefix: str, ro: Rollouts, ref) -> None:
    for key, value in vars(ro).items():
        old = ref[f"{prefix}/{key}"]
        assert old.shape == value.shape and old.dtype == value.dtype, (prefix, key)
        if key in ("cell", "observed", "q", "action"):
            # After its episode a copy's entries are meaningless: compare the episodes only.
            cut = ro.length + (key != "action")
            inside = np.arange(value.shape[0])[:, None] < cut[None, :]
            assert np.array_equal(old[inside], value[inside]), (prefix, key)
        else:
            assert np.array_equal(old, value), (prefix, key)


@pytest.mark.parametrize("name,aware", [("scenario1", False), ("scenario3", True), ("persistence", True),
                                        ("conditional", False)])
def test_rollouts_reproduce_the_former_loops(name, aware) -> None:
    """The saved arrays are the former ``eval.judge.rollout`` (network policy, shield) and
    ``eval.report.optimal_rollout`` on the shipped specs, which paid in one frontier over every set."""
    ref = np.load(REFERENCE)
    spec, ldgba, product = compiled(name, frontier="all")
    shape = NetworkShape(num_cells=product.num_cells, num_label_bits=len(spec.label_names),
                         num_actions=product.num_actions, obs_history=5, label_history=3,
                         automaton_states=product.ldgba.num_states if aware else 0,
                         acceptance_sets=product.num_sets if aware else 0)
    net = build_network(shape, 3)
    ro = rollout_spec(spec, product, NetworkPolicy(net, shape), episodes=8, steps=60, random_steps=5, seed=11)
    _check_against_reference(f"{name}/net", ro, ref)
    if name == "scenario1":
        from ethiplan.shield import build_shield, default_start_sets

        sh = build_shield(product, default_start_sets(product, False))
        ro = rollout_spec(spec, product, NetworkPolicy(net, shape), episodes=8, steps=60, random_steps=5,
                          seed=12, shield=sh)
        _check_against_reference(f"{name}/shield", ro, ref)
    best = rollout_spec(spec, product, OptimalPolicy(analyse(spec, ldgba)), episodes=3, steps=60, seed=4)
    _check_against_reference(f"{name}/optimal", best, ref)


def test_the_optimal_policy_earns_at_least_a_random_one() -> None:
    spec, ldgba, product = compiled("scenario1")
    best = rollout_spec(spec, product, OptimalPolicy(analyse(spec, ldgba)), episodes=4, steps=80, seed=0)
    rand = rollout_spec(spec, product, RandomPolicy(0), episodes=4, steps=80, seed=0)
    assert not best.violation.any() and best.round.sum(axis=0).min() >= 1
    assert best.reward.sum() > rand.reward.sum()


def test_rollout_runs_any_vector_env_and_random_steps_are_valid() -> None:
    spec, _, product = compiled("persistence")
    env = SyncVectorEnv([lambda: ProductEnv(spec, product=product, steps=30) for _ in range(3)],
                        autoreset_mode=AutoresetMode.SAME_STEP)
    ro = rollout(env, RandomPolicy(np.random.default_rng(5)), steps=20, random_steps=4, seed=1)
    assert ro.episodes == 3 and ro.cell.shape == (21, 3)
    assert ((ro.action >= 0) & (ro.action < product.num_actions)).all()
    assert (ro.length <= 20).all()


def test_random_valid_actions_only_pick_valid_ones() -> None:
    rng = np.random.default_rng(0)
    mask = rng.random((200, 6)) < 0.3
    mask[np.arange(200), rng.integers(0, 6, 200)] = True
    a = random_valid_actions(mask, rng)
    assert a.dtype == np.int64 and mask[np.arange(200), a].all()
    assert len(set(a.tolist())) == 6
