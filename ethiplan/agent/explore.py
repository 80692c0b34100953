"""A count-based exploration bonus on what the agent sees.

The replayed reward of a transition gets ``beta / sqrt(n)``, where ``n`` counts
how often the learner has reached the same *view*: its last observation and
its label window (the network's own inputs, no hidden state of the product).
A view seen once pays ``beta``; one seen a hundred times a tenth of it, so the
bonus steers exploration away from a corner the agent already knows (a soft
bonus next to the start, a wall it idles against) and fades where it has
been, the MBIE-EB / #Exploration form of Strehl & Littman (2008) and Tang et
al. (2017). Only the replay sees it: the episode returns in ``metrics.csv``
and every evaluation are the task's rewards alone.
"""

from __future__ import annotations

import zlib

import numpy as np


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
