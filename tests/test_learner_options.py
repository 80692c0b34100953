"""The learner's options off by default: starts after a word of labels, the privileged teacher, advantage learning,
prioritized replay, self-imitation."""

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


def collected_trainer(**options):
    """A trainer on the guarded spec after 100 steps of its 4 copies, no update yet, with ``options``."""
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 2, "learning_starts": 100_000,
                                        **options})
    t = Trainer(spec, cfg)
    for _ in range(100):
        t.step()
    return t


def test_advantage_learning_lowers_each_target_by_alpha_times_its_actions_gap() -> None:
    import dataclasses

    import torch

    from ethiplan.agent.network import masked

    t = collected_trainer(advantage_learning=0.5)
    cfg = t.cfg
    b = t.replay.sample(32, np.random.default_rng(0), cfg.n_step, cfg.gamma, t.trap_value)
    action, y_al = t.targets(b)
    t.cfg = dataclasses.replace(cfg, advantage_learning=0.0)
    _, y = t.targets(b)
    with torch.no_grad():
        q = t.q_values(t.target, b.obs, b.labels, b.z)
    # On a spec's product the valid actions are a function of the automaton part: an oracle for the replay's.
    mask = torch.from_numpy(t.product.mask[b.z.astype(np.int64)])
    assert (b.mask == mask.numpy()).all()
    gap = masked(q, mask).max(dim=1).values - q.gather(1, action.unsqueeze(1)).squeeze(1)
    assert (gap >= 0).all() and (gap > 0).any()
    assert torch.allclose(y_al, y - 0.5 * gap, atol=1e-6)
    # advantage_from_clean: plain targets until an evaluation was clean, the same gap term after.
    t.cfg = dataclasses.replace(cfg, advantage_from_clean=True)
    t.found_clean_policy = False
    assert torch.equal(t.targets(b)[1], y)
    t.found_clean_policy = True
    assert torch.allclose(t.targets(b)[1], y_al, atol=1e-6)


def test_prioritized_updates_weight_the_loss_and_give_the_sampled_steps_their_td_errors() -> None:
    import copy

    import torch
    import torch.nn.functional as F

    from ethiplan.agent.train import PRIORITY_FLOOR

    t = collected_trainer(prioritized_replay=0.6)
    cfg = t.cfg
    held = t.replay.priority[:100]
    assert t.updates == 0 and (held == 1.0).all()  # nothing replayed yet: every step at the first priority
    beta = 0.4 + 0.6 * t.env_steps / cfg.budget_steps
    # The batch the update will draw (the same generator state), and its errors before the step.
    b = t.replay.sample(cfg.batch, copy.deepcopy(t.rng), cfg.n_step, cfg.gamma, t.trap_value, beta=beta)
    action, y = t.targets(b)
    with torch.no_grad():
        q = t.q_values(t.net, b.obs, b.labels, b.z).gather(1, action.unsqueeze(1)).squeeze(1)
    loss = (torch.from_numpy(b.weights).float() * F.smooth_l1_loss(q, y, reduction="none")).mean()
    t.update()
    assert t.last_loss == pytest.approx(float(loss), rel=1e-5)
    want = (np.abs((q - y).numpy().astype(np.float64)) + PRIORITY_FLOOR) ** 0.6
    assert np.allclose(t.replay.priority[b.slots], want, rtol=1e-5)
    untouched = np.ones(held.shape, bool)
    untouched[b.slots] = False
    assert (held[untouched] == 1.0).all()


# -- self-imitation -----------------------------------------------------------------


