"""The learner's options off by default: starts after a word of labels, the privileged teacher, advantage learning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent_fixtures import guarded
from ethiplan.agent.starts import PrefixStarts
from ethiplan.compile import compile_spec
from ethiplan.spec import load_spec
from ethiplan.spec.options import resolve

SPECS = Path(__file__).resolve().parent.parent / "specs"


def ldgba_run(product, spec, window: np.ndarray) -> tuple[int, bool]:
    """The LDGBA's state after the window's letters, each followed by an unlabelled cell, read off
    ``ldgba.succ`` (not the product's tables); and whether a state on the way was a trap."""
    aut = product.ldgba
    unlabelled = 0 in set(np.asarray(product.pomdp.label_code).tolist())
    q, trapped = aut.initial, False
    for code in window[window != 0].tolist():
        props = [name for i, name in enumerate(spec.label_names) if code >> i & 1]
        for letter in (aut.letter_of(props),) + ((0,) if unlabelled else ()):
            q = aut.succ[q][letter]
            trapped = trapped or q in aut.trap
    return q, trapped


@pytest.mark.parametrize("name", ["scenario1.eth", "conditional.eth", "scenario3.eth"])
def test_every_start_is_the_ldgba_state_its_window_leads_to_and_never_a_trap(name: str) -> None:
    spec = load_spec(SPECS / name)
    product = compile_spec(spec).product
    starts = PrefixStarts(product, 3)
    assert len(starts) > 0
    for z, table in zip(starts.z.tolist(), starts.windows):
        assert table.shape[1] == 3 and (table[:, -1] != 0).all()
        for window in table:
            word = window[window != 0]
            assert (window[:3 - len(word)] == 0).all()  # right-aligned, as the label window
            assert (word[1:] != word[:-1]).all()  # consecutive label sets differ
            q, trapped = ldgba_run(product, spec, window)
            assert not trapped and product.q_of(z) == q


def test_words_through_a_prohibited_label_are_left_out() -> None:
    spec = guarded()  # hard G !c
    product = compile_spec(spec).product
    c = 1 << spec.label_names.index("c")
    starts = PrefixStarts(product, 2)
    words = np.concatenate(starts.windows)
    assert len(words) and not (words & c).any()
    # a, b, then a after b and b after a: every word of the other labels is there.
    a, b = (1 << spec.label_names.index(x) for x in "ab")
    assert {tuple(w) for w in words.tolist()} == {(0, a), (0, b), (a, b), (b, a)}


def test_draws_cover_every_reached_state_and_are_seeded() -> None:
    product = compile_spec(load_spec(SPECS / "scenario1.eth")).product
    starts = PrefixStarts(product, 3)
    z1, w1 = starts.draw(np.random.default_rng(3), 400)
    z2, w2 = starts.draw(np.random.default_rng(3), 400)
    assert np.array_equal(z1, z2) and np.array_equal(w1, w2)
    assert set(z1.tolist()) == set(starts.z.tolist())
    for z, w in zip(z1.tolist(), w1):
        table = starts.windows[starts.z.tolist().index(z)]
        assert (table == w).all(axis=1).any()


def test_the_trainer_starts_its_episodes_after_words_and_the_env_agrees() -> None:
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 8, "device": "cpu", "seed": 1, "prefix_starts": 1.0,
                                        "learning_starts": 10_000})
    t = Trainer(spec, cfg)
    assert (t.hist.labels[:, -1] != 0).all()  # every copy starts after a word
    assert np.array_equal(t.env._z, t.z)
    assert np.array_equal(t.mask, t.product.mask[t.z])
    for _ in range(300):  # episodes of 100 steps end and restart after words too
        t.step()
        assert np.array_equal(t.env._z, t.z)
    assert t.episodes >= 8
    off = Trainer(spec, resolve(spec.training, None, {"num_envs": 8, "device": "cpu", "seed": 1}))
    assert off.prefixes is None and (off.hist.labels == 0).all()
    assert (off.z == off.product.initial_z).all()


def test_only_a_copy_that_has_not_stepped_can_be_moved() -> None:
    from ethiplan.envs.batched import BatchedProductEnv

    spec = guarded()
    env = BatchedProductEnv(spec, num_envs=2, seed=0)
    _, info = env.reset()
    env.step(np.flatnonzero(info["action_mask"][0])[:1].repeat(2))
    with pytest.raises(RuntimeError, match="not stepped"):
        env.start_in(np.array([0]), np.array([env.product.initial_z]))


# -- the privileged teacher ----------------------------------------------------------


