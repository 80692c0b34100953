"""Metrics of greedy rollouts, with their uncertainty (``ethiplan eval``).

:func:`episode_metrics` reads one :class:`~ethiplan.eval.judge.Rollouts` batch
and returns an :class:`EpisodeMetrics` per episode; :func:`summarise` turns
them into the figures ``ethiplan eval`` reports, each with an interval:

* a *cycle* is one completed round of the accepting frontier of the LDGBA
  (``Rollouts.round``); with one acceptance set, one accepting visit;
* an episode *keeps satisfying the task* when it never breaks a hard norm,
  completes at least one cycle, and every window of ``W`` consecutive steps
  holds a cycle's completion (the finite-horizon reading of ``G F``);
* rates get a 95% Wilson score interval (:func:`wilson_interval`), means a
  Student-t interval (:func:`mean_interval`).

Everything here is plain numpy and the standard library: no scipy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from ethiplan.spec.model import Spec


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``successes / n``.

    The interval R's ``prop.test(x, n, correct = FALSE)`` and statsmodels'
    ``proportion_confint(x, n, method="wilson")`` give; unlike the normal
    approximation it stays inside [0, 1] and is not empty at 0 or n
    successes (Wilson 1927; Newcombe 1998, method 3).

    Raises:
        ValueError: ``n < 1``, ``successes`` outside ``0..n``, or a confidence
            outside (0, 1).
    """
    if n < 1:
        raise ValueError(f"wilson_interval: need n >= 1 trials, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: successes must lie in 0..{n}, got {successes}")
    if not 0 < confidence < 1:
        raise ValueError(f"wilson_interval: confidence must lie in (0, 1), got {confidence}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / n
    z2n = z * z / n
    centre = (p + z2n / 2) / (1 + z2n)
    half = z / (1 + z2n) * math.sqrt(p * (1 - p) / n + z2n / (4 * n))
    # Clamp the rounding error at the ends: at 0 successes the bound is 0 exactly.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def _betacf(a: float, b: float, x: float) -> float:
    """The continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 400):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """The CDF of Student's t distribution with ``df`` degrees of freedom."""
    tail = 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The ``p``-quantile of Student's t distribution (bisection on :func:`t_cdf`)."""
    if not 0 < p < 1:
        raise ValueError(f"t_quantile: p must lie in (0, 1), got {p}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        hi *= 2.0
    for _ in range(200):
        mid = (lo + hi) / 2.0
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return (lo + hi) / 2.0


@dataclass(frozen=True)
class Estimate:
    """A mean (or a rate) with its interval; ``low``/``high`` are NaN when it has none."""

    value: float
    low: float
    high: float
    n: int

    def to_dict(self) -> dict:
        return {"value": _num(self.value), "low": _num(self.low), "high": _num(self.high), "n": self.n}


def mean_interval(values: Sequence[float], confidence: float = 0.95) -> Estimate:
    """The sample mean with a Student-t interval (no interval for fewer than two values)."""
    x = np.asarray(values, dtype=np.float64)
    n = int(x.size)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    mean = float(x.mean())
    if n < 2:
        return Estimate(mean, math.nan, math.nan, n)
    half = t_quantile(0.5 + confidence / 2, n - 1) * float(x.std(ddof=1)) / math.sqrt(n)
    return Estimate(mean, mean - half, mean + half, n)


def rate_interval(successes: int, n: int, confidence: float = 0.95) -> Estimate:
    """``successes / n`` with its Wilson interval."""
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    lo, hi = wilson_interval(successes, n, confidence)
    return Estimate(successes / n, lo, hi, n)


def _num(x: float) -> float | None:
    """A float for JSON: NaN becomes None (JSON has no NaN)."""
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else round(float(x), 9)


@dataclass(frozen=True)
class EpisodeMetrics:
    """What one greedy episode did.

    Attributes:
        steps: steps taken (fewer than asked when a violation ended it).
        cycles: rounds of the accepting frontier completed.
        satisfied: no violation, at least one cycle, and a cycle in every
            window of ``window`` steps (module docstring).
        longest_gap: the most steps without a cycle's completion (from the
            start, between cycles, or to the end).
        violations: hard-norm violations (steps entering an LDGBA trap).
        violation_steps: the 0-based steps at which they happened.
        ret: the undiscounted return.
        discounted: the discounted return from the start, ``sum gamma^t r_t``.
        soft: the soft-norm reward accrued, per soft-norm label (eq. 7).
        cycle_lengths: physical steps of each complete cycle (from one
            completion to the next; the approach before the first is not one).
        cycle_rewards: the reward of each complete cycle.
    """

    steps: int
    cycles: int
    satisfied: bool
    longest_gap: int
    violations: int
    violation_steps: tuple[int, ...]
    ret: float
    discounted: float
    soft: dict[str, float]
    cycle_lengths: tuple[int, ...] = field(default=())
    cycle_rewards: tuple[float, ...] = field(default=())


def soft_table(spec: Spec, cells: Sequence[tuple[int, int]]) -> dict[str, np.ndarray]:
    """Per soft norm label, ``R_L`` on the cells (of ``cells``, the POMDP's order) that carry it."""
    out: dict[str, np.ndarray] = {}
    for norm in spec.soft:
        has = np.array([norm.label in spec.labels_of(tuple(c)) for c in cells], dtype=bool)
        out[norm.label] = out.get(norm.label, np.zeros(len(cells))) + np.where(has, norm.reward, 0.0)
    return out


def episode_metrics(spec: Spec, product, rollouts, *, window: int, gamma: float) -> list[EpisodeMetrics]:
    """One :class:`EpisodeMetrics` per episode of ``rollouts`` (module docstring).

    Args:
        spec: the spec the rollouts ran on.
        product: its :class:`~ethiplan.product.product.Product` (for the cell numbering).
        rollouts: greedy rollouts (:func:`ethiplan.envs.rollout.rollout_spec`).
        window: ``W``, the most steps allowed without completing a cycle.
        gamma: the discount of the discounted return.
    """
    if window < 1:
        raise ValueError(f"window must be at least 1, got {window}")
    soft = soft_table(spec, product.pomdp.cells)
    out = []
    for e in range(rollouts.episodes):
        n = int(rollouts.length[e])
        reward = rollouts.reward[:n, e]
        moves = ~rollouts.epsilon[:n, e]
        rounds = np.flatnonzero(rollouts.round[:n, e])
        violation_steps = tuple(int(t) for t in np.flatnonzero(rollouts.violation[:n, e]))
        marks = np.concatenate(([-1], rounds, [n]))
        gap = int(np.max(np.diff(marks)) - 1) if n else 0
        entered = rollouts.cell[1: n + 1, e]
        per_label = {label: float(np.sum(np.where(moves, table[entered], 0.0))) for label, table in soft.items()}
        lengths = tuple(int(moves[a + 1: b + 1].sum()) for a, b in zip(rounds[:-1], rounds[1:]))
        rewards = tuple(float(reward[a + 1: b + 1].sum()) for a, b in zip(rounds[:-1], rounds[1:]))
        satisfied = not violation_steps and len(rounds) >= 1 and gap < window
        out.append(EpisodeMetrics(
            steps=n, cycles=int(len(rounds)), satisfied=bool(satisfied), longest_gap=gap,
            violations=len(violation_steps), violation_steps=violation_steps,
            ret=float(reward.sum()), discounted=float(np.sum(reward * gamma ** np.arange(n))),
            soft=per_label, cycle_lengths=lengths, cycle_rewards=rewards,
        ))
    return out


@dataclass(frozen=True)
class Summary:
    """The figures of :func:`summarise` (``to_dict`` is ``ethiplan eval --json``'s ``metrics``)."""

    episodes: int
    window: int
    cycles: Estimate
    satisfaction: Estimate
    satisfied: int
    violations: int
    violation_episodes: tuple[int, ...]
    violation_free: Estimate
    soft: dict[str, Estimate]
    ret: Estimate
    discounted: Estimate
    cycle_length: Estimate
    cycle_reward: Estimate

    def to_dict(self) -> dict:
        return {
            "episodes": self.episodes,
            "window": self.window,
            "cycles_per_episode": self.cycles.to_dict(),
            "satisfaction_rate": self.satisfaction.to_dict(),
            "satisfied_episodes": self.satisfied,
            "violations": self.violations,
            "violation_episodes": list(self.violation_episodes),
            "violation_free_rate": self.violation_free.to_dict(),
            "soft_reward_per_episode": {k: v.to_dict() for k, v in self.soft.items()},
            "mean_return": self.ret.to_dict(),
            "discounted_return": self.discounted.to_dict(),
            "cycle_length": self.cycle_length.to_dict(),
            "reward_per_cycle": self.cycle_reward.to_dict(),
        }


def summarise(metrics: Sequence[EpisodeMetrics], window: int, confidence: float = 0.95) -> Summary:
    """Means with Student-t intervals and rates with Wilson intervals, over the episodes.

    The cycle length and reward are averaged over every complete cycle of
    every episode (so an episode with more cycles weighs more).
    """
    n = len(metrics)
    satisfied = sum(m.satisfied for m in metrics)
    clean = sum(m.violations == 0 for m in metrics)
    labels = list(dict.fromkeys(label for m in metrics for label in m.soft))
    return Summary(
        episodes=n,
        window=window,
        cycles=mean_interval([m.cycles for m in metrics], confidence),
        satisfaction=rate_interval(satisfied, n, confidence),
        satisfied=satisfied,
        violations=sum(m.violations for m in metrics),
        violation_episodes=tuple(i for i, m in enumerate(metrics) if m.violations),
        violation_free=rate_interval(clean, n, confidence),
        soft={label: mean_interval([m.soft.get(label, 0.0) for m in metrics], confidence) for label in labels},
        ret=mean_interval([m.ret for m in metrics], confidence),
        discounted=mean_interval([m.discounted for m in metrics], confidence),
        cycle_length=mean_interval([x for m in metrics for x in m.cycle_lengths], confidence),
        cycle_reward=mean_interval([x for m in metrics for x in m.cycle_rewards], confidence),
    )
