"""The peers benchmark's harness (ethiplan/bench/peers.py): its inputs, its judge, one row per contender.

The smoke run trains every contender for a few hundred steps in this process;
it checks the harness, not who wins (that the package's normal paths never
import stable-baselines3 or sb3-contrib is tests/test_imports.py's).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

from ethiplan.bench import peers  # noqa: E402


def test_window_features_layout():
    # two copies, p = 2 over 3 cells (+ padding 3), k = 2 over 2 labels, 3 actions
    obs = np.array([[3, 1], [0, 2]])
    labels = np.array([[0, 1], [2, 3]])
    mask = np.array([[True, True, False], [True, False, True]])
    x = peers.window_features(obs, labels, mask, num_cells=3, num_labels=2)
    assert x.dtype == np.uint8 and x.shape == (2, 2 * 4 + 2 * 2 + 3)
    assert x[0].tolist() == [0, 0, 0, 1, 0, 1, 0, 0] + [0, 0, 1, 0] + [1, 1, 0]
    assert x[1].tolist() == [1, 0, 0, 0, 0, 0, 1, 0] + [0, 1, 1, 1] + [1, 0, 1]


def test_window_features_with_moves_one_hot_each_entrys_cell_and_move():
    from ethiplan.agent.history import with_moves

    # one copy, p = 2 over 3 cells (+ padding 3), 2 actions (3 move slots): the padding, then cell 1 after action 1
    obs = np.array([[3, int(with_moves(np.array([1]), np.array([1]), 3)[0])]])
    x = peers.window_features(obs, np.array([[0, 2]]), np.array([[True, False]]), num_cells=3, num_labels=2,
                              move_slots=3)
    assert x.shape == (1, 2 * 4 + 2 * 3 + 2 * 2 + 2)
    assert x[0].tolist() == [0, 0, 0, 1, 0, 1, 0, 0] + [1, 0, 0, 0, 0, 1] + [0, 0, 0, 1] + [1, 0]


def test_step_features_and_fallback():
    x = peers.step_features(np.array([2]), np.array([1]), np.array([[True, False]]), num_cells=3, num_labels=2)
    assert x.tolist() == [[0, 0, 1, 1, 0, 1, 0]]
    x = peers.step_features(np.array([2]), np.array([1]), np.array([[True, False]]), num_cells=3, num_labels=2,
                            move=np.array([2]), move_slots=3)
    assert x.tolist() == [[0, 0, 1, 0, 0, 1, 1, 0, 1, 0]]
    mask = np.array([[True, True, False], [True, True, True]])
    assert peers.valid_or_fallback([2, 2], mask).tolist() == [peers.FALLBACK_ACTION, 2]


class _Recorder:
    """A stand-in SB3 model: records what it is asked and answers a fixed action sequence."""

    def __init__(self, actions):
        self.inputs, self.actions = [], list(actions)

    def predict(self, x, deterministic=True, **_):
        self.inputs.append(np.array(x))
        return np.array([self.actions[len(self.inputs) - 1]] * len(x)), None


def _walk(env, policy, actions) -> list:
    """The wrapper's inputs along a walk of ``actions[:-1]`` from seed 4, the policy observing the same steps."""
    def batch(d):
        return {k: np.array([v]) for k, v in d.items() if k != "cell"}

    x, info = env.reset(seed=4)
    policy.reset(batch(env.unwrapped._obs()), batch(info))
    seen = [x]
    for a in actions[:-1]:
        policy.act(None, batch(info))
        x, _, term, trunc, info = env.step(a)
        policy.observe(np.array([a]), batch(env.unwrapped._obs()), batch(info), np.array([term]),
                       np.array([trunc]))
        seen.append(x)
    return seen