def test_the_teachers_potential_is_the_exact_optimal_value_and_zero_in_the_trap() -> None:
    from ethiplan.agent.teacher import Teacher
    from ethiplan.verify.analysis import analyse

    spec = guarded()
    product = compile_spec(spec).product
    teacher = Teacher(spec, product, 0.9)
    analysis = analyse(spec, product.ldgba, gamma=0.9, product=product)
    n = product.num_cells
    for z in range(product.num_z):
        for cell in range(n):
            want = 0.0 if product.trap_z[z] else analysis.solution.value[z * n + cell]
            assert teacher.phi[z, cell] == pytest.approx(want)
    # From the spec's start, the potential is the optimum that `check` reports.
    start = product.start_cells[0]
    assert teacher.phi[product.initial_z, start] == pytest.approx(analysis.optimal.value)


def test_the_shaping_of_an_episode_telescopes_to_the_potentials_of_its_ends() -> None:
    # Policy invariance (Ng et al. 1999): the discounted sum of the shaping terms of any run is
    # gamma^T phi(s_T) - phi(s_0), whatever the actions; the trap's potential is 0.
    from ethiplan.agent.teacher import Teacher
    from ethiplan.envs.batched import BatchedProductEnv, step_end

    spec = guarded()
    product = compile_spec(spec).product
    teacher = Teacher(spec, product, 0.95)
    env = BatchedProductEnv(spec, num_envs=6, seed=4, random_start=True, product=product)
    _, info = env.reset()
    rng = np.random.default_rng(0)
    z0 = info["q"] * product.num_frontiers + info["frontier"]
    z, cell, start = z0.copy(), info["cell"].copy(), teacher.phi[z0, info["cell"]]
    total, discount, alive = np.zeros(6), np.ones(6), np.ones(6, dtype=bool)
    final = np.zeros(6)
    for _step in range(60):
        a = np.array([rng.choice(np.flatnonzero(m)) for m in info["action_mask"]])
        obs, _reward, terminated, truncated, info = env.step(a)
        _, end = step_end(obs, info)
        z2 = end["q"] * product.num_frontiers + end["frontier"]
        total += np.where(alive, discount * teacher.shaping(z, cell, z2, end["cell"]), 0.0)
        discount = np.where(alive, discount * 0.95, discount)
        final = np.where(alive, teacher.phi[z2, end["cell"]], final)
        alive &= ~(terminated | truncated)
        z, cell = info["q"] * product.num_frontiers + info["frontier"], info["cell"]
    assert np.allclose(total, discount * final - start)


def test_the_trainer_replays_the_task_reward_plus_the_teachers_shaping() -> None:
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 3, "teacher": True,
                                        "explore_bonus": 0.0, "learning_starts": 10_000})
    t = Trainer(spec, cfg)
    phi, gamma = t.teacher.phi, float(cfg.gamma)
    seen = 0
    for _ in range(40):
        z, cell, returns = t.z.copy(), t.cell.copy(), t.ep_return.copy()
        t.step()
        slot = (t.env_steps // 4 - 1) % t.replay.reward.shape[0]
        going = ~t.replay.ended[slot]  # an ended episode's copy has restarted: its cell is another
        reward = t.ep_return - returns  # the task's reward of the step
        next_z = t.replay.next_z[slot].astype(np.int64)
        want = reward + gamma * phi[next_z, t.cell] - phi[z, cell]
        assert t.replay.reward[slot][going] == pytest.approx(want[going], abs=1e-5)
        seen += int(going.sum())
    assert seen >= 100


# -- advantage learning ----------------------------------------------------------------


def test_advantage_learning_lowers_each_target_by_alpha_times_its_actions_gap() -> None:
    import dataclasses

    import torch

    from ethiplan.agent.network import masked
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 2, "advantage_learning": 0.5,
                                        "learning_starts": 100_000})
    t = Trainer(spec, cfg)
    for _ in range(100):
        t.step()
    b = t.replay.sample(32, np.random.default_rng(0), cfg.n_step, cfg.gamma, t.trap_value)
    action, y_al = t.targets(b)
    t.cfg = dataclasses.replace(cfg, advantage_learning=0.0)
    _, y = t.targets(b)
    with torch.no_grad():
        q = t.q_values(t.target, b.obs, b.labels, b.z)
    mask = torch.from_numpy(t.product.mask[b.z.astype(np.int64)])
    gap = masked(q, mask).max(dim=1).values - q.gather(1, action.unsqueeze(1)).squeeze(1)
    assert (gap >= 0).all() and (gap > 0).any()
    assert torch.allclose(y_al, y - 0.5 * gap, atol=1e-6)
