"""One rollout loop for any policy on a batched product env.

:func:`rollout` steps a ``SAME_STEP`` vector env (:class:`~ethiplan.envs.batched.BatchedProductEnv`,
optionally behind :class:`~ethiplan.shield.ShieldedBatchedEnv`) with a :class:`Policy` and
records one episode per copy as plain arrays (:class:`Rollouts`): the first
``random_steps`` steps take uniformly random valid actions
(:func:`random_valid_actions`), then the policy acts. A copy's record ends
with its first episode (``length``); the env's later episodes in that copy are
not recorded. :func:`rollout_spec` builds the env the evaluations use: the
spec's start, its noise and motion, one episode per copy of ``steps`` steps.

Policies: :class:`RandomPolicy` here, ``NetworkPolicy`` (the greedy
Q-network, :mod:`ethiplan.agent.policy`) and ``OptimalPolicy`` (the exact
optimum of the fully observable product, :mod:`ethiplan.verify.policy`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class Rollouts:
    """E episodes of T steps, as arrays ``(T + 1, E)`` (states) and ``(T, E)`` (steps).

    ``cell[0]``/``observed[0]``/``q[0]`` are the start; step ``t`` takes
    ``action[t]`` from state ``t`` to state ``t + 1`` and earns ``reward[t]``.
    An episode that ended early (a violation with ``end_on_violation``) is
    cut at ``length[e]`` steps; later entries are meaningless.
    """

    cell: np.ndarray
    observed: np.ndarray
    q: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    round: np.ndarray
    accepting: np.ndarray
    violation: np.ndarray
    epsilon: np.ndarray
    length: np.ndarray

    @property
    def episodes(self) -> int:
        return self.cell.shape[1]


class Policy(Protocol):
    """What :func:`rollout` drives: one action per copy of a batched env.

    ``obs`` and ``info`` are the env's (arrays with first axis N). After a
    same-step autoreset they describe the new episode; ``info["final_obs"]``
    and ``info["final_info"]`` (see :func:`~ethiplan.envs.batched.step_end`)
    the finished one.
    """

    def reset(self, obs: dict, info: dict) -> None:
        """Every copy starts an episode (after ``env.reset``)."""

    def act(self, obs: dict, info: dict) -> np.ndarray:
        """int64 (N,): one action per copy, valid under ``info["action_mask"]``."""

    def observe(self, actions: np.ndarray, obs: dict, info: dict, terminated: np.ndarray,
                truncated: np.ndarray) -> None:
        """After each ``env.step(actions)``, random steps included, with what it returned."""


def random_valid_actions(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniformly random valid action per row of ``mask`` (bool (N, A)), as int64 (N,).

    One uniform draw per action, the largest valid one wins: every row draws the
    same amount, so the stream does not depend on the masks.
    """
    return np.argmax(np.where(mask, rng.random(mask.shape), -1.0), axis=1)


class RandomPolicy:
    """Uniformly random valid actions from a ``np.random.Generator``."""

    def __init__(self, rng: np.random.Generator | int = 0) -> None:
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    def reset(self, obs: dict, info: dict) -> None:
        pass

    def act(self, obs: dict, info: dict) -> np.ndarray:
        return random_valid_actions(info["action_mask"], self.rng)

    def observe(self, actions, obs, info, terminated, truncated) -> None:
        pass


def rollout(env, policy: Policy, *, steps: int, random_steps: int = 0, seed: int = 0) -> Rollouts:
    """Run ``policy`` on ``env`` for ``steps`` steps and record each copy's first episode.

    The env is reset here (with its own seeds). The first ``random_steps``
    steps are :func:`random_valid_actions` from ``np.random.default_rng([seed, 1])``;
    the policy observes them too. Stops early once every copy's episode ended.
    """
    from ethiplan.envs.batched import step_end  # gymnasium: only when a rollout runs

    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    rng = np.random.default_rng([seed, 1])
    obs, info = env.reset()
    policy.reset(obs, info)
    E = env.num_envs
    cell = np.zeros((steps + 1, E), dtype=np.int64)
    observed = np.zeros((steps + 1, E), dtype=np.int64)
    q = np.zeros((steps + 1, E), dtype=np.int64)
    action = np.zeros((steps, E), dtype=np.int64)
    reward = np.zeros((steps, E), dtype=np.float64)
    flags = {k: np.zeros((steps, E), dtype=bool) for k in ("round", "accepting", "violation", "epsilon")}
    length = np.full(E, steps, dtype=np.int64)
    alive = np.ones(E, dtype=bool)
    cell[0], observed[0], q[0] = info["cell"], obs["observed"], info["q"]
    for t in range(steps):
        if t < random_steps:
            a = random_valid_actions(info["action_mask"], rng)
        else:
            a = np.asarray(policy.act(obs, info), dtype=np.int64)
        obs, r, term, trunc, info = env.step(a)
        policy.observe(a, obs, info, term, trunc)
        end_obs, end = step_end(obs, info)
        action[t], reward[t] = a, np.where(alive, r, 0.0)
        for k in flags:
            flags[k][t] = end[k] & alive
        cell[t + 1], observed[t + 1], q[t + 1] = end["cell"], end_obs["observed"], end["q"]
        ended = term | trunc
        length[ended & alive] = t + 1
        alive &= ~ended
        if not alive.any():
            break
    return Rollouts(cell=cell, observed=observed, q=q, action=action, reward=reward, length=length, **flags)


def rollout_spec(spec, product, policy: Policy, *, episodes: int, steps: int, random_steps: int = 0,
                 seed: int = 0, shield=None) -> Rollouts:
    """:func:`rollout` of ``episodes`` episodes of ``steps`` steps from the spec's start.

    The env: a :class:`~ethiplan.envs.batched.BatchedProductEnv` with
    ``episodes`` copies seeded by ``seed``, the spec's start cells (never the
    training's random start) and the spec's noise; an episode is not
    truncated within ``steps``. With ``shield`` (a
    :class:`~ethiplan.shield.Shield`), every action mask, the random steps'
    included, is the shield's Allowed(B) (``--shield``).
    """
    from ethiplan.envs.batched import BatchedProductEnv

    env = BatchedProductEnv(spec, num_envs=episodes, seed=seed, random_start=False, steps=steps + 1,
                            product=product)
    if shield is not None:
        # The shield wraps the env itself: envs stays below the shield package.
        env = shield.wrap(env)
    return rollout(env, policy, steps=steps, random_steps=random_steps, seed=seed)
