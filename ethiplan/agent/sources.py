"""Where the learner's transitions come from: a vector env and how to read its steps.

:class:`~ethiplan.agent.train.Trainer` and the history policies
(:mod:`ethiplan.agent.policy`) read a ``SAME_STEP`` ``gymnasium.vector.VectorEnv``
through a :class:`Source`, and nothing else of it:

* ``info["action_mask"]``, ``q``, ``frontier``, ``epsilon``, ``violation``,
  ``accepting``, ``round``: the keys the grid env
  (:mod:`ethiplan.envs.batched`) and :class:`~ethiplan.wrappers.NormProduct`
  (batched by ``SyncVectorEnv``) both have;
* the network's observation and the label code, which the two put in
  different places: that is the :class:`Reader`.

Two sources: :func:`grid_source` (the spec's product, the learner of
``ethiplan train``) and :func:`vector_source` (copies of a wrapped Gymnasium
env, :func:`ethiplan.train_env`).

A wrapped env's observation is encoded as the grid's observed cell is when
its space is ``Discrete`` (an index into the observation embedding; the
padding index is ``n``), and as a flat float vector for a ``Box`` (a linear
input layer): the vector gets one more entry, 1 for an observation, so the
zero padding of a window's empty places reads differently from an all-zero
observation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ethiplan.errors import EthiplanError


class Reader:
    """How a vector env's step is read: the observation the network sees and the label code."""

    def observed(self, obs, info: dict) -> np.ndarray:
        """int64 ``(N,)`` observation indices, or float32 ``(N, features)`` vectors."""
        raise NotImplementedError

    def label(self, obs, info: dict) -> np.ndarray:
        """int64 ``(N,)`` label codes (bit i: the i-th label name holds)."""
        raise NotImplementedError


class GridReader(Reader):
    """The grid env's: ``obs["observed"]`` (the observed cell) and ``obs["label"]``."""

    def observed(self, obs, info):
        return obs["observed"]

    def label(self, obs, info):
        return obs["label"]


class WrapperReader(Reader):
    """A wrapped env's: its observation (see the module docstring) and ``info["label_code"]``.

    Args:
        start: a ``Discrete`` space's ``start`` (subtracted: indices begin at 0), or None for a ``Box``.
    """

    def __init__(self, start: int | None = 0) -> None:
        self.start = start

    def observed(self, obs, info):
        if self.start is not None:
            return np.asarray(obs, dtype=np.int64) - self.start
        flat = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
        return np.concatenate([flat, np.ones((len(flat), 1), dtype=np.float32)], axis=1)

    def label(self, obs, info):
        return np.asarray(info["label_code"], dtype=np.int64)


@dataclass
class Source:
    """The env side of the learner (module docstring).

    Attributes:
        env: a ``SAME_STEP`` vector env of ``num_envs`` copies.
        reader: how its steps are read.
        num_cells: observation indices ``0..num_cells-1`` (0 with vector observations).
        obs_features: the length of an observation vector (0 with indices).
        num_label_bits: the label alphabet's size.
        num_actions: physical actions, then one per epsilon-jump target.
        automaton_states, acceptance_sets: the LDGBA's sizes (``z = q * 2**sets + frontier``).
        step_cost: the reward of every physical step (the trap's value derives from it).
        accept_reward: the reward of an accepting visit (the scale of the exploration bonus).
        trap_ends_only: every termination is a violation (the grid, ``end_on_violation``);
            otherwise the env also terminates where the run goes on satisfied (FrozenLake's goal).
        num_moves: the physical actions among ``num_actions`` (the first ones; 0: all of them).
        longest_run: the most steps one move can usefully repeat (a grid's longer side; 0: unknown).
    """

    env: object
    reader: Reader
    num_cells: int
    obs_features: int
    num_label_bits: int
    num_actions: int
    automaton_states: int
    acceptance_sets: int
    step_cost: float
    trap_ends_only: bool
    accept_reward: float = 1.0
    num_moves: int = 0
    longest_run: int = 0

    @property
    def num_envs(self) -> int:
        return int(self.env.num_envs)

    @property
    def num_frontiers(self) -> int:
        return 1 << self.acceptance_sets


