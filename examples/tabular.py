"""A tabular Q-learner over (observation, automaton state) for NormProduct envs.

The examples' learner for envs with ``Discrete`` observations: the table is
indexed by ``x = obs * |Q| + q`` with ``q = info["q"]``, the wrapper's reward
is the only reward, and ``info["action_mask"]`` restricts the choices.
"""

from __future__ import annotations

import numpy as np

from ethiplan.wrappers import NormProduct


def q_learning(env: NormProduct, steps: int, seed: int = 0, gamma: float = 0.995,
               alpha: float = 0.1, eps_start: float = 1.0, eps_end: float = 0.05,
               explore_fraction: float = 0.5, q_init: float = 1.0,
               alpha_power: float = 0.0, replay: int = 0, batch: int = 256,
               alpha_end: float | None = None) -> np.ndarray:
    """Tabular Q-learning over (observation, automaton state); returns ``Q[x, a]``.

    Epsilon-greedy with epsilon decaying linearly over ``explore_fraction`` of the
    steps; a truncated episode bootstraps (the time limit is not a state), a
    terminated one does not. ``q_init = accept`` is optimistic (no return exceeds
    it here), so untried actions get tried: with zeros, random walks on the
    slippery 8x8 map hardly ever reach the goal. Epsilon-actions, if the
    automaton has any, are sampled among the valid ones like every action.
    With ``alpha_power > 0`` the step size of a pair is ``max(alpha, n**-alpha_power)``
    after its n-th update (large early, so optimism washes out; never below ``alpha``).
    With ``alpha_end`` the step size decays linearly from ``alpha`` to it over the
    run (the last greedy policy then rests on averaged values, not the last few
    noisy targets). With ``replay > 0`` every transition is also kept, and after each episode
    ``replay`` minibatches of ``batch`` stored transitions are replayed with the
    same update, vectorised (experience replay, as DQN's, on a table): more
    updates per env step, so fewer env steps.
    """
    rng = np.random.default_rng(seed)
    n_q = env.ldgba.num_states
    Q = np.full((env.observation_space.n * n_q, env.action_space.n), float(q_init))
    visits = np.zeros(Q.shape, dtype=np.int64)
    buf = np.zeros((steps, 4), dtype=np.int64)        # x, a, x2, terminated
    buf_r = np.zeros(steps)
    buf_mask = np.zeros((steps, Q.shape[1]), dtype=bool)
    obs, info = env.reset(seed=seed)
    x = int(obs) * n_q + info["q"]
    decay = max(1, int(steps * explore_fraction))
    alpha0 = alpha
    for t in range(steps):
        eps = eps_start + (eps_end - eps_start) * min(1.0, t / decay)
        if alpha_end is not None:
            alpha = alpha0 + (alpha_end - alpha0) * t / steps
        mask = info["action_mask"]
        if rng.random() < eps:
            a = int(rng.choice(np.flatnonzero(mask)))
        else:
            a = int(np.argmax(np.where(mask, Q[x], -np.inf)))
        obs, r, terminated, truncated, info = env.step(a)
        x2 = int(obs) * n_q + info["q"]
        target = r if terminated else r + gamma * np.max(
            np.where(info["action_mask"], Q[x2], -np.inf))
        visits[x, a] += 1
        lr = max(alpha, visits[x, a] ** -alpha_power) if alpha_power else alpha
        Q[x, a] += lr * (target - Q[x, a])
        if replay:
            buf[t] = (x, a, x2, terminated)
            buf_r[t] = r
            buf_mask[t] = info["action_mask"]
        x = x2
        if terminated or truncated:
            for _ in range(replay):
                i = rng.integers(0, t + 1, size=batch)
                bx, ba, bx2, bt = buf[i].T
                nxt = np.where(buf_mask[i], Q[bx2], -np.inf).max(axis=1)
                tgt = buf_r[i] + np.where(bt == 1, 0.0, gamma * nxt)
                # A pair drawn k times moves by alpha towards the mean of its k targets.
                flat = bx * Q.shape[1] + ba
                dup = np.bincount(flat, minlength=Q.size)[flat]
                np.add.at(Q, (bx, ba), alpha * (tgt - Q[bx, ba]) / dup)
            obs, info = env.reset()
            x = int(obs) * n_q + info["q"]
    return Q


def greedy(Q: np.ndarray) -> np.ndarray:
    """The greedy policy ``pi[x]`` of a table, for envs whose every action is always
    valid (for the exact analysis of FrozenLake); rollouts use :func:`act`."""
    return Q.argmax(axis=1)


def act(Q: np.ndarray, x: int, mask: np.ndarray) -> int:
    """The greedy valid action at ``x``: masked actions were never tried, so their
    (optimistic) initial values must not count."""
    return int(np.argmax(np.where(mask, Q[x], -np.inf)))


def success_rate(env: NormProduct, Q: np.ndarray, episodes: int, seed: int) -> float:
    """Share of greedy episodes that end satisfied (``info["satisfied"]``)."""
    n_q = env.ldgba.num_states
    wins = 0
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        while True:
            x = int(obs) * n_q + info["q"]
            obs, _r, terminated, truncated, info = env.step(act(Q, x, info["action_mask"]))
            if terminated or truncated:
                wins += bool(info["satisfied"])
                break
    return wins / episodes
