"""Greedy rollouts of a policy on the batched product env (:func:`rollout`).

:func:`rollout` runs E episodes at once from the spec's start with the
spec's noise (noisy observations, its motion model): the first p steps take
random valid actions, as in the paper's path figures, then the policy's
greedy action. It returns plain numpy data (:class:`Rollouts`); the verdicts
are :mod:`ethiplan.eval.episodes`'.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ethiplan.spec.model import Spec

Policy = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``policy(obs_windows, label_windows, z, action_mask) -> actions`` for a batch of copies."""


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


def rollout(
    spec: Spec,
    product,
    policy: Policy,
    *,
    episodes: int,
    steps: int,
    random_steps: int,
    obs_history: int,
    label_history: int,
    seed: int,
    shield=None,
) -> Rollouts:
    """Run ``episodes`` greedy episodes of ``steps`` steps at once (see the module docstring).

    ``policy`` gets the history windows (:mod:`ethiplan.agent.history`), the
    automaton part ``z`` and the action mask; the first ``random_steps`` steps
    are random valid actions drawn from ``np.random.default_rng(seed)``.
    With ``shield`` (a :class:`~ethiplan.shield.Shield`), the mask every action
    is drawn from is the shield's Allowed(B) (``--shield``).
    """
    from ethiplan.agent.history import Histories
    from ethiplan.envs.batched import BatchedProductEnv

    env = BatchedProductEnv(spec, num_envs=episodes, seed=seed, random_start=False,
                            steps=steps + 1, product=product)
    if shield is not None:  # --shield: the mask is Allowed(B) of each copy's belief support
        from ethiplan.shield import ShieldedBatchedEnv

        env = ShieldedBatchedEnv(env, shield)
    rng = np.random.default_rng([seed, 1])
    obs, info = env.reset()
    E, nF = episodes, product.num_frontiers
    cell = np.zeros((steps + 1, E), dtype=np.int64)
    observed = np.zeros((steps + 1, E), dtype=np.int64)
    q = np.zeros((steps + 1, E), dtype=np.int64)
    action = np.zeros((steps, E), dtype=np.int64)
    reward = np.zeros((steps, E), dtype=np.float64)
    flags = {k: np.zeros((steps, E), dtype=bool) for k in ("round", "accepting", "violation", "epsilon")}
    length = np.full(E, steps, dtype=np.int64)
    alive = np.ones(E, dtype=bool)
    hist = Histories(E, obs_history, label_history, env.num_cells)
    hist.reset(obs["observed"])
    cell[0], observed[0], q[0] = info["cell"], obs["observed"], info["q"]
    for t in range(steps):
        mask = info["action_mask"]
        z = info["q"] * nF + info["frontier"]
        if t < random_steps:
            a = np.argmax(np.where(mask, rng.random(mask.shape), -1.0), axis=1)
        else:
            a = np.asarray(policy(hist.obs, hist.labels, z, mask), dtype=np.int64)
        obs, r, term, trunc, info = env.step(a)
        ended = term | trunc
        hist.obs, hist.labels = hist.advance(info["final_observed"], info["final_label"], info["epsilon"])
        action[t], reward[t] = a, np.where(alive, r, 0.0)
        for k in flags:
            flags[k][t] = info[k] & alive
        cell[t + 1] = info["final_cell"]
        observed[t + 1] = info["final_observed"]
        q[t + 1] = info["final_q"]
        newly = ended & alive
        length[newly] = t + 1
        alive &= ~ended
        if not alive.any():
            break
    return Rollouts(cell=cell, observed=observed, q=q, action=action, reward=reward,
                    length=length, **flags)


def network_policy(net, shape, device="cpu") -> Policy:
    """A greedy :data:`Policy` of a :class:`~ethiplan.agent.network.QNetwork`."""
    import torch

    from ethiplan.agent.network import aware_features, greedy

    num_frontiers = 1 << shape.acceptance_sets

    def policy(obs, labels, z, mask):
        with torch.inference_mode():
            o = torch.as_tensor(obs, dtype=torch.long, device=device)
            lab = torch.as_tensor(labels, dtype=torch.long, device=device)
            aware = None
            if shape.aware:
                zt = torch.as_tensor(z, dtype=torch.long, device=device)
                aware = aware_features(zt // num_frontiers, zt % num_frontiers, shape)
            q = net(o, lab, aware)
            return greedy(q, torch.as_tensor(mask, device=device)).cpu().numpy()

    return policy
