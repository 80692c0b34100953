"""``NormProduct``: an LTL task and norms on any Gymnasium env with discrete actions.

The wrapper is the product of the paper's Definition 3 built on the fly: the
wrapped env plays the role of the POMDP, a user *labeler* plays ``L``, and the
LDGBA of ``task & hard`` (the same translator as specs use,
:mod:`ethiplan.automata.translate`) runs beside it. The reward is the spec's
(eq. 5): the accepting-frontier reward of eq. (6) (computed by
:func:`ethiplan.product.product.advance_frontier`, the one owner of that rule),
the soft-norm rewards of eq. (7) and a step cost. See ``docs/wrappers.md``.
"""

from __future__ import annotations

import copy
import dataclasses
import numbers
from functools import lru_cache
from typing import Any, Callable, Iterable, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ethiplan.automata.algorithms import accepts_lasso
from ethiplan.automata.ldgba import LDGBA
from ethiplan.automata.monitor import MonitorTooLarge, monitor_of, translated
from ethiplan.errors import EthiplanError
from ethiplan.product.product import InvalidActionError, advance_frontier, task_and_norms
from ethiplan.spec.model import FRONTIERS

Label = frozenset[str]
Labeler = Callable[[Any, dict], Iterable[str]]

ENV_ID = "ethiplan/NormProduct-v0"


class NormSpecError(EthiplanError, ValueError):
    """The task, a hard norm or a soft norm given to ``NormProduct`` is malformed."""


def norm_formula(task: str, hard: Iterable[str] = ()) -> str:
    """The formula compiled: ``(task) & (hard_1) & ...``, as ``Spec.formula_text`` builds it."""
    parts = [task, *hard]
    return " & ".join(f"({p})" for p in parts) if len(parts) > 1 else parts[0]


def compile_norms(task: str, hard: Iterable[str] = (), frontier: str = "task") -> LDGBA:
    """The LDGBA of ``task & hard``; a formula that does not parse names its argument.

    With ``frontier="task"`` and norms with acceptance sets of their own, the task and the
    norms are conjoined so the automaton knows the norms' sets, as a spec's
    (:func:`ethiplan.product.product.translate_spec`)."""
    from ethiplan.ltl.parse import parse_ltl  # noqa: PLC0415

    if not isinstance(task, str):
        raise NormSpecError(f"NormProduct: task must be an LTL string, got {type(task).__name__}")
    hard = _as_tuple(hard)
    for name, text in [("task", task), *((f"hard[{i}]", h) for i, h in enumerate(hard))]:
        if not isinstance(text, str):
            raise NormSpecError(f"NormProduct: {name} must be an LTL string, got {type(text).__name__}")
        try:
            parse_ltl(text)
        except EthiplanError as err:
            raise NormSpecError(f"NormProduct: {name} {text!r}: {err}") from None
    if frontier not in FRONTIERS:
        raise NormSpecError(f"NormProduct: frontier must be 'task' or 'all', got {frontier!r}")
    # Cached: the copies of one wrapper in a vector env share the automaton.
    if hard and frontier == "task":
        both = _task_and_norms(task, hard)
        if both is not None:
            return both
    return translated(norm_formula(task, hard))


@lru_cache(maxsize=32)
def _task_and_norms(task: str, hard: tuple[str, ...]) -> LDGBA | None:
    # the norms' text as the hard-norm monitor's, so both read one cached automaton
    return task_and_norms(task, norm_formula(hard[0], hard[1:]), norm_formula(task, hard), translated)


def _as_tuple(hard: Iterable[str] | str) -> tuple[str, ...]:
    # One string is one norm, not a sequence of one-letter norms.
    return (hard,) if isinstance(hard, str) else tuple(hard)


def _bind(labeler, env: gym.Env) -> Labeler:
    bind = getattr(labeler, "bind", None)
    return bind(env) if callable(bind) else labeler


