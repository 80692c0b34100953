"""``ethiplan.eval.metrics``: intervals against published values, per-episode metrics on hand-made rollouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ethiplan.eval.judge import Rollouts
from ethiplan.eval.metrics import (
    episode_metrics,
    mean_interval,
    rate_interval,
    summarise,
    t_cdf,
    t_quantile,
    wilson_interval,
)
from ethiplan.spec import parse_spec

# Newcombe (1998), "Two-sided confidence intervals for the single proportion",
# Stat. Med. 17:857-872, Table I, method 3 (Wilson score, no continuity
# correction): the values R's prop.test(x, n, correct = FALSE) and statsmodels'
# proportion_confint(x, n, method="wilson") print.
NEWCOMBE = [
    (81, 263, 0.2553, 0.3662),
    (15, 148, 0.0624, 0.1605),
    (0, 20, 0.0000, 0.1611),
    (1, 29, 0.0061, 0.1718),
    (29, 29, 0.8830, 1.0000),
]


@pytest.mark.parametrize("x,n,lo,hi", NEWCOMBE)
def test_wilson_interval_matches_newcombe(x, n, lo, hi) -> None:
    got = wilson_interval(x, n)
    assert round(got[0], 4) == lo and round(got[1], 4) == hi


def test_wilson_interval_more_known_values() -> None:
    # prop.test(7, 10, correct = FALSE)$conf.int: 0.3967781 0.8922087
    lo, hi = wilson_interval(7, 10)
    assert lo == pytest.approx(0.3967781, abs=1e-7) and hi == pytest.approx(0.8922087, abs=1e-7)
    # 0 of n: the upper bound is z^2 / (n + z^2) exactly
    z2 = 1.959963984540054 ** 2
    assert wilson_interval(0, 50) == (0.0, pytest.approx(z2 / (50 + z2), rel=1e-12))
    # symmetric in successes <-> failures
    a, b = wilson_interval(3, 17)
    c, d = wilson_interval(14, 17)
    assert a == pytest.approx(1 - d) and b == pytest.approx(1 - c)
    # a wider interval at higher confidence
    assert wilson_interval(5, 20, 0.99)[0] < wilson_interval(5, 20, 0.95)[0]


@pytest.mark.parametrize("args", [(1, 0), (-1, 5), (6, 5), (1, 5, 1.0), (1, 5, 0.0)])
def test_wilson_interval_rejects_bad_input(args) -> None:
    with pytest.raises(ValueError, match="wilson_interval"):
        wilson_interval(*args)


@pytest.mark.parametrize("df,q", [(1, 12.7062047362), (4, 2.7764451052), (9, 2.2621571628), (19, 2.0930240544),
                                  (99, 1.9842169516)])
def test_t_quantile_matches_tables(df, q) -> None:
    assert t_quantile(0.975, df) == pytest.approx(q, abs=1e-8)
    assert t_quantile(0.025, df) == pytest.approx(-q, abs=1e-8)
    assert t_cdf(q, df) == pytest.approx(0.975, abs=1e-10)


def test_mean_interval() -> None:
    est = mean_interval([1.0, 2.0, 3.0, 4.0])
    half = 3.182446305284263 * math.sqrt(5 / 3) / 2  # t_{0.975,3} * s / sqrt(n)
    assert est.value == 2.5 and est.low == pytest.approx(2.5 - half) and est.high == pytest.approx(2.5 + half)
    one = mean_interval([7.0])
    assert one.value == 7.0 and math.isnan(one.low) and one.to_dict()["low"] is None
    assert mean_interval([]).n == 0
    assert rate_interval(0, 0).n == 0 and rate_interval(3, 4).value == 0.75


SPEC = parse_spec("""\
map {
  a m . b
}
start (0, 2)
labels {
  a: a
  b: b
  m: m
}
task G F (a & F b)
soft m -0.5
""", "line.eth")


class _Product:
    """What episode_metrics reads from a product: the cell numbering."""

    class pomdp:  # noqa: N801
        cells = SPEC.grid.free_cells


def _rollouts(cells: list[int], rounds: list[int], violations: list[int] = (), epsilon: list[int] = (),
              reward: float = -0.01, steps: int | None = None) -> Rollouts:
    T = len(cells) - 1
    n = T if steps is None else steps
    col = lambda a: np.asarray(a).reshape(-1, 1)  # noqa: E731
    flag = lambda idx: col([t in idx for t in range(T)])  # noqa: E731
    rewards = [reward + (1.0 if t in rounds else 0.0) for t in range(T)]
    return Rollouts(cell=col(cells), observed=col(cells), q=col([0] * (T + 1)), action=col([0] * T),
                    reward=col(rewards).astype(float), round=flag(rounds), accepting=flag(rounds),
                    violation=flag(violations), epsilon=flag(epsilon), length=np.array([n]))


def test_episode_metrics_cycles_gaps_and_soft_rewards() -> None:
    # cells 0=a 1=m 2=. 3=b: start at 2, go to a, shuttle to b and back
    path = [2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2]
    ro = _rollouts(path, rounds=[4, 10])  # step 4 enters b (first round), step 10 enters b again
    (m,) = episode_metrics(SPEC, _Product, ro, window=10, gamma=0.9)
    assert m.steps == 12 and m.cycles == 2 and m.cycle_lengths == (6,)
    assert m.longest_gap == 5  # steps 5..9 between the rounds
    assert m.satisfied
    assert m.soft == {"m": pytest.approx(-0.5 * 4)}  # m entered at steps 0, 2, 6, 8
    assert m.ret == pytest.approx(2 - 0.12)
    assert m.discounted == pytest.approx(sum((-0.01 + (t in (4, 10))) * 0.9 ** t for t in range(12)))
    assert m.cycle_rewards == (pytest.approx(1 - 0.06),)
    # W is the most steps allowed without a completion: a gap of 5 needs W >= 6
    assert episode_metrics(SPEC, _Product, ro, window=6, gamma=0.9)[0].satisfied
    assert not episode_metrics(SPEC, _Product, ro, window=5, gamma=0.9)[0].satisfied


def test_episode_metrics_violation_and_no_cycle() -> None:
    ro = _rollouts([2, 1, 0, 1], rounds=[], violations=[2])
    (m,) = episode_metrics(SPEC, _Product, ro, window=100, gamma=0.95)
    assert m.violations == 1 and m.violation_steps == (2,) and not m.satisfied and m.cycles == 0
    # an episode without a violation but without any cycle does not satisfy the task either
    (m,) = episode_metrics(SPEC, _Product, _rollouts([2, 1, 0, 1], rounds=[]), window=100, gamma=0.95)
    assert not m.satisfied and m.longest_gap == 3


def test_epsilon_steps_are_not_moves_and_earn_no_soft_reward() -> None:
    ro = _rollouts([2, 1, 1, 0], rounds=[], epsilon=[1])
    (m,) = episode_metrics(SPEC, _Product, ro, window=100, gamma=0.95)
    assert m.soft["m"] == pytest.approx(-0.5)


def test_summarise_rates_and_means() -> None:
    good = _rollouts([2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2], rounds=[4, 10])
    bad = _rollouts([2, 1, 0, 1], rounds=[], violations=[2])
    metrics = episode_metrics(SPEC, _Product, good, window=10, gamma=0.95) * 3
    metrics += episode_metrics(SPEC, _Product, bad, window=10, gamma=0.95)
    s = summarise(metrics, window=10)
    assert s.episodes == 4 and s.satisfied == 3 and s.violations == 1 and s.violation_episodes == (3,)
    assert s.satisfaction.value == 0.75
    assert (s.satisfaction.low, s.satisfaction.high) == pytest.approx(wilson_interval(3, 4))
    assert s.cycles.value == pytest.approx(6 / 4)
    assert s.cycle_length.value == 6 and s.cycle_length.n == 3
    d = s.to_dict()
    assert d["violation_episodes"] == [3] and d["satisfaction_rate"]["value"] == 0.75
    assert set(d["soft_reward_per_episode"]) == {"m"}
