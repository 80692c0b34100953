"""The count-based exploration bonus: counts of views, their bonus, and what it touches."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.agent.explore import VisitCounts


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 3)), min_size=1, max_size=60),
       st.floats(0.01, 1.0))
def test_the_bonus_is_beta_over_the_root_of_the_visits_of_each_view(views, beta) -> None:
    counts = VisitCounts(beta)
    seen: dict[tuple, int] = {}
    for cell, label in views:
        bonus = counts.bonus(np.array([cell], dtype=np.int64), np.array([[0, 0, label]], dtype=np.int64))
        seen[(cell, label)] = seen.get((cell, label), 0) + 1
        assert bonus[0] == pytest.approx(beta / np.sqrt(seen[(cell, label)]))
    assert len(counts.counts) == len(seen)


def test_copies_in_one_step_count_one_after_another() -> None:
    counts = VisitCounts(1.0)
    obs = np.array([3, 3, 4])
    labels = np.zeros((3, 2), dtype=np.int64)
    assert counts.bonus(obs, labels) == pytest.approx([1.0, 1 / np.sqrt(2), 1.0])


def test_label_windows_are_part_of_the_view() -> None:
    counts = VisitCounts(1.0)
    obs = np.array([7, 7])
    labels = np.array([[0, 1], [1, 0]])
    assert counts.bonus(obs, labels) == pytest.approx([1.0, 1.0])


def test_keys_do_not_depend_on_the_process_and_the_state_round_trips() -> None:
    # CRC-32, not hash(): the same views give the same keys in another process (a resume).
    obs = np.array([[0.5, 1.0], [0.0, 0.0]], dtype=np.float32)
    labels = np.array([[1, 2, 3], [0, 0, 0]])
    code = ("import numpy as np; from ethiplan.agent.explore import VisitCounts; "
            "print(VisitCounts.keys(np.array([[0.5, 1.0], [0.0, 0.0]], dtype=np.float32), "
            "np.array([[1, 2, 3], [0, 0, 0]])))")
    printed = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                              env={**os.environ, "PYTHONHASHSEED": str(salt)}).stdout.strip() for salt in (1, 2)}
    assert printed == {str(VisitCounts.keys(obs, labels))}
    counts = VisitCounts(0.1)
    counts.bonus(obs, labels)
    counts.bonus(obs, labels)
    restored = VisitCounts(0.1)
    restored.load_state_dict(counts.state_dict())
    assert restored.counts == counts.counts
    assert restored.bonus(obs, labels) == pytest.approx(counts.bonus(obs, labels))


@pytest.mark.parametrize("accept", [1.0, 4.0])
def test_the_bonus_reaches_the_replay_only(accept) -> None:
    from agent_fixtures import CORRIDOR, corridor

    from ethiplan.agent.train import Trainer
    from ethiplan.spec.options import resolve

    spec = corridor(CORRIDOR.replace("accept 1.0", f"accept {accept}"))
    assert spec.rewards.accept == accept
    rows = {}
    for beta in (0.0, 0.5):
        cfg = resolve(spec.training, None, {"num_envs": 2, "device": "cpu", "explore_bonus": beta,
                                            "learning_starts": 10_000, "steps": 8})
        t = Trainer(spec, cfg)
        for _ in range(40):
            t.step()
        rows[beta] = (t.replay.reward[:40].copy(), [r["return"] for r in t.metrics])
    # Without updates the two runs take the same actions: the same episodes, returns and env rewards,
    # and the replay's rewards differ by the bonus, which is positive.
    (plain, plain_returns), (bonus, bonus_returns) = rows[0.0], rows[0.5]
    assert plain_returns == bonus_returns and plain_returns
    # The bonus is a fraction of the acceptance reward: beta x accept for a first visit.
    first = 0.5 * abs(spec.rewards.accept)
    extra = bonus - plain
    assert (extra > 0).all() and (extra <= first + 1e-5).all()
    assert extra.max() == pytest.approx(first, rel=1e-5)
    assert extra.min() < first  # views seen again pay less


# -- temporally extended epsilon-greedy ---------------------------------------

def _excursions(mu: float, cap: int, steps: int, copies: int = 64) -> np.ndarray:
    """The lengths of the excursions started with epsilon 1 on a mask where every action is valid."""
    from ethiplan.agent.explore import RepeatedMoves

    rng = np.random.default_rng(5)
    moves = RepeatedMoves(copies, mu, cap)
    mask = np.ones((copies, 4), dtype=bool)
    warmup = np.zeros(copies, dtype=bool)
    lengths, before = [], np.zeros(copies, dtype=np.int64)
    for _ in range(steps):
        explore, _ = moves.choose(rng.integers(0, 4, copies), warmup, mask, 1.0, rng)
        assert explore.all()
        started = before == 0  # the copy's excursion ended last step: this step starts one
        lengths.extend((moves.left[started] + 1).tolist())
        before = moves.left.copy()
    return np.asarray(lengths)


@pytest.mark.parametrize("mu", [2.0, 3.0])
def test_excursions_last_a_zeta_distributed_number_of_steps_capped(mu) -> None:
    def zeta(s: float) -> float:  # Riemann's zeta: a partial sum and the integral of its tail
        k = np.arange(1, 100_001, dtype=np.float64)
        return float(np.sum(k ** -s) + 100_000.5 ** (1 - s) / (s - 1))

    cap = 6
    lengths = _excursions(mu, cap, 3_000)
    assert lengths.min() == 1 and lengths.max() == cap
    n = len(lengths)
    for k in range(1, cap):
        p = k ** -mu / zeta(mu)
        share = np.mean(lengths == k)
        assert abs(share - p) < 5 * np.sqrt(p * (1 - p) / n), (k, share, p)
    tail = 1 - sum(k ** -mu / zeta(mu) for k in range(1, cap))
    assert abs(np.mean(lengths == cap) - tail) < 5 * np.sqrt(tail * (1 - tail) / n)


def test_an_excursion_repeats_its_move_until_it_is_invalid_or_the_episode_ends() -> None:
    from ethiplan.agent.explore import RepeatedMoves

    rng = np.random.default_rng(0)
    moves = RepeatedMoves(1, 2.0, 10)
    mask = np.ones((1, 5), dtype=bool)
    no = np.zeros(1, dtype=bool)
    moves.choose(np.array([2]), no, mask, 1.0, rng)
    moves.left[:] = 3  # a long excursion of move 2
    for _ in range(2):
        explore, action = moves.choose(np.array([0]), no, mask, 0.0, rng)
        assert explore[0] and action[0] == 2
    blocked = mask.copy()
    blocked[0, 2] = False  # move 2 is no longer valid: the excursion ends, epsilon 0 acts greedily
    explore, action = moves.choose(np.array([1]), no, blocked, 0.0, rng)
    assert not explore[0] and moves.left[0] == 0
    moves.choose(np.array([3]), no, mask, 1.0, rng)
    moves.left[:] = 3
    moves.end(np.array([0]))
    explore, _ = moves.choose(np.array([1]), no, mask, 0.0, rng)
    assert not explore[0]


def test_warmup_steps_and_epsilon_jumps_start_no_excursion() -> None:
    from ethiplan.agent.explore import RepeatedMoves

    rng = np.random.default_rng(1)
    moves = RepeatedMoves(200, 1.5, 50, num_moves=4)
    mask = np.ones((200, 6), dtype=bool)
    rand = np.tile(np.arange(6), 34)[:200]
    explore, action = moves.choose(rand, np.ones(200, dtype=bool), mask, 1.0, rng)
    assert explore.all() and (action == rand).all() and (moves.left == 0).all()
    moves.choose(rand, np.zeros(200, dtype=bool), mask, 1.0, rng)
    assert (moves.left[rand >= 4] == 0).all()  # a jump is taken once
    assert (moves.left[rand < 4] > 0).any()


def test_explore_repeat_must_be_a_zeta_exponent() -> None:
    from ethiplan.errors import ConfigError
    from ethiplan.spec.options import resolve

    from agent_fixtures import corridor

    with pytest.raises(ConfigError, match="explore_repeat"):
        resolve(corridor().training, None, {"explore_repeat": 0.5})


def test_the_trainer_repeats_moves_up_to_the_maps_longer_side() -> None:
    from agent_fixtures import corridor

    from ethiplan.agent.train import Trainer
    from ethiplan.spec.options import resolve

    spec = corridor()
    runs = {}
    for mu in (0.0, 2.0):
        cfg = resolve(spec.training, None, {"num_envs": 8, "device": "cpu", "explore_repeat": mu, "seed": 3,
                                            "learning_starts": 10_000, "epsilon_decay_steps": 100_000})
        t = Trainer(spec, cfg)
        if mu:
            assert (t.repeats.cap, t.repeats.num_moves) == (5, 4)  # a 1 x 5 map, 4 moves
        actions = []
        for _ in range(300):
            before = t.elapsed.copy()
            t.step()
            taken = t.replay.action[(t.replay.written - 1) % t.replay.T].astype(np.int64)
            actions.append(np.where(before >= cfg.obs_history, taken, -1))  # -1: a random warm-up step
        a = np.asarray(actions)
        runs[mu] = np.mean(a[1:][a[1:] >= 0] == a[:-1][a[1:] >= 0])  # share of steps repeating the last one
    assert runs[2.0] > runs[0.0] + 0.15, runs


# -- Boltzmann exploration ----------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=6), st.floats(0.005, 0.5), st.integers(0, 2**31))
def test_boltzmann_draws_follow_the_softmax_of_the_valid_actions(q, temperature, seed) -> None:
    import torch

    from ethiplan.agent.explore import boltzmann_scores
    from ethiplan.agent.network import greedy

    q = np.asarray(q)
    mask = np.ones(len(q), dtype=bool)
    mask[seed % len(q)] = False  # one invalid action, wherever it stands
    rows = 20_000
    scores = boltzmann_scores(torch.from_numpy(np.tile(q, (rows, 1))), temperature, np.random.default_rng(seed))
    actions = greedy(scores, torch.from_numpy(np.tile(mask, (rows, 1)))).numpy()
    assert mask[actions].all()
    p = np.where(mask, np.exp((q - q[mask].max()) / temperature), 0.0)
    p /= p.sum()
    seen = np.bincount(actions, minlength=len(q)) / rows
    # 5 standard errors of a frequency of 20,000 draws.
    assert np.all(np.abs(seen - p) <= 5 * np.sqrt(p * (1 - p) / rows) + 1e-9), (seen, p)


def test_boltzmann_needs_a_positive_temperature() -> None:
    import torch

    from ethiplan.agent.explore import boltzmann_scores

    with pytest.raises(ValueError, match="temperature"):
        boltzmann_scores(torch.zeros((1, 2)), 0.0, np.random.default_rng(0))


def test_the_trainer_acts_by_the_softmax_of_q_only_with_a_temperature() -> None:
    import torch
    from agent_fixtures import corridor

    from ethiplan.agent.train import Trainer
    from ethiplan.spec.options import resolve

    spec = corridor()
    picks = {}
    for temperature in (0.0, 0.05):
        cfg = resolve(spec.training, None, {"num_envs": 64, "device": "cpu", "explore_temperature": temperature,
                                            "epsilon_start": 0.0, "epsilon_end": 0.0, "seed": 1})
        t = Trainer(spec, cfg)
        t.elapsed[:] = cfg.obs_history  # past the random first steps
        q = torch.tensor([[0.0, 0.02, 0.01, -1.0]]).repeat(cfg.num_envs, 1)
        t.q_values = lambda net, obs, labels, z: q
        t.mask = np.ones((cfg.num_envs, 4), dtype=bool)
        picks[temperature] = np.concatenate([t.act() for _ in range(20)])
    assert (picks[0.0] == 1).all()  # greedy
    share = np.bincount(picks[0.05], minlength=4) / picks[0.05].size
    expected = np.exp(np.array([0.0, 0.02, 0.01, -1.0]) / 0.05)
    expected /= expected.sum()  # the corridor's acceptance reward is 1
    assert np.abs(share - expected).max() < 0.05, (share, expected)