def test_the_replay_writes_each_ended_episodes_discounted_returns_and_leaves_running_ones_unknown() -> None:
    from ethiplan.agent.replay import Replay

    T, N, g = 6, 2, 0.9
    r = Replay(T * N, N, p=1, k=1, num_actions=2, returns=True)
    rewards = np.array([[1.0, -1.0], [2.0, 0.5], [3.0, 0.25], [4.0, 1.0], [5.0, 2.0], [6.0, 3.0],
                        [7.0, 4.0], [8.0, 5.0]])
    for t, rew in enumerate(rewards):
        r.add(np.zeros((N, 1)), np.zeros((N, 1)), np.zeros(N), np.zeros(N), rew + 10.0, np.zeros(N, bool),
              np.zeros(N, bool), np.zeros((N, 1)), np.zeros((N, 1)), np.zeros(N), np.ones((N, 2), bool),
              task_reward=rew)
        if t == 2:  # copy 1's episode of steps 0-2 ends, with the value 7 after it
            r.close_episodes(np.array([1]), np.array([0]), np.array([7.0]), g)
    # copy 0's episode of 8 steps is longer than the ring of 6: its last 6 steps get returns
    r.close_episodes(np.array([0]), np.array([0]), np.array([-2.0]), g)
    for t in range(2, 8):
        want = sum(g ** (j - t) * rewards[j, 0] for j in range(t, 8)) + g ** (8 - t) * -2.0
        assert r.earned[t % T, 0] == pytest.approx(want)
    for t in range(3, 8):  # copy 1's second episode is still running
        assert r.earned[t % T, 1] == -np.inf
    r2 = Replay(T * N, N, p=1, k=1, num_actions=2, returns=True)
    for t, rew in enumerate(rewards[:3]):
        r2.add(np.zeros((N, 1)), np.zeros((N, 1)), np.zeros(N), np.zeros(N), rew, np.zeros(N, bool),
               np.zeros(N, bool), np.zeros((N, 1)), np.zeros((N, 1)), np.zeros(N), np.ones((N, 2), bool))
    r2.close_episodes(np.array([1]), np.array([0]), np.array([7.0]), g)
    assert r2.earned[:3, 1] == pytest.approx([-1 + g * 0.5 + g**2 * 0.25 + g**3 * 7, 0.5 + g * 0.25 + g**2 * 7,
                                              0.25 + g * 7])
    assert Replay(T * N, N, p=1, k=1, num_actions=2).earned is None  # kept only when asked for


def test_the_trainer_keeps_the_task_return_each_training_episode_earned_after_each_step() -> None:
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 5, "self_imitation": 1.0,
                                        "steps": 30, "learning_starts": 10_000, "explore_bonus": 0.1})
    t = Trainer(spec, cfg)
    gamma, trap = float(cfg.gamma), t.trap_value
    rewards = [[] for _ in range(4)]  # each copy's rewards in its running episode, with their slots
    checked = 0
    for _ in range(200):
        before = t.ep_return.copy()
        rows = t.step()
        slot = (t.replay.written - 1) % t.replay.T
        reward = t.ep_return - before
        for row in rows:  # an ended episode's ep_return was reset: its reward is its return's rest
            e = row["env"]
            reward[e] = row["return"] - sum(x for x, _ in rewards[e])
        for e in range(4):
            rewards[e].append((reward[e], slot))
        for row in rows:
            e = row["env"]
            trapped = row["violations"] > 0
            tail = trap if trapped or row["length"] == 30 else 0.0
            steps = rewards[e]
            for i, (_, s) in enumerate(steps):
                want = sum(gamma ** (j - i) * x for j, (x, _) in enumerate(steps) if j >= i)
                want += gamma ** (len(steps) - i) * tail
                assert t.replay.earned[s, e] == pytest.approx(want, abs=1e-4)
                checked += 1
            rewards[e] = []
    assert checked >= 150
    # the replayed reward carries the exploration bonus; the returns are the task's alone
    assert (t.replay.reward[:t.replay.written] > t.replay.task_reward[:t.replay.written]).any()


def test_a_run_resumed_with_self_imitation_from_a_checkpoint_without_it_starts_with_unknown_returns() -> None:
    from ethiplan.agent.train import Trainer

    spec = guarded()
    opts = {"num_envs": 2, "device": "cpu", "seed": 1, "steps": 20, "learning_starts": 50}
    t = Trainer(spec, resolve(spec.training, None, {**opts, "self_imitation": 0.0}))
    for _ in range(60):
        t.step()
    resumed = Trainer(spec, resolve(spec.training, None, {**opts, "self_imitation": 1.0}))
    resumed.load_state_dict(t.state_dict())
    assert resumed.replay.written == t.replay.written
    assert (resumed.replay.earned == -np.inf).all()
    for _ in range(40):  # its episodes end and get returns; the updates take the term
        resumed.step()
    assert np.isfinite(resumed.replay.earned).any()


