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