def grid_source(spec, env, product) -> Source:
    """The :class:`Source` of a spec's batched product env (behind its shield, if any)."""
    return Source(env=env, reader=GridReader(), num_cells=product.num_cells, obs_features=0,
                  num_label_bits=len(spec.label_names), num_actions=product.num_actions,
                  automaton_states=product.ldgba.num_states, acceptance_sets=product.num_sets,
                  step_cost=float(spec.rewards.step), trap_ends_only=True,
                  accept_reward=float(spec.rewards.accept), num_moves=product.num_physical,
                  longest_run=max(spec.grid.height, spec.grid.width))


class SourceError(EthiplanError, ValueError):
    """The env of :func:`vector_source` does not follow the wrapper's contract."""


_REQUIRED = object()


def _attr(env, name: str, default=_REQUIRED):
    """The wrapper attribute ``name`` of ``env``; ``default`` where it has none (an error without one)."""
    try:
        return env.get_wrapper_attr(name)
    except AttributeError:
        if default is not _REQUIRED:
            return default
        raise SourceError(
            f"train_env: make_env() must return a NormProduct (or an env with its attributes label_names, "
            f"ldgba and step_cost); this one has no '{name}'") from None


def vector_env(make_env: Callable[[], object], num_envs: int):
    """``num_envs`` copies of ``make_env()`` as a ``SyncVectorEnv`` with same-step autoreset."""
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    return SyncVectorEnv([make_env] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP)


def wrapper_reader(obs_space) -> tuple[WrapperReader, int, int]:
    """``(reader, num_cells, obs_features)`` of a wrapped env's observation space.

    Raises:
        SourceError: the space is neither ``Discrete`` nor ``Box``.
    """
    from gymnasium import spaces

    if isinstance(obs_space, spaces.Discrete):
        return WrapperReader(int(obs_space.start)), int(obs_space.n), 0
    if isinstance(obs_space, spaces.Box):
        return WrapperReader(None), 0, math.prod(obs_space.shape) + 1
    raise SourceError(
        f"train_env: the observation space must be Discrete or Box, got {obs_space} (a task-aware "
        "NormProduct's Dict: use task_aware=False and the automaton_aware option instead)")


def vector_source(make_env: Callable[[], object], num_envs: int, seed: int) -> Source:
    """``num_envs`` copies of ``make_env()`` (:func:`vector_env`), seeded from ``seed``.

    Copy ``i`` is reset with ``seed * 1_000_003 + i`` (as the grid's copies are), then
    continues its own random stream at every autoreset.

    Raises:
        SourceError: the env's action space is not ``Discrete``, its observation space
            neither ``Discrete`` nor ``Box``, or it lacks the wrapper's attributes.
    """
    from gymnasium import spaces

    env = vector_env(make_env, num_envs)
    first = env.envs[0]
    act_space = env.single_action_space
    if not isinstance(act_space, spaces.Discrete):
        raise SourceError(f"train_env: the env's action space must be Discrete, got {act_space}")
    reader, cells, features = wrapper_reader(env.single_observation_space)
    ldgba = _attr(first, "ldgba")
    source = Source(env=env, reader=reader, num_cells=cells, obs_features=features,
                    num_label_bits=len(_attr(first, "label_names")), num_actions=int(act_space.n),
                    automaton_states=int(ldgba.num_states), acceptance_sets=int(ldgba.num_sets),
                    step_cost=float(_attr(first, "step_cost")), trap_ends_only=False,
                    # a NormProduct's accept reward; the contract does not require one
                    accept_reward=float(_attr(first, "accept", 1.0)),
                    num_moves=int(_attr(first, "num_physical", 0)))
    # Seeds each copy's generator; the learner's own reset (seed None) then starts its episodes.
    env.reset(seed=[int(seed) * 1_000_003 + i for i in range(num_envs)])
    return source
