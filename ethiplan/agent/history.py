"""The agent's inputs: the last p observations and the last k label sets, for N copies at once.

* The observation window holds the observed cells of the last ``p`` steps,
  oldest first. Positions before the episode's first observation hold the
  padding index ``num_cells``. With vector observations (a wrapped env's
  ``Box``, :mod:`ethiplan.agent.sources`) the window is ``(N, p, features)``
  and the padding is the zero vector. An epsilon-action yields no observation (eq. 8),
  so it leaves the window as it is.
* With ``moves`` (the ``action_inputs`` option) each observation enters
  with the move that led to it. A cell as one integer: ``cell + (num_cells +
  1) * (action + 1)`` (:func:`with_moves`); an episode's first observation and
  the padding have no move before them (slot 0), so they are the plain cell
  index and the padding index ``num_cells``, as without moves. A vector with
  the one-hot slot appended (``num_actions + 1`` more features: slot 0 for the
  first observation, ``action + 1`` after a move; the padding stays all zero).
* The label window holds the last ``k`` *non-empty* label sets the agent saw,
  oldest first, as label codes (bitmasks over ``spec.label_names``); 0 is
  padding. A label set enters when the agent steps onto a labelled cell whose
  label set differs from the newest entry (the paper: not every cell is
  labelled, so k and p differ; the authors' code keeps a FIFO of distinct
  labels). Walking across a region of one label therefore adds one entry.
* A new episode starts with an empty label window: the product reads the label
  of the *next* cell only (Definition 3, s0x = (s0, q0)), so the start cell's
  label is not an event the automaton saw, and the agent does not see it either.

Everything is numpy on arrays with first axis N; no loop over the copies.
"""

from __future__ import annotations

import numpy as np


def push_observations(window: np.ndarray, observed: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
    """The windows ``(N, p)`` shifted left by one with ``observed`` appended (rows ``where`` only)."""
    shifted = np.empty_like(window)
    shifted[:, :-1] = window[:, 1:]
    shifted[:, -1] = observed
    if where is None:
        return shifted
    return np.where(where.reshape((-1,) + (1,) * (window.ndim - 1)), shifted, window)


def push_labels(window: np.ndarray, label: np.ndarray) -> np.ndarray:
    """The label windows ``(N, k)`` after seeing label codes ``label`` ``(N,)``.

    A row changes only where the label is non-empty and differs from its newest entry.
    """
    change = (label != 0) & (label != window[:, -1])
    shifted = np.empty_like(window)
    shifted[:, :-1] = window[:, 1:]
    shifted[:, -1] = label
    return np.where(change[:, None], shifted, window)


def fresh_observations(first: np.ndarray, p: int, num_cells: int) -> np.ndarray:
    """Observation windows of new episodes: padding, then the first observation.

    ``first`` is ``(n,)`` cell indices (padding ``num_cells``) or ``(n, features)`` vectors (padding 0).
    """
    if first.ndim == 1:
        window = np.full((first.shape[0], p), num_cells, dtype=np.int64)
    else:
        window = np.zeros((first.shape[0], p, first.shape[1]), dtype=np.float32)
    window[:, -1] = first
    return window


def move_slots(num_actions: int, moves: bool) -> int:
    """The slots of a move in a window entry: ``num_actions + 1`` (slot 0: no move), 0 without moves."""
    return int(num_actions) + 1 if moves else 0


def with_moves(observed: np.ndarray, actions: np.ndarray, num_cells: int) -> np.ndarray:
    """Observed cells ``(N,)`` with the actions that led to them folded in (see the module docstring)."""
    return np.asarray(observed, dtype=np.int64) + (num_cells + 1) * (np.asarray(actions, dtype=np.int64) + 1)


def observed_cells(window: np.ndarray, num_cells: int) -> np.ndarray:
    """The cell indices of window entries, with or without moves folded in."""
    return window % (num_cells + 1)


def fresh_labels(n: int, k: int) -> np.ndarray:
    """Label windows of new episodes: all padding."""
    return np.zeros((n, k), dtype=np.int64)


class Histories:
    """The observation and label windows of N environment copies.

    ``features`` is the length of a vector observation (0: cell indices);
    ``moves`` adds each step's action to the observation it led to (a vector's
    one-hot over ``num_actions + 1`` slots, appended: the windows are then
    ``features + num_actions + 1`` wide).
    Call :meth:`reset` with the first observations, then :meth:`advance` after each
    environment step; :attr:`obs` and :attr:`labels` are the network's inputs.
    """

    def __init__(self, num_envs: int, p: int, k: int, num_cells: int, features: int = 0,
                 moves: bool = False, num_actions: int = 0) -> None:
        self.p, self.k, self.num_cells, self.moves = p, k, num_cells, moves
        self.move_width = move_slots(num_actions, moves) if features else 0
        if self.move_width and num_actions < 1:
            raise ValueError("Histories: moves on vector observations need the number of actions")
        if features:
            self.obs = np.zeros((num_envs, p, features + self.move_width), dtype=np.float32)
        else:
            self.obs = np.full((num_envs, p), num_cells, dtype=np.int64)
        self.labels = fresh_labels(num_envs, k)

    def _entries(self, observed: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        """Window entries of observations: with the move that led to each (``None``: an episode's first)."""
        if not self.moves:
            return observed
        if not self.move_width:
            return observed if actions is None else with_moves(observed, actions, self.num_cells)
        slot = np.zeros(len(observed), dtype=np.int64) if actions is None else np.asarray(actions) + 1
        one_hot = np.zeros((len(observed), self.move_width), dtype=np.float32)
        one_hot[np.arange(len(observed)), slot] = 1.0
        return np.concatenate([np.asarray(observed, dtype=np.float32), one_hot], axis=1)

    def observations(self, entries: np.ndarray) -> np.ndarray:
        """The observations of window entries, without their moves."""
        if not self.moves:
            return entries
        if self.move_width:
            return entries[..., :-self.move_width]
        return observed_cells(entries, self.num_cells)

    def reset(self, observed: np.ndarray) -> None:
        self.obs = fresh_observations(self._entries(observed), self.p, self.num_cells)
        self.labels = fresh_labels(observed.shape[0], self.k)

    def advance(self, observed: np.ndarray, label: np.ndarray, epsilon: np.ndarray,
                actions: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The windows after a step (``observed``/``label`` of the step's end, ``epsilon``
        where it was an epsilon-action, ``actions`` the step's actions: needed with ``moves``);
        does not change ``self``."""
        if self.moves:
            if actions is None:
                raise ValueError("Histories.advance: a history with moves needs the step's actions")
            observed = self._entries(observed, actions)
        obs = push_observations(self.obs, observed, ~epsilon)
        labels = push_labels(self.labels, np.where(epsilon, 0, label))
        return obs, labels

    def restart(self, rows: np.ndarray, observed: np.ndarray) -> None:
        """Start new episodes in ``rows`` with first observations ``observed[rows]``."""
        self.obs[rows] = fresh_observations(self._entries(observed[rows]), self.p, self.num_cells)
        self.labels[rows] = 0
