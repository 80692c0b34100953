"""Exploration beyond one-step epsilon-greedy: a count-based bonus, and repeated moves.

:class:`VisitCounts`, the bonus: the replayed reward of a transition gets
``beta / sqrt(n)``, where ``n`` counts how often the learner has reached the
same *view*: its last observation and its label window (the network's own
inputs, no hidden state of the product).
A view seen once pays ``beta``; one seen a hundred times a tenth of it, so the
bonus steers exploration away from a corner the agent already knows (a soft
bonus next to the start, a wall it idles against) and fades where it has
been, the MBIE-EB / #Exploration form of Strehl & Littman (2008) and Tang et
al. (2017). Only the replay sees it: the episode returns in ``metrics.csv``
and every evaluation are the task's rewards alone.

:class:`RepeatedMoves`, temporally extended epsilon-greedy (Dabney, Ostrovski &
Barreto 2021): an exploratory move is kept for a heavy-tailed number of steps,
so a random excursion crosses a room or runs down a corridor instead of
dithering around where the greedy policy left it.

:func:`boltzmann_scores`, Boltzmann (softmax) exploration: the steps that are
not random draw their action from ``softmax(Q / T)`` over the valid actions
instead of taking the greedy one, so the learner tries the actions it values
nearly alike (two routes a step apart) far more often than the ones it
values much lower, where epsilon-greedy tries every action alike.
"""

from __future__ import annotations

import zlib

import numpy as np
import torch


class VisitCounts:
    """How often each view was reached, and the bonus of reaching it again."""

    def __init__(self, beta: float) -> None:
        self.beta = float(beta)
        self.counts: dict[int, int] = {}

    @staticmethod
    def keys(last_obs: np.ndarray, labels: np.ndarray) -> list[int]:
        """One 32-bit key per copy: the CRC-32 of its last observation and its label window.

        CRC-32 rather than ``hash()``: Python salts the hash of bytes per process, and a
        resumed run must count the views of the first session under the same keys.
        """
        obs = np.ascontiguousarray(last_obs).reshape(last_obs.shape[0], -1)
        lab = np.ascontiguousarray(labels).astype(np.int64, copy=False)
        return [zlib.crc32(lab[i].tobytes(), zlib.crc32(obs[i].tobytes())) for i in range(obs.shape[0])]

    def bonus(self, last_obs: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Count the views reached by one step of every copy; their bonuses ``(N,)``."""
        counts = self.counts
        n = np.empty(last_obs.shape[0])
        for i, key in enumerate(self.keys(last_obs, labels)):
            n[i] = counts[key] = counts.get(key, 0) + 1
        return self.beta / np.sqrt(n)

    def state_dict(self) -> dict:
        keys = np.fromiter(self.counts.keys(), dtype=np.int64, count=len(self.counts))
        values = np.fromiter(self.counts.values(), dtype=np.int64, count=len(self.counts))
        return {"keys": keys, "values": values}

    def load_state_dict(self, state: dict) -> None:
        self.counts = dict(zip(np.asarray(state["keys"]).tolist(), np.asarray(state["values"]).tolist()))


class RepeatedMoves:
    """Which copies explore, and with what action, under temporally extended epsilon-greedy.

    A copy that is not repeating a move starts an excursion with probability epsilon: a
    uniformly random valid action and, if it is a move (not an epsilon-jump), a duration
    ``n`` drawn from the zeta distribution ``P(n) ~ n^-mu`` (``n >= 1``), capped at
    ``cap``. The copy then repeats the move for ``n`` steps in all, as long as the move
    stays valid, without asking the greedy policy. With ``mu`` 2 and a cap of 20 an
    excursion lasts 2.8 steps on average, one in twelve of them 8 or more.

    Args:
        num_envs: the copies.
        mu: the zeta exponent (above 1).
        cap: the longest excursion, in steps.
        num_moves: the moves among the actions (the first ones; 0: every action is a move).
    """

    def __init__(self, num_envs: int, mu: float, cap: int, num_moves: int = 0) -> None:
        if mu <= 1.0:
            raise ValueError(f"RepeatedMoves: mu must be above 1, got {mu}")
        self.mu, self.cap, self.num_moves = float(mu), max(1, int(cap)), int(num_moves)
        self.left = np.zeros(num_envs, dtype=np.int64)  # steps still to repeat after this one
        self.action = np.zeros(num_envs, dtype=np.int64)

    def choose(self, rand: np.ndarray, warmup: np.ndarray, mask: np.ndarray, epsilon: float,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``(explore, action)`` for one step of every copy: bool ``(N,)``, int64 ``(N,)``.

        ``rand`` holds a random valid action per copy, ``warmup`` the copies whose episode is
        still in its random first steps (they take ``rand`` and start no excursion), ``mask``
        the valid actions. Where ``explore`` is false the caller acts greedily.
        """
        n = len(rand)
        going = (self.left > 0) & ~warmup & mask[np.arange(n), self.action]
        start = ~going & ~warmup & (rng.random(n) < epsilon)
        action = np.where(going, self.action, rand)
        self.left[going] -= 1
        self.left[~going] = 0
        rows = np.flatnonzero(start)
        if rows.size:
            length = np.minimum(rng.zipf(self.mu, rows.size), self.cap)
            moves = rand[rows] < self.num_moves if self.num_moves else np.ones(rows.size, dtype=bool)
            self.left[rows] = np.where(moves, length - 1, 0)
            self.action[rows] = rand[rows]
        return warmup | going | start, action

    def end(self, rows: np.ndarray) -> None:
        """The copies in ``rows`` start new episodes: their excursions end."""
        self.left[rows] = 0


def boltzmann_scores(q: torch.Tensor, temperature: float, rng: np.random.Generator) -> torch.Tensor:
    """``q / temperature`` plus standard Gumbel noise, in float64: its greedy action is a softmax draw.

    The Gumbel-max trick: the argmax over the valid actions of these scores (:func:`~ethiplan.agent.
    network.greedy`, as for the greedy choice) has the law ``softmax(q / temperature)`` over them.
    """
    if temperature <= 0:
        raise ValueError(f"boltzmann_scores: the temperature must be positive, got {temperature}")
    noise = torch.from_numpy(rng.gumbel(size=tuple(q.shape))).to(q.device)
    return q.double() / float(temperature) + noise
