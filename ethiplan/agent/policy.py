"""Policies over the agent's history windows, for :func:`ethiplan.envs.rollout.rollout`.

:class:`HistoryPolicy` owns the observation and label windows of every copy
(:class:`~ethiplan.agent.history.Histories`) and advances them after each
step exactly as training does: with the step's last observation and label
(the finished episode's where a copy reset) and, with moves, its action; an epsilon-action leaving the
observation window as it is; a copy whose episode ended starts fresh windows
from the new episode's first observation. :class:`NetworkPolicy` is the
greedy policy of a :class:`~ethiplan.agent.network.QNetwork` over them.
Both read the env's steps through a :class:`~ethiplan.agent.sources.Reader`
(the grid env's by default; a wrapped env's for :func:`ethiplan.train_env`'s policies).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ethiplan.agent.history import Histories
from ethiplan.agent.network import NetworkShape, aware_features, greedy
from ethiplan.agent.sources import GridReader, Reader
from ethiplan.envs.batched import step_end

Chooser = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``choose(obs_windows, label_windows, z, action_mask) -> actions`` for a batch of copies
(``z = q * num_frontiers + frontier``)."""


class HistoryPolicy:
    """A policy of the history windows: ``choose`` picks the actions (see the module docstring).

    ``deterministic``: ``choose`` is a function of its inputs (a greedy choice), so the
    windows are all a copy's policy keeps (:meth:`state_key`).
    """

    def __init__(self, choose: Chooser, *, obs_history: int, label_history: int, num_cells: int,
                 num_frontiers: int, features: int = 0, reader: Reader | None = None, moves: bool = False,
                 num_actions: int = 0, deterministic: bool = False) -> None:
        self.choose = choose
        self.deterministic = bool(deterministic)
        self.moves, self.num_actions = bool(moves), int(num_actions)
        self.obs_history, self.label_history = int(obs_history), int(label_history)
        self.num_cells, self.num_frontiers = int(num_cells), int(num_frontiers)
        self.features = int(features)
        self.reader = reader if reader is not None else GridReader()
        self.hist: Histories | None = None

    def reset(self, obs: dict, info: dict) -> None:
        observed = self.reader.observed(obs, info)
        self.hist = Histories(len(observed), self.obs_history, self.label_history, self.num_cells,
                              features=self.features, moves=self.moves, num_actions=self.num_actions)
        self.hist.reset(observed)

    def state_key(self) -> np.ndarray | None:
        """The windows of every copy as rows of bytes (the observations', then the labels'),
        where ``choose`` is a function of its inputs (``deterministic``); else None."""
        if not self.deterministic or self.hist is None:
            return None
        n = len(self.hist.labels)
        obs = np.ascontiguousarray(self.hist.obs).reshape(n, -1).view(np.uint8)
        return np.concatenate([obs, np.ascontiguousarray(self.hist.labels).view(np.uint8)], axis=1)

    def act(self, obs: dict, info: dict) -> np.ndarray:
        z = info["q"] * self.num_frontiers + info["frontier"]
        return np.asarray(self.choose(self.hist.obs, self.hist.labels, z, info["action_mask"]), dtype=np.int64)

    def observe(self, actions, obs: dict, info: dict, terminated: np.ndarray, truncated: np.ndarray) -> None:
        end_obs, end = step_end(obs, info)
        hist, read = self.hist, self.reader
        hist.obs, hist.labels = hist.advance(read.observed(end_obs, end), read.label(end_obs, end), end["epsilon"],
                                             np.asarray(actions))
        ended = terminated | truncated
        if ended.any():
            hist.restart(np.flatnonzero(ended), read.observed(obs, info))


class NetworkPolicy(HistoryPolicy):
    """The greedy policy of a Q-network (masked actions never chosen), on ``device``."""

    def __init__(self, net, shape: NetworkShape, *, num_cells: int | None = None, device="cpu",
                 reader: Reader | None = None) -> None:
        self.net, self.shape, self.device = net, shape, device
        super().__init__(self._greedy, obs_history=shape.obs_history, label_history=shape.label_history,
                         num_cells=shape.num_cells if num_cells is None else num_cells,
                         num_frontiers=1 << shape.acceptance_sets, features=shape.env_obs_features, reader=reader,
                         moves=shape.move_slots > 0, num_actions=shape.num_actions, deterministic=True)

    def _greedy(self, obs: np.ndarray, labels: np.ndarray, z: np.ndarray, mask: np.ndarray) -> np.ndarray:
        device = self.device
        with torch.inference_mode():
            kind = torch.float32 if self.shape.obs_features else torch.long
            o = torch.as_tensor(obs, dtype=kind, device=device)
            lab = torch.as_tensor(labels, dtype=torch.long, device=device)
            aware = None
            if self.shape.aware:
                zt = torch.as_tensor(z, dtype=torch.long, device=device)
                aware = aware_features(zt // self.num_frontiers, zt % self.num_frontiers, self.shape)
            q = self.net(o, lab, aware)
            return greedy(q, torch.as_tensor(mask, device=device)).cpu().numpy()