class NormProduct(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The product of an env with the LDGBA of ``task & hard`` (Definition 3, eqs. 4-7).

    After every step of the wrapped env the labeler names the labels of the
    state just reached; the automaton reads them (eq. 4: ``q' = delta(q,
    L(s'))``) and the reward is the spec's. As in Definition 3 (``s0x = (s0,
    q0)``) the labels of the state ``reset`` returns are not read: the
    automaton runs on ``L(s1) L(s2) ...``, so the wrapped run satisfies a
    formula ``phi`` iff the env's trace satisfies ``X phi``. They are
    reported in ``reset``'s ``info["labels"]``.

    ## Action Space
    ``Discrete(n + E)`` for an env with ``Discrete(n)`` actions: ``0..n-1`` are
    the env's actions (shifted by the env's ``start``), ``n + k`` is the
    epsilon-action to the k-th distinct epsilon-jump target of the LDGBA (the
    env does not move and ``q`` jumps). An epsilon-action is valid only where
    the current ``q`` has that jump: ``info["action_mask"]`` (and the method
    ``action_masks()``, which sb3-contrib's ``MaskablePPO`` calls) say which
    actions are valid; a masked or out-of-range action raises
    :class:`~ethiplan.product.product.InvalidActionError`. The physical part of
    the mask is the env's own ``info["action_mask"]`` when it has one of
    length ``n`` (Taxi-v4 does), else all True. Most automata have no
    epsilon-jumps (``E = 0``; then the action space is the env's).

    ## Observation Space
    The env's observation space (the paper's task-unaware agent). With
    ``task_aware=True``: ``Dict(obs=<the env's space>, q=Discrete(|Q|),
    frontier=Discrete(2**f))``. An epsilon-action repeats the previous
    observation (a copy).

    ## Reward
    The env's reward is replaced by the spec's (and kept in
    ``info["env_reward"]``). On an env step into ``s'``: ``accept`` if the
    LDGBA transition visits an acceptance set still in the accepting frontier
    (eq. 6; with one set, every accepting transition), plus ``soft[l]`` for
    every label ``l`` of ``s'`` (eq. 7), plus ``step_cost``. An
    epsilon-action earns 0 and pays no step cost.

    ## Starting State
    The env's ``reset`` state, with ``(q0, a fresh frontier)`` (every set; every task set with
    ``frontier="task"``).

    ## Episode End
    Terminated when the LDGBA enters its trap (``info["violation"] = True``: a
    hard norm broke, the task became impossible, or an epsilon-jump guessed
    wrongly), or when the env terminates. Truncated when the env truncates
    (its own ``TimeLimit``). ``info["hard_violation"]`` is True on the step
    whose labels make the run a bad prefix of the hard norms alone (no
    continuation could keep them: :mod:`ethiplan.automata.monitor`), the one
    kind of trap entry that breaks a norm (every trap entry, where the hard
    norms' monitor would need more than ``MAX_SUBSETS`` subsets).

    ## Information
    The env's info, plus ``labels`` (a frozenset of the labels of the state
    reached), ``label_code`` (the same as a bitmask over ``label_names``: the
    formula's propositions and the soft norms' labels, sorted), ``q``, ``frontier`` (a bitmask of the acceptance sets still to
    visit), ``action_mask``, ``violation``, ``hard_violation``, ``accepting`` (the acceptance
    reward was earned), ``round`` (a round of the frontier completed),
    ``epsilon``, ``env_reward`` and ``satisfied``: on the step that terminates the
    episode, whether the run with the final state repeated forever satisfies
    ``task & hard`` (the verdict of an episodic env whose termination is
    absorbing, e.g. FrozenLake's goal); False on every other step.

    ## Arguments
    ``env`` (``Discrete`` actions), ``labeler(obs, info) -> labels`` (an
    object with ``bind(env)`` is bound to the env first, see
    :mod:`ethiplan.wrappers.labelers`), ``task`` and ``hard`` (LTL strings in
    the spec syntax; one string or a sequence of them for ``hard``), ``soft``
    (label -> reward), ``accept`` (``R_acc``), ``step_cost``, ``task_aware``, ``frontier``
    (``task``: the hard norms' acceptance sets pay nothing and end each round after the
    task's, as a spec's ``rewards { frontier task }``; ``all``: eq. (6) as written).

    ## Version History
    * v0: initial version.
    """

    def __init__(
        self,
        env: gym.Env,
        labeler: Labeler,
        task: str,
        hard: Iterable[str] | str = (),
        soft: Mapping[str, float] | None = None,
        accept: float = 1.0,
        step_cost: float = 0.0,
        task_aware: bool = False,
        frontier: str = "task",
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, labeler=labeler, task=task, hard=hard, soft=soft, accept=accept,
            step_cost=step_cost, task_aware=task_aware, frontier=frontier)
        gym.Wrapper.__init__(self, env)
        if not isinstance(env.action_space, spaces.Discrete):
            raise NormSpecError(
                f"NormProduct: the env's action space must be Discrete, got {env.action_space}")
        if not callable(labeler) and not callable(getattr(labeler, "bind", None)):
            raise NormSpecError("NormProduct: labeler must be a callable (obs, info) -> labels")
        soft = dict(soft or {})
        for name, value in soft.items():
            if not isinstance(name, str) or not isinstance(value, numbers.Real):
                raise NormSpecError(
                    f"NormProduct: soft must map label names to rewards, got {name!r}: {value!r}")
        self.ldgba = aut = compile_norms(task, hard, frontier)
        self.norm_sets = aut.norm_sets
        self.task, self.hard = task, _as_tuple(hard)
        # Which trap entries break a hard norm: every run of the hard norms' own automaton at once.
        # Beyond MAX_SUBSETS the monitor is not built (None), and every trap entry counts as a
        # violation, as the evaluation of spec rollouts falls back.
        self._hard_monitor = None
        if self.hard:
            norms = translated(norm_formula(self.hard[0], self.hard[1:]))
            try:
                self._hard_monitor = (norms, monitor_of(norms, range(norms.num_letters)))
            except MonitorTooLarge:
                pass
        self._hard_state = 0
        self._hard_columns: dict[Label, int] = {}
        self.soft = {k: float(v) for k, v in soft.items()}
        self.accept, self.step_cost = float(accept), float(step_cost)
        self.task_aware = bool(task_aware)
        self.labeler = _bind(labeler, env)
        # The labels a learner can be shown: the formula's propositions and the soft
        # norms' labels; ``info["label_code"]`` has bit i set iff label_names[i] holds.
        self.label_names = tuple(sorted(set(aut.aps) | set(self.soft)))
        self.num_physical = n = int(env.action_space.n)
        self._start = int(env.action_space.start)
        self.eps_targets = tuple(sorted({t for q in range(aut.num_states) for t in aut.epsilon[q]}))
        self.full = (1 << aut.num_sets) - 1
        self.action_space = spaces.Discrete(n + len(self.eps_targets))
        if self.task_aware:
            self.observation_space = spaces.Dict({
                "obs": env.observation_space,
                "q": spaces.Discrete(aut.num_states),
                "frontier": spaces.Discrete(self.full + 1),
            })
        # The jump mask of each automaton state, computed once.
        self._eps_mask = [np.array([t in aut.epsilon[q] for t in self.eps_targets], dtype=bool)
                          for q in range(aut.num_states)]
        self.q = aut.initial
        self.frontier = self.fresh = self.full & ~self.norm_sets
        self._obs: Any = None
        self._env_info: dict = {}
        self._labels: Label = frozenset()
        self._absorbing: dict[tuple[int, int], bool] = {}
        self._letters: dict[Label, int] = {}
        self._all_physical = np.ones(n, dtype=bool)
        self._all_physical.flags.writeable = False
        self._physical_mask = self._all_physical

    # -- helpers ----------------------------------------------------------------

    def labels_of(self, obs, info: dict) -> Label:
        """The labeler's labels of a state, checked and as a frozenset."""
        labels = self.labeler(obs, info)
        if type(labels) is frozenset:
            return labels
        if isinstance(labels, (str, bytes)) or not isinstance(labels, Iterable):
            raise TypeError(
                f"NormProduct: the labeler must return a set of label names, got {labels!r}")
        return frozenset(labels)

    def action_masks(self) -> np.ndarray:
        """The valid actions now (what sb3-contrib's ``MaskablePPO`` asks for)."""
        return np.concatenate([self._physical_mask, self._eps_mask[self.q]])

    def action_name(self, a: int) -> str:
        if a < self.num_physical:
            return str(a + self._start)
        return f"epsilon->{self.eps_targets[a - self.num_physical]}"

    def _observation(self, obs):
        if not self.task_aware:
            return obs
        return {"obs": obs, "q": np.int64(self.q), "frontier": np.int64(self.frontier)}

    def satisfied_if_absorbing(self, q: int, labels: Label) -> bool:
        """Whether the LDGBA from ``q`` accepts ``labels`` read forever (jumps allowed)."""
        key = (q, self.ldgba.letter_of(labels))
        hit = self._absorbing.get(key)
        if hit is None:
            hit = self._absorbing[key] = accepts_lasso(
                dataclasses.replace(self.ldgba, initial=q), [], [labels])
        return hit

    def _read_hard(self, labels: Label, trapped: bool) -> bool:
        """Advance the hard norms' monitor by the labels entered; True on the step that breaks one.

        Without a monitor (no hard norm, or one too large), a trap entry (``trapped``) is the answer.
        """
        if self._hard_monitor is None:
            return trapped and bool(self.hard)
        norms, monitor = self._hard_monitor
        column = self._hard_columns.get(labels)
        if column is None:
            column = self._hard_columns[labels] = monitor.column(norms.letter_of(labels))
        before = self._hard_state
        self._hard_state = int(monitor.next[before, column])
        return bool(monitor.bad[self._hard_state]) and not bool(monitor.bad[before])

    def _info(self, info: dict, labels: Label, violation=False, accepting=False, rnd=False,
              epsilon=False, env_reward=0.0, satisfied=False, hard_violation=False) -> dict:
        mask = info.get("action_mask")
        if mask is not None and np.shape(mask) == (self.num_physical,):
            self._physical_mask = np.asarray(mask).astype(bool)
        else:
            self._physical_mask = self._all_physical
        out = dict(info)
        out.update(
            action_mask=self.action_masks(),
            labels=labels,
            label_code=sum(1 << i for i, x in enumerate(self.label_names) if x in labels),
            q=self.q,
            frontier=self.frontier,
            violation=violation,
            hard_violation=hard_violation,
            accepting=accepting,
            round=rnd,
            epsilon=epsilon,
            env_reward=env_reward,
            satisfied=satisfied,
        )
        return out

    # -- gymnasium API ------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.q, self.frontier = self.ldgba.initial, self.fresh
        self._hard_state = 0
        self._obs, self._env_info = obs, info
        # Definition 3: the start state's labels are reported, not read.
        self._labels = self.labels_of(obs, info)
        return self._observation(obs), self._info(info, self._labels)

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("NormProduct.step() called before reset()")
        a = int(action)
        n = self.num_physical
        if not 0 <= a < self.action_space.n:
            raise InvalidActionError(
                f"action {a} is out of range: NormProduct has {self.action_space.n} actions "
                f"(0..{n - 1} the env's, then {len(self.eps_targets)} epsilon-jumps)")
        if a >= n:
            target = self.eps_targets[a - n]
            if target not in self.ldgba.epsilon[self.q]:
                raise InvalidActionError(
                    f"action {a} ({self.action_name(a)}) is masked: LDGBA state {self.q} has no "
                    f"epsilon-jump to {target}; valid actions: "
                    f"{np.flatnonzero(self.action_masks()).tolist()}")
            self.q = target
            # No env step: the env's observation and info of the state still hold (copied,
            # as callers may keep what a step returns).
            obs, info = copy.deepcopy(self._obs), copy.deepcopy(self._env_info)
            info = self._info(info, self._labels, epsilon=True)
            return self._observation(obs), 0.0, False, False, info
        obs, env_reward, terminated, truncated, info = self.env.step(a + self._start)
        labels = self.labels_of(obs, info)
        aut = self.ldgba
        letter = self._letters.get(labels)
        if letter is None:
            letter = self._letters[labels] = aut.letter_of(labels)
        q, q2 = self.q, aut.succ[self.q][letter]
        self.frontier, pays, rnd = advance_frontier(self.frontier, aut.marks[q][letter], self.full,
                                                           self.norm_sets)
        violation = q not in aut.trap and q2 in aut.trap
        broke = self._read_hard(labels, violation)
        self.q = q2
        reward = (self.accept if pays else 0.0) + self.step_cost
        if self.soft:
            reward += sum(self.soft.get(label, 0.0) for label in labels)
        self._obs, self._env_info, self._labels = obs, info, labels
        terminated = bool(terminated or violation)
        satisfied = terminated and not violation and self.satisfied_if_absorbing(q2, labels)
        info = self._info(info, labels, violation, pays, rnd, False, float(env_reward), satisfied, broke)
        return self._observation(obs), float(reward), terminated, bool(truncated), info


def make_norm_product(env_id: str, labeler: Labeler, task: str, hard: Iterable[str] | str = (),
                      soft: Mapping[str, float] | None = None, accept: float = 1.0,
                      step_cost: float = 0.0, task_aware: bool = False,
                      env_kwargs: Mapping[str, Any] | None = None, **kwargs) -> NormProduct:
    """``gymnasium.make(env_id, **env_kwargs, **kwargs)`` wrapped in :class:`NormProduct`.

    The entry point of ``ethiplan/NormProduct-v0``: ``gymnasium.make(
    "ethiplan.wrappers:ethiplan/NormProduct-v0", env_id="FrozenLake-v1",
    labeler=..., task=..., hard=...)``. Keyword arguments that are not the
    wrapper's (``render_mode``, ``is_slippery``, ...) go to the inner env.
    """
    inner = gym.make(env_id, **dict(env_kwargs or {}), **kwargs)
    return NormProduct(inner, labeler, task, hard=hard, soft=soft, accept=accept,
                       step_cost=step_cost, task_aware=task_aware)


def register() -> None:
    """Register ``ethiplan/NormProduct-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="ethiplan.wrappers.norm_product:make_norm_product")