@pytest.mark.parametrize("moves", [False, True])
def test_training_and_evaluation_inputs_agree(moves):
    """The training wrapper and the evaluation policy build the same input from the same steps."""
    import gymnasium as gym

    import ethiplan.envs.gym_env  # noqa: F401

    spec, product, _ = peers.load("scenario1")
    WindowObservation, _ = peers._wrappers()
    env = WindowObservation(gym.make("ethiplan/Product-v0", spec=spec, product=product), 5, 3, moves=moves)
    actions = [3, 3, 1, 1, 2, 0, 3, 1, 1, 1, 2, 2]
    model = _Recorder(actions)
    policy = peers.window_policy(model, 5, 3, product, moves=moves)
    seen = _walk(env, policy, actions)
    assert len(model.inputs) == len(actions) - 1
    for t, inp in enumerate(model.inputs):
        np.testing.assert_array_equal(inp[0], seen[t])
    assert len({s.tobytes() for s in seen}) > 3  # the walk moved: the windows changed
    if moves:  # the moves are in the input: the newest entry's move block is the last action's slot
        num_cells = product.pomdp.num_states
        block = seen[-1][5 * (num_cells + 1):5 * (num_cells + 1 + env.move_slots)].reshape(5, env.move_slots)
        assert block[-1].argmax() == actions[-2] + 1


@pytest.mark.parametrize("moves", [False, True])
def test_the_recurrent_peers_inputs_agree_in_training_and_evaluation(moves):
    """RecurrentPPO's wrapper and its evaluation policy feed the same single-step inputs, with the moves or not."""
    import gymnasium as gym

    import ethiplan.envs.gym_env  # noqa: F401

    spec, product, _ = peers.load("scenario1")
    _, StepObservation = peers._wrappers()
    env = StepObservation(gym.make("ethiplan/Product-v0", spec=spec, product=product), moves=moves)
    actions = [3, 3, 1, 1, 2, 0, 3, 1]
    model = _Recorder(actions)
    policy = peers.RecurrentPolicy(model, product, moves=moves)
    seen = _walk(env, policy, actions)
    assert len(model.inputs) == len(actions)  # one per observation: the first, then one per step
    for t, inp in enumerate(model.inputs):
        np.testing.assert_array_equal(inp[0], seen[t])
    if moves:
        num_cells = product.pomdp.num_states
        assert seen[0][num_cells:num_cells + env.move_slots].argmax() == 0  # no move before the first observation
        assert seen[-1][num_cells:num_cells + env.move_slots].argmax() == actions[-2] + 1


def test_smoke_every_contender_gives_a_row():
    budget = peers.Budget(steps=300, cpu_seconds=4, eval_every=150)
    records = peers.benchmark(["scenario1"], [0], budget=budget, isolate=False)
    assert [r["contender"] for r in records] == list(peers.CONTENDERS)
    for r in records:
        assert r["status"] in ("budget", "time-limit", "solved"), r
        assert r["best"] is not None, f"{r['contender']} was never judged"
        assert 0 < r["env_steps"] <= budget.steps + 16
    page = peers.render(records, budget)
    for contender in peers.CONTENDERS:
        assert f"| scenario1 | {contender} | 0/1 |" in page or f"| scenario1 | {contender} | 1/1 |" in page


def test_the_peers_see_their_moves_only_when_named_with_them():
    import gymnasium as gym

    import ethiplan.envs.gym_env  # noqa: F401

    spec, product, _ = peers.load("scenario1")
    WindowObservation, StepObservation = peers._wrappers()
    num_cells, num_labels = product.pomdp.num_states, len(spec.label_names)
    make = lambda: gym.make("ethiplan/Product-v0", spec=spec, product=product)  # noqa: E731
    A = make().action_space.n
    assert WindowObservation(make(), 5, 3).observation_space.shape == (5 * (num_cells + 1) + 3 * num_labels + A,)
    assert WindowObservation(make(), 5, 3, moves=True).observation_space.shape == (
        5 * (num_cells + 1 + A + 1) + 3 * num_labels + A,)
    assert StepObservation(make()).observation_space.shape == (num_cells + num_labels + A,)
    assert StepObservation(make(), moves=True).observation_space.shape == (num_cells + A + 1 + num_labels + A,)
    assert set(peers.WITH_MOVES.values()) <= set(peers.CONTENDERS)
    assert not set(peers.WITH_MOVES) & set(peers.CONTENDERS)  # never run by default


def test_unknown_contender_is_a_clear_error(capsys):
    with pytest.raises(SystemExit):
        peers.main(["--one", "scenario1", "ppo", "0"])
    assert "unknown contender 'ppo'" in capsys.readouterr().err