def test_the_self_imitation_term_pulls_q_up_to_a_higher_earned_return_and_never_down_once_a_policy_is_clean() -> None:
    import copy
    import dataclasses

    import torch
    import torch.nn.functional as F

    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 4, "self_imitation": 2.0,
                                        "steps": 20, "learning_starts": 100_000})
    t = Trainer(spec, cfg)
    for _ in range(60):
        t.step()
    M = cfg.batch  # the batch an update takes
    snapshot = copy.deepcopy(t.state_dict())  # state_dict tensors alias the live weights
    b = t.replay.sample(M, np.random.default_rng(0), cfg.n_step, cfg.gamma, t.trap_value)
    with torch.no_grad():
        q = t.q_values(t.net, b.obs, b.labels, b.z).gather(1, t._t(b.action).unsqueeze(1)).squeeze(1)
        _, y = t.targets(b)
    td = float(F.smooth_l1_loss(q, y))
    earned = q.numpy() + np.where(np.arange(M) % 2 == 0, 0.5, -0.5)  # half above Q, half below
    earned[:4] = -np.inf  # episodes still running
    above = np.maximum(earned - q.numpy(), 0.0)
    want = td + 2.0 * float(F.smooth_l1_loss(torch.from_numpy(above), torch.zeros(M)))
    t.replay.sample = lambda *args, **kwargs: dataclasses.replace(b, earned=earned.astype(np.float32))
    assert not t.found_clean_policy  # no evaluation yet: the TD loss alone
    assert t.update() == pytest.approx(td, rel=1e-5)
    t.load_state_dict(snapshot)
    t.replay.sample = lambda *args, **kwargs: dataclasses.replace(b, earned=earned.astype(np.float32))
    t.found_clean_policy = True  # as the evaluation callback says after a clean evaluation
    assert t.update() == pytest.approx(want, rel=1e-5)
    unknown = np.full(M, -np.inf, dtype=np.float32)
    with torch.no_grad():  # after that update: the TD loss alone where no return is known
        q = t.q_values(t.net, b.obs, b.labels, b.z).gather(1, t._t(b.action).unsqueeze(1)).squeeze(1)
        _, y = t.targets(b)
    t.replay.sample = lambda *args, **kwargs: dataclasses.replace(b, earned=unknown)
    assert t.update() == pytest.approx(float(F.smooth_l1_loss(q, y)), rel=1e-5)


def test_the_evaluations_open_the_self_imitation_term_at_the_first_clean_one_and_a_resume_keeps_it(
        tmp_path: Path, monkeypatch) -> None:
    from types import SimpleNamespace

    from agent_fixtures import corridor
    from ethiplan.agent.checkpoint import RunFolder
    from ethiplan.eval.callback import EvalCallback
    from ethiplan.pipeline import train_spec

    script = [  # the second satisfies the task with a violation, the third is the first clean one
        {"satisfaction_rate": 0.0, "violation_free_rate": 1.0},
        {"satisfaction_rate": 1.0, "violation_free_rate": 0.9},
        {"satisfaction_rate": 1.0, "violation_free_rate": 1.0},
        {"satisfaction_rate": 0.5, "violation_free_rate": 1.0},
    ]
    seen: list[bool] = []

    def scripted_evaluate(self, trainer, *, seed, weights=None, net=None, episodes=None, steps=None):
        seen.append(trainer.found_clean_policy)  # before this evaluation is recorded
        rates = {**script[len(seen) - 1], "success_rate": 0.0, "violations": 0, "mean_return": 0.0,
                 "mean_discounted_return": 0.0, "mean_cycle_length": 8.0}
        return SimpleNamespace(summary=SimpleNamespace(rates=lambda: rates)), None

    monkeypatch.setattr(EvalCallback, "evaluate", scripted_evaluate)
    spec = corridor()
    cfg = resolve(spec.training, None, {"num_envs": 4, "learning_starts": 100, "eval_every": 200, "eval_average": 0,
                                        "max_env_steps": 800, "device": "cpu", "seed": 0, "eval_confirm": 0,
                                        "self_imitation": 1.0, "checkpoint_every": 200, "eval_audit": 0})
    folder = RunFolder(tmp_path / "run")
    folder.create(spec.source, "{}\n")
    run = train_spec(spec, cfg, folder=folder)
    folder.close()
    assert seen == [False, False, False, True]
    assert run.trainer.found_clean_policy
    from ethiplan.agent.train import Trainer

    resumed = Trainer(spec, cfg)
    resumed.load_state_dict(run.trainer.state_dict())
    assert not resumed.found_clean_policy
    EvalCallback(spec, resumed.product, run.evaluation.reference, cfg).on_training_start(resumed)
    assert resumed.found_clean_policy


# -- the exploration bonus until the first clean evaluation --------------------------------


