"""``ShieldedBatchedEnv``: a :class:`~ethiplan.envs.batched.BatchedProductEnv` behind the shield.

The wrapper keeps the batched env's API (its module docstring) and changes
three things:

* it tracks each copy's belief support (:mod:`ethiplan.shield.graph`) from
  what the agent sees: its actions, the observed cells and the labels; at a
  same-step auto-reset the copy's support restarts from the new episode's
  first observation;
* ``info["action_mask"]`` is the env's mask AND ``Allowed(B)``, so a learner
  that masks invalid actions (epsilon-greedy choice, greedy choice, and the
  Double-DQN bootstrap) never picks an unsafe one;
* an action outside that mask is refused with
  :class:`~ethiplan.product.product.InvalidActionError` (nothing is stepped), the
  same way the env refuses a masked epsilon-action.

It is a ``gymnasium.vector.VectorWrapper`` (same-step autoreset, as the env).
Extra ``info`` key: ``support`` (the copies' support ids now, with its
``_support`` mask). Where an episode finished, ``info["final_info"]`` holds the
support and the shielded ``action_mask`` of the state it ended in (the learner
bootstraps from that mask).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from gymnasium.vector import VectorWrapper

from ethiplan.envs.batched import step_end
from ethiplan.product.product import InvalidActionError
from ethiplan.shield.graph import Shield, ShieldError


class ShieldedBatchedEnv(VectorWrapper):
    """A batched product env whose action mask is restricted to the shield's Allowed(B)."""

    def __init__(self, env, shield: Shield) -> None:
        if shield.num_actions != env.num_actions:
            raise ValueError(f"the shield has {shield.num_actions} actions, the env {env.num_actions}")
        try:
            self._start = shield.start_index(env.start_cells)
        except ValueError:
            raise ShieldError(
                "the shield was built for other start cells than this environment's "
                f"({len(env.start_cells)} cells); rebuild it with these start cells") from None
        super().__init__(env)
        self.shield = shield
        self._sid = np.zeros(env.num_envs, dtype=np.int64)
        self._mask = np.zeros((env.num_envs, env.num_actions), dtype=bool)
        self._env_mask = self._mask

    def __getattr__(self, name: str):
        # Everything the wrapper does not change (num_envs, product, seeds, ...).
        if name == "env":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.env, name)

    def state_key(self) -> np.ndarray | None:
        """The env's :meth:`~ethiplan.envs.batched.BatchedProductEnv.state_key` with each copy's support id."""
        key = self.env.state_key()
        return None if key is None else np.column_stack([key, self._sid])

    @property
    def support(self) -> np.ndarray:
        """Each copy's belief-support id now."""
        return self._sid.copy()

    def _initial(self, observed: np.ndarray, label: np.ndarray) -> np.ndarray:
        sid = self.shield.initial(self._start, observed, label)
        empty = ~self.shield.allowed[sid].any(axis=1)
        if empty.any():
            s = int(sid[np.flatnonzero(empty)[0]])
            raise ShieldError(
                f"the shield allows no action from the start support "
                f"{self.shield.describe(s, self.env.product)}: the hard norms cannot be kept for sure")
        return sid

    def reset(self, *, seed: int | Sequence[int] | None = None,
              options: dict | None = None) -> tuple[dict, dict]:
        if options:
            raise ValueError("ShieldedBatchedEnv.reset: options are not supported (every copy restarts)")
        obs, info = self.env.reset(seed=seed)
        self._sid = self._initial(obs["observed"], obs["label"])
        self._env_mask = info["action_mask"]
        self._mask = self._env_mask & self.shield.allowed[self._sid]
        info["action_mask"] = self._mask.copy()
        info["support"] = self._sid.copy()
        info["_support"] = info["_action_mask"]
        return obs, info

    def step(self, actions) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        a = np.asarray(actions)
        if a.shape == (self.env.num_envs,) and a.dtype.kind in "iu":
            inside = (a >= 0) & (a < self.env.num_actions)
            if inside.all():
                ok = self._mask[np.arange(len(a)), a]
                if not ok.all():
                    i = int(np.flatnonzero(~ok)[0])
                    if self._env_mask[i, int(a[i])]:
                        s = int(self._sid[i])
                        raise InvalidActionError(
                            f"copy {i}: action {int(a[i])} ({self.env.product.action_name(int(a[i]))}) is "
                            f"blocked by the shield: from the belief support "
                            f"{self.shield.describe(s, self.env.product)} it may lead into a hard-norm "
                            f"violation; allowed: {np.flatnonzero(self._mask[i]).tolist()}")
        # Shape, dtype, range and epsilon-validity errors are the env's to report.
        obs, reward, terminated, truncated, info = self.env.step(a)
        a = a.astype(np.int64, copy=False)
        end_obs, end = step_end(obs, info)
        final_sid = self.shield.advance(self._sid, a, end_obs["observed"], end_obs["label"])
        done = terminated | truncated
        sid = final_sid
        if done.any():
            idx = np.flatnonzero(done)
            final = info["final_info"]
            final["action_mask"] = end["action_mask"] & self.shield.allowed[final_sid]
            final["support"], final["_support"] = final_sid, info["_final_info"]
            sid = final_sid.copy()
            sid[idx] = self._initial(obs["observed"][idx], obs["label"][idx])
        self._sid = sid
        self._env_mask = info["action_mask"]
        self._mask = self._env_mask & self.shield.allowed[sid]
        empty = ~self._mask.any(axis=1)
        if empty.any():  # cannot happen on a safe support (the fixpoint): report, never guess
            i = int(np.flatnonzero(empty)[0])
            raise ShieldError(
                f"copy {i}: the shield allows no action from the belief support "
                f"{self.shield.describe(int(sid[i]), self.env.product)}")
        info["action_mask"] = self._mask.copy()
        info["support"] = sid.copy()
        info["_support"] = info["_action_mask"]
        return obs, reward, terminated, truncated, info
