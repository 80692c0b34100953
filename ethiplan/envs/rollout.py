"""One rollout loop for any policy on a batched product env.

:func:`rollout` steps a ``SAME_STEP`` vector env (:class:`~ethiplan.envs.batched.BatchedProductEnv`,
optionally behind :class:`~ethiplan.shield.ShieldedBatchedEnv`) with a :class:`Policy` and
records one episode per copy as plain arrays (:class:`Rollouts`): the first
``random_steps`` steps take uniformly random valid actions
(:func:`random_valid_actions`), then the policy acts. A copy's record ends
with its first episode (``length``); the env's later episodes in that copy are
not recorded. :func:`rollout_spec` builds the env the evaluations use: the
spec's start, its noise and motion, one episode per copy of ``steps`` steps.

A deterministic copy's record ends in a loop: where the env's motion and
observations are noise-free and the policy a function of what it keeps (a
greedy network on its windows, the exact optimum), a copy whose whole state
(the env's, the shield's and the policy's: their ``state_key()`` rows) comes
back to one it was in will repeat the steps between the two forever. Once
every running copy has come back, the loop stops and the rest of each
record is copied from its loop (:class:`Lassos`): the same episodes the
full loop would record, for a fraction of the steps.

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

    # Optional: ``state_key() -> np.ndarray | None``, one row per copy of everything the
    # policy's next actions depend on beyond the env's info (its windows); None where
    # its choice is random. Without it, records are never cut short (:class:`Lassos`).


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


def rollout(env, policy: Policy, *, steps: int, random_steps: int = 0, seed: int = 0,
            lassos_on: bool = True) -> Rollouts:
    """Run ``policy`` on ``env`` for ``steps`` steps and record each copy's first episode.

    The env is reset here (with its own seeds). The first ``random_steps``
    steps are :func:`random_valid_actions` from ``np.random.default_rng([seed, 1])``;
    the policy observes them too. Stops early once every copy's episode ended,
    or (``lassos_on``, where env and policy are deterministic) once every running copy
    is in a loop, whose steps then fill the rest of its record (module docstring).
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
    lassos = Lassos.of(env, policy) if lassos_on else None
    for t in range(steps):
        if lassos is not None and t >= random_steps and lassos.all_closed(t, alive):
            lassos.extend(t, states=(cell, observed, q), steps=(action, reward, *flags.values()))
            break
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


class Lassos:
    """Where each copy's record turns into a loop: the first time its state repeats.

    A state is a copy's row of the env's ``state_key()`` and the policy's, as
    bytes; ``start[e]`` is the step whose state copy ``e`` came back to, and
    ``period[e]`` the steps of the loop (0: not yet closed).
    """

    def __init__(self, env_key, policy_key, num_envs: int) -> None:
        self.env_key, self.policy_key = env_key, policy_key
        self.seen = [dict() for _ in range(num_envs)]
        self.start = np.zeros(num_envs, dtype=np.int64)
        self.period = np.zeros(num_envs, dtype=np.int64)

    @classmethod
    def of(cls, env, policy) -> "Lassos | None":
        """The tracker for ``env`` and ``policy`` if both are deterministic, else None."""
        env_key, policy_key = getattr(env, "state_key", None), getattr(policy, "state_key", None)
        if env_key is None or policy_key is None or env_key() is None or policy_key() is None:
            return None
        return cls(env_key, policy_key, env.num_envs)

    def all_closed(self, t: int, alive: np.ndarray) -> bool:
        """Records the states at step ``t``; True when every copy in ``alive`` has closed its loop."""
        open_rows = np.flatnonzero(alive & (self.period == 0))
        if not len(open_rows):
            return True
        rows = np.concatenate([_byte_rows(self.env_key()), _byte_rows(self.policy_key())], axis=1)
        for e in open_rows.tolist():
            first = self.seen[e].setdefault(rows[e].tobytes(), t)
            if first != t:
                self.start[e], self.period[e] = first, t - first
                self.seen[e] = {}
        return bool((self.period[alive] > 0).all())

    def extend(self, t: int, *, states: tuple, steps: tuple) -> None:
        """Fill every closed copy's ``states`` ``(T + 1, E)`` after step ``t`` and ``steps``
        ``(T, E)`` from step ``t`` on with its loop."""
        for e in np.flatnonzero(self.period).tolist():
            start, period = int(self.start[e]), int(self.period[e])
            for arrays, first in ((states, t + 1), (steps, t)):
                rows = np.arange(first, arrays[0].shape[0])
                if len(rows):
                    source = start + (rows - start) % period
                    for a in arrays:
                        a[rows, e] = a[source, e]


def _byte_rows(key: np.ndarray) -> np.ndarray:
    """``key`` (N, ...) as one contiguous row of bytes per copy."""
    key = np.ascontiguousarray(key)
    return key.reshape(len(key), int(np.prod(key.shape[1:], dtype=np.int64))).view(np.uint8)


def rollout_spec(spec, product, policy: Policy, *, episodes: int, steps: int, random_steps: int = 0,
                 seed: int = 0, shield=None, lassos_on: bool = True) -> Rollouts:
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
    return rollout(env, policy, steps=steps, random_steps=random_steps, seed=seed, lassos_on=lassos_on)