def test_a_sample_without_the_bonus_sums_the_rewards_less_it_where_the_replayed_sample_sums_both() -> None:
    from ethiplan.agent.replay import Replay

    T, N, g, n = 8, 2, 0.9, 3
    r = Replay(T * N, N, p=1, k=1, num_actions=2, bonus_apart=True)
    rng = np.random.default_rng(3)
    base = rng.normal(size=(T, N))
    bonus = rng.uniform(0.1, 1.0, size=(T, N))
    ended = rng.random((T, N)) < 0.3
    for t in range(T):
        r.add(np.zeros((N, 1)), np.zeros((N, 1)), np.zeros(N), np.zeros(N), base[t] + bonus[t], np.zeros(N, bool),
              ended[t], np.zeros((N, 1)), np.zeros((N, 1)), np.zeros(N), np.ones((N, 2), bool),
              without_bonus=base[t])
    both = r.sample(64, np.random.default_rng(0), n, g)
    alone = r.sample(64, np.random.default_rng(0), n, g, without_bonus=True)
    assert np.array_equal(both.discount, alone.discount) and np.array_equal(both.action, alone.action)
    # The same windows, so the difference is the discounted bonus over the steps each sample folds in:
    # recomputed here from the sampled starts (the same generator draws), an independent walk.
    draws = np.random.default_rng(0)
    starts, cols = draws.integers(0, T - n + 1, size=64), draws.integers(0, N, size=64)
    for i, (t, e) in enumerate(zip(starts, cols)):
        want_base = want_bonus = 0.0
        for j in range(n):
            want_base += g ** j * base[t + j, e]
            want_bonus += g ** j * bonus[t + j, e]
            if ended[t + j, e]:
                break
        assert alone.ret[i] == pytest.approx(want_base, abs=1e-5)
        assert both.ret[i] - alone.ret[i] == pytest.approx(want_bonus, abs=1e-5)
    with pytest.raises(ValueError, match="bonus_apart"):
        Replay(T * N, N, p=1, k=1, num_actions=2).sample(4, np.random.default_rng(0), n, g, without_bonus=True)
    # a checkpoint of a ring that kept no bonus apart: its steps keep what they were replayed with
    plain = Replay(T * N, N, p=1, k=1, num_actions=2)
    plain.load_state_dict(r.state_dict())
    again = Replay(T * N, N, p=1, k=1, num_actions=2, bonus_apart=True)
    again.load_state_dict(plain.state_dict())
    assert np.array_equal(again.without_bonus, r.reward)


@pytest.mark.parametrize("until_clean", [False, True])
def test_the_updates_replay_the_bonus_until_a_policy_is_clean_and_then_the_rewards_without_it(
        until_clean: bool, monkeypatch) -> None:
    from ethiplan.agent.replay import Replay
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 4, "learning_starts": 40,
                                        "explore_bonus": 0.1, "explore_until_clean": until_clean,
                                        "explore_clean_after": 0.0})
    t = Trainer(spec, cfg)
    assert (t.replay.without_bonus is not None) == until_clean  # kept only where a sample needs it
    asked: list[bool] = []
    sample = Replay.sample

    def spy(self, *args, without_bonus=False, **kwargs):
        asked.append(without_bonus)
        return sample(self, *args, without_bonus=without_bonus, **kwargs)

    monkeypatch.setattr(Replay, "sample", spy)
    for _ in range(20):
        t.step()
    assert asked and not any(asked)
    t.found_clean_policy = True
    del asked[:]
    for _ in range(20):
        t.step()
    assert asked and all(a == until_clean for a in asked)
    if until_clean:  # the replay keeps both: the reward as paid, and the task's without the bonus
        written = t.replay.written
        assert np.array_equal(t.replay.without_bonus[:written], t.replay.task_reward[:written])
        assert (t.replay.reward[:written] > t.replay.without_bonus[:written]).all()


def test_explore_clean_after_keeps_the_bonus_until_its_share_of_the_budget_has_passed(monkeypatch) -> None:
    from ethiplan.agent.replay import Replay
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 4, "learning_starts": 40,
                                        "explore_bonus": 0.1, "explore_until_clean": True,
                                        "explore_clean_after": 0.5, "max_env_steps": 400})
    t = Trainer(spec, cfg)
    t.found_clean_policy = True
    asked: list[tuple[int, bool]] = []
    sample = Replay.sample

    def spy(self, *args, without_bonus=False, **kwargs):
        asked.append((t.env_steps, without_bonus))
        return sample(self, *args, without_bonus=without_bonus, **kwargs)

    monkeypatch.setattr(Replay, "sample", spy)
    while t.env_steps < 300:
        t.step()
    assert {w for s, w in asked if s < 200} == {False} and {w for s, w in asked if s >= 200} == {True}


