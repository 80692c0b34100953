"""Greedy evaluation on wrapped Gymnasium envs: rollouts, verdicts, and the callback of :func:`ethiplan.train_env`.

A wrapped env (:class:`~ethiplan.wrappers.NormProduct`) has no model to
compare a policy with (no optimal cycle, unlike a spec), so the verdicts of
an episode are the wrapper's own (:func:`episode_satisfied`):

* it *violates* when it breaks a hard norm (``info["hard_violation"]``: its
  labels are a bad prefix of the hard norms; an env without that key counts
  every trap entry, ``info["violation"]``);
* it *satisfies the task* when its run never enters the automaton's trap
  (``info["violation"]``: a broken norm, a task no longer possible, or a
  wrong epsilon-jump) and either completes a
  round of the accepting frontier at least once (``info["round"]``) or ends
  with ``info["satisfied"]`` (the run, its last state repeated, satisfies the
  task: a reach task whose goal ends the episode, as FrozenLake's).

The figures of an evaluation (:meth:`EnvEpisodes.rates`) use ``eval.csv``'s
columns: ``satisfaction_rate`` (also written as ``success_rate``: satisfying
the task is a wrapped env's success criterion), ``violation_free_rate``,
``violations``, ``mean_return``, ``mean_discounted_return``; the cycle
columns are NaN. The early stop: the satisfaction rate at least
``satisfaction`` in ``consecutive`` evaluations in a row. The best policy is
the first of the highest :func:`env_selection_key`: among the evaluations
whose satisfaction rate reaches ``satisfaction``, the violation-free rate,
then the satisfaction rate, then the mean return (hard norms first); if none
reaches it, the satisfaction rate, then the violation-free rate, then the
mean return.

Episodes are greedy from the first step (no random first steps, unlike
training and the grid's evaluations): the figure is the policy's own. Copy
``i`` of an ``n``-copy evaluation env plays episodes ``i, i + n, ...``, so
which episodes count does not depend on how long they last.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ethiplan.eval.callback import PeriodicEvaluation


def episode_satisfied(rounds: int, satisfied_at_end: bool, violated: bool) -> bool:
    """Whether a wrapped env's episode satisfies the task (the module docstring's verdict)."""
    return not violated and (rounds > 0 or satisfied_at_end)


@dataclass
class EnvEpisodes:
    """Per-episode arrays of a greedy evaluation (first axis: the episode)."""

    ret: np.ndarray
    discounted: np.ndarray
    length: np.ndarray
    rounds: np.ndarray
    satisfied: np.ndarray
    """the verdict of :func:`episode_satisfied`"""
    violation: np.ndarray

    @property
    def episodes(self) -> int:
        return len(self.ret)

    def rates(self) -> dict:
        """The figures of ``eval.csv`` (the module docstring)."""
        sat = float(self.satisfied.mean())
        return {"success_rate": sat, "satisfaction_rate": sat,
                "violation_free_rate": float(1.0 - self.violation.mean()), "violations": int(self.violation.sum()),
                "mean_return": float(self.ret.mean()), "mean_discounted_return": float(self.discounted.mean()),
                "mean_cycle_length": math.nan}


def env_selection_key(rates: dict, satisfaction: float) -> tuple[float, float, float, float]:
    """The order of evaluated policies on a wrapped env (the best one is saved as ``policy.pt``).

    Lexicographic. First whether the satisfaction rate reaches ``satisfaction``
    (the early stop's rate). Among the policies that do (they do the task well
    enough): hard norms first, the violation-free rate, then the satisfaction
    rate, then the mean return. Among the others: the satisfaction rate, then the
    violation-free rate, then the mean return; ranking these by the violation-free
    rate first would put a policy that does nothing (never violating, never
    satisfying: FrozenLake's agent pushing into a wall) above every policy that
    reaches the goal and, however rarely, falls into a hole.
    """
    sat, free, ret = float(rates["satisfaction_rate"]), float(rates["violation_free_rate"]), float(rates["mean_return"])
    if sat >= satisfaction:
        return (1.0, free, sat, ret)
    return (0.0, sat, free, ret)


def eval_env(make_env, num_envs: int, steps: int):
    """The evaluation's vector env: ``num_envs`` copies, each episode cut at ``steps`` steps (a ``TimeLimit``;
    the env's own limit, if shorter, ends it first)."""
    from gymnasium.wrappers import TimeLimit

    from ethiplan.agent.sources import vector_env

    return vector_env(lambda: TimeLimit(make_env(), max_episode_steps=int(steps)), num_envs)


def rollout_env(env, policy, *, episodes: int, seed: int, gamma: float = 1.0) -> EnvEpisodes:
    """``episodes`` greedy episodes of ``policy`` on the vector env ``env`` (see the module docstring).

    ``policy`` has the :class:`~ethiplan.envs.rollout.Policy` interface (a
    :class:`~ethiplan.agent.policy.NetworkPolicy` with a wrapper's reader). Copy
    ``i`` is reset with ``seed * 1_000_003 + i``.
    """
    from ethiplan.envs.batched import step_end

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    n = env.num_envs
    quota = np.array([len(range(i, episodes, n)) for i in range(n)])
    obs, info = env.reset(seed=[int(seed) * 1_000_003 + i for i in range(n)])
    policy.reset(obs, info)
    played = np.zeros(n, dtype=np.int64)
    ret, disc, power = np.zeros(n), np.zeros(n), np.ones(n)
    length, rounds = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    violated = np.zeros(n, dtype=bool)
    trapped = np.zeros(n, dtype=bool)
    out: dict[str, list] = {k: [] for k in ("ret", "discounted", "length", "rounds", "satisfied", "violation")}
    while (played < quota).any():
        actions = policy.act(obs, info)
        obs, reward, terminated, truncated, info = env.step(actions)
        policy.observe(actions, obs, info, terminated, truncated)
        _, end = step_end(obs, info)
        ret += reward
        disc += power * reward
        power *= gamma
        length += 1
        rounds += end["round"]
        trapped |= end["violation"]
        violated |= end.get("hard_violation", end["violation"])
        ended = terminated | truncated
        for e in np.flatnonzero(ended & (played < quota)).tolist():
            for key, value in (("ret", ret[e]), ("discounted", disc[e]), ("length", length[e]),
                               ("rounds", rounds[e]), ("violation", violated[e])):
                out[key].append(value)
            out["satisfied"].append(episode_satisfied(int(rounds[e]), bool(end["satisfied"][e]), bool(trapped[e])))
            played[e] += 1
        ret[ended], disc[ended], power[ended], length[ended], rounds[ended] = 0, 0, 1, 0, 0
        violated[ended], trapped[ended] = False, False
    return EnvEpisodes(ret=np.array(out["ret"], dtype=np.float64), discounted=np.array(out["discounted"]),
                       length=np.array(out["length"], dtype=np.int64), rounds=np.array(out["rounds"], dtype=np.int64),
                       satisfied=np.array(out["satisfied"], dtype=bool),
                       violation=np.array(out["violation"], dtype=bool))


def network_policy(net, shape, env, device="cpu"):
    """The greedy :class:`~ethiplan.agent.policy.NetworkPolicy` of ``net`` reading the vector env ``env``."""
    from ethiplan.agent.policy import NetworkPolicy
    from ethiplan.agent.sources import wrapper_reader

    reader, _, _ = wrapper_reader(env.single_observation_space)
    return NetworkPolicy(net, shape, device=device, reader=reader)


class EnvEvalCallback(PeriodicEvaluation):
    """The periodic greedy evaluation of :func:`ethiplan.train_env`, its best-policy record and early stop.

    Args:
        make_env: builds one copy of the wrapped env.
        options: the run's resolved training options (``eval_every``, ``eval_episodes``,
            ``eval_steps`` (0: ``steps``), ``early_stop``, ``gamma``, ``seed``).
        folder: the run folder to write ``eval.csv`` and ``policy.pt`` to, or None.
        satisfaction: the satisfaction rate of the early stop.
        consecutive: evaluations in a row that must reach it.
    """

    def __init__(self, make_env, options, *, folder=None, satisfaction: float = 0.9, consecutive: int = 2) -> None:
        if not 0.0 <= satisfaction <= 1.0:
            raise ValueError(f"satisfaction must lie in [0, 1], got {satisfaction}")
        if consecutive < 1:
            raise ValueError(f"consecutive must be at least 1, got {consecutive}")
        self.make_env, self.cfg, self.folder = make_env, options, folder
        self.satisfaction, self.consecutive = float(satisfaction), int(consecutive)
        self.steps = int(options.eval_steps) if options.eval_steps > 0 else int(options.steps)
        self.streak = 0
        self.env = None

    def on_training_start(self, trainer) -> None:
        super().on_training_start(trainer)
        if self.env is None:
            self.env = eval_env(self.make_env, min(int(self.cfg.eval_episodes), 32), self.steps)

    def on_training_end(self, trainer) -> None:
        self.close()

    def close(self) -> None:
        """Close the evaluation env (built again by the next :meth:`on_training_start`)."""
        if self.env is not None:
            self.env.close()
            self.env = None

    def run_evaluation(self, trainer) -> dict:
        """One periodic evaluation: its ``eval.csv`` row, the best-policy record and the early stop."""
        seed = self.seed_of(trainer.evals)
        net = trainer.net
        net.eval()
        try:
            policy = network_policy(net, trainer.shape, self.env, device=trainer.device)
            rates = rollout_env(self.env, policy, episodes=int(self.cfg.eval_episodes), seed=seed,
                                gamma=float(self.cfg.gamma)).rates()
        finally:
            net.train()
        trainer.evals += 1
        self.streak = self.streak + 1 if rates["satisfaction_rate"] >= self.satisfaction else 0
        return self.record(trainer, seed, rates, env_selection_key(rates, self.satisfaction), math.nan,
                           met=self.streak >= self.consecutive)

