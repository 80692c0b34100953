"""A deterministic rollout stops once every copy loops, and its record is the full loop's."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ethiplan.agent.network import NetworkShape, build_network
from ethiplan.agent.policy import NetworkPolicy
from ethiplan.envs.batched import BatchedProductEnv
from ethiplan.envs.rollout import Lassos, RandomPolicy, rollout_spec
from ethiplan.product.product import build_product, translate_spec
from ethiplan.spec import load_spec
from ethiplan.verify import analyse
from ethiplan.verify.policy import OptimalPolicy

SPECS = Path(__file__).resolve().parent.parent / "specs"


def assert_same_episodes(cut, full, where) -> None:
    """Equal records; after an episode that ended (a violation) a copy's entries are meaningless."""
    for key, value in vars(full).items():
        got = getattr(cut, key)
        if key in ("cell", "observed", "q", "action"):
            inside = np.arange(value.shape[0])[:, None] < (full.length + (key != "action"))[None, :]
            assert np.array_equal(got[inside], value[inside]), (where, key)
        else:
            assert np.array_equal(got, value), (where, key)


def noise_free(name: str, slip: float = 0.0):
    """A shipped spec with exact observations (and ``slip``): its product and a fresh network's shape."""
    spec = load_spec(SPECS / f"{name}.eth")
    spec = replace(spec, observation=replace(spec.observation, accuracy=1.0),
                   motion=replace(spec.motion, slip=slip))
    ldgba = translate_spec(spec)
    product = build_product(spec, ldgba)
    shape = NetworkShape(num_cells=product.num_cells, num_label_bits=len(spec.label_names),
                         num_actions=product.num_actions, obs_history=5, label_history=3,
                         move_slots=product.num_actions + 1)
    return spec, ldgba, product, shape


@pytest.fixture
def counted_steps(monkeypatch):
    """The env steps every rollout takes, in a list."""
    steps = []
    step = BatchedProductEnv.step

    def counting(self, actions):
        steps.append(1)
        return step(self, actions)

    monkeypatch.setattr(BatchedProductEnv, "step", counting)
    return steps


@pytest.mark.parametrize("name", ["scenario1", "scenario3", "persistence", "conditional"])
@pytest.mark.parametrize("random_steps", [0, 4])
def test_the_record_is_the_full_loops_and_takes_fewer_steps(name, random_steps, counted_steps) -> None:
    spec, ldgba, product, shape = noise_free(name)
    for seed in range(3):
        net = build_network(shape, seed)
        records = {}
        for on in (False, True):
            counted_steps.clear()
            records[on] = rollout_spec(spec, product, NetworkPolicy(net, shape), episodes=12, steps=300,
                                       random_steps=random_steps, seed=seed, lassos_on=on)
            records[on, "steps"] = len(counted_steps)
        assert_same_episodes(records[True], records[False], (name, seed))
        if records[True].length.min() == 300:  # no episode ended on a violation
            assert records[True, "steps"] < records[False, "steps"] == 300
    best = {on: rollout_spec(spec, product, OptimalPolicy(analyse(spec, ldgba)), episodes=3, steps=200, seed=1,
                             lassos_on=on) for on in (False, True)}
    assert_same_episodes(best[True], best[False], name)


def test_behind_the_shield_too(counted_steps) -> None:
    from ethiplan.shield import build_shield, default_start_sets

    spec, _, product, shape = noise_free("scenario1")
    shield = build_shield(product, default_start_sets(product, False))
    net = build_network(shape, 5)
    full, cut = (rollout_spec(spec, product, NetworkPolicy(net, shape), episodes=8, steps=200, random_steps=3,
                              seed=2, shield=shield, lassos_on=on) for on in (False, True))
    assert_same_episodes(cut, full, "shield")
    assert len(counted_steps) < 400


@pytest.mark.parametrize("slip", [0.0, 0.1])
def test_no_loop_where_steps_or_choices_are_random(slip) -> None:
    spec, _, product, shape = noise_free("scenario1", slip=slip)
    env = BatchedProductEnv(spec, num_envs=4, seed=0, product=product)
    env.reset()
    random_policy = RandomPolicy(0)
    greedy = NetworkPolicy(build_network(shape, 0), shape)
    obs, info = env.reset()
    greedy.reset(obs, info)
    assert Lassos.of(env, random_policy) is None
    assert (Lassos.of(env, greedy) is None) == (slip > 0)
    noisy = replace(spec, observation=replace(spec.observation, accuracy=0.9))
    env = BatchedProductEnv(noisy, num_envs=4, seed=0, product=build_product(noisy, translate_spec(noisy)))
    env.reset()
    assert Lassos.of(env, greedy) is None


def test_a_loop_fills_the_rest_of_the_record() -> None:
    """Two copies: one loops over states 1..3 from step 4 on, the other from step 2 on one state."""
    keys = iter([[[0], [5]], [[1], [6]], [[2], [7]], [[3], [7]], [[1], [7]]])
    current = {}

    def env_key():
        return np.asarray(current["k"], dtype=np.int64)

    lassos = Lassos(env_key, lambda: np.zeros((2, 0), dtype=np.int64), 2)
    alive = np.ones(2, dtype=bool)
    closed = []
    for t in range(5):
        current["k"] = next(keys)
        closed.append(lassos.all_closed(t, alive))
    assert closed == [False, False, False, False, True]
    assert lassos.start.tolist() == [1, 2] and lassos.period.tolist() == [3, 1]
    states = np.full((9, 2), -1)
    states[:5] = [[0, 5], [1, 6], [2, 7], [3, 7], [1, 7]]
    steps = np.full((8, 2), -1)
    steps[:4] = [[10, 20], [11, 21], [12, 22], [13, 23]]
    lassos.extend(4, states=(states,), steps=(steps,))
    assert states[:, 0].tolist() == [0, 1, 2, 3, 1, 2, 3, 1, 2]
    assert states[:, 1].tolist() == [5, 6, 7, 7, 7, 7, 7, 7, 7]
    assert steps[:, 0].tolist() == [10, 11, 12, 13, 11, 12, 13, 11]
    assert steps[:, 1].tolist() == [20, 21, 22, 23, 22, 22, 22, 22]