def test_without_a_bonus_the_replay_keeps_no_bonus_free_rewards() -> None:
    from ethiplan.agent.train import Trainer

    spec = guarded()
    opts = {"num_envs": 4, "device": "cpu", "seed": 4, "explore_until_clean": True}
    assert Trainer(spec, resolve(spec.training, None, {**opts, "explore_bonus": 0.1})).replay.without_bonus is not None
    t = Trainer(spec, resolve(spec.training, None, {**opts, "explore_bonus": 0.0, "learning_starts": 40,
                                                   "explore_clean_after": 0.0}))
    assert t.replay.without_bonus is None and "without_bonus" not in t.replay.fields
    t.found_clean_policy = True
    while t.env_steps < 100:
        t.step()  # updates past the drop sample the replayed rewards, which have no bonus to drop
    assert t.updates > 0


def test_without_the_bonus_the_teachers_shaping_stays_in_the_replayed_reward() -> None:
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 6, "learning_starts": 10_000,
                                        "explore_bonus": 0.1, "explore_until_clean": True, "teacher": True})
    t = Trainer(spec, cfg)
    for _ in range(30):
        t.step()
    written = t.replay.written
    shaping = t.replay.without_bonus[:written] - t.replay.task_reward[:written]
    assert (np.abs(shaping) > 1e-6).any()  # the shaping is kept apart from the task reward
    bonus = t.replay.reward[:written] - t.replay.without_bonus[:written]
    assert (bonus > 0).all()  # and every step's bonus apart from both


def test_the_teachers_actions_earn_the_exact_optimum_from_the_start() -> None:
    # The actions the margin loss teaches, played from the spec's start on the product env, earn the
    # optimal discounted value that the model check reports.
    from ethiplan.agent.teacher import Teacher
    from ethiplan.envs.batched import BatchedProductEnv
    from ethiplan.verify.analysis import analyse

    spec = guarded()
    product = compile_spec(spec).product
    gamma = 0.9
    teacher = Teacher(spec, product, gamma)
    env = BatchedProductEnv(spec, num_envs=1, seed=1, random_start=False, steps=400, product=product)
    _, info = env.reset()
    total, discount = 0.0, 1.0
    for _step in range(300):
        a = teacher.actions(info["q"] * product.num_frontiers + info["frontier"], info["cell"])
        assert a[0] >= 0 and info["action_mask"][0, a[0]]
        _, reward, terminated, truncated, info = env.step(a)
        assert not (terminated | truncated).any()
        total += discount * float(reward[0])
        discount *= gamma
    assert total == pytest.approx(analyse(spec, product.ldgba, gamma=gamma, product=product).optimal.value, abs=1e-6)
    assert (teacher.actions(np.flatnonzero(product.trap_z), np.zeros(int(product.trap_z.sum()), dtype=int)) == -1).all()


def test_the_margin_loss_is_the_dqfd_hinge_over_the_valid_actions() -> None:
    import torch

    from ethiplan.agent.train import Trainer

    spec = guarded()
    t = Trainer(spec, resolve(spec.training, None, {"num_envs": 2, "device": "cpu", "teacher_margin": 0.25}))
    q = torch.tensor([[1.0, 0.5, 0.9, 3.0], [0.2, 1.0, 0.0, 0.0], [5.0, 0.0, 0.0, 0.0]])
    mask = np.array([[True, True, True, False], [True, True, True, True], [True, True, True, True]])
    mask = torch.from_numpy(mask)
    loss = t._margin_loss(q, torch.tensor([1, 1, -1]), mask)
    # Row 0: max(1 + m, 0.5, 0.9 + m) - 0.5 (action 3 is masked); row 1: a* leads by more than m;
    # row 2 names no action.
    assert float(loss) == pytest.approx((1.25 - 0.5 + 0.0) / 2)
    assert float(t._margin_loss(q, torch.tensor([-1, -1, -1]), mask)) == 0.0
    # An action the mask forbids (a shield's) is taught nothing.
    assert float(t._margin_loss(q, torch.tensor([3, -1, -1]), mask)) == 0.0


def test_the_margin_loss_teaches_the_greedy_policy_the_optimums_actions() -> None:
    import torch

    from ethiplan.agent.network import greedy
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 4, "device": "cpu", "seed": 3, "teacher_margin": 0.5,
                                        "learning_starts": 200, "replay_size": 20_000})
    t = Trainer(spec, cfg)

    def agreement() -> float:
        b = t.replay.sample(512, np.random.default_rng(0), cfg.n_step, cfg.gamma, t.trap_value)
        with torch.no_grad():
            a = greedy(t.q_values(t.net, b.obs, b.labels, b.z), torch.from_numpy(b.mask)).numpy()
        named = b.expert >= 0
        assert named.mean() > 0.9
        return float((a[named] == b.expert[named]).mean())

    while t.env_steps < 200:
        t.step()
    before = agreement()
    while t.env_steps < 3000:
        t.step()
    assert before < 0.6 and agreement() >= 0.9
