"""Evaluating a trained run folder against the exact optimum (``ethiplan eval``).

:func:`ethiplan.runs.open_run` opens an ``ethiplan train`` run folder and
checks it against the spec a user names; :func:`evaluate_policy` rolls its saved
greedy policy out (:func:`ethiplan.envs.rollout.rollout_spec` with
:class:`~ethiplan.agent.policy.NetworkPolicy`: the spec's start, noisy
observations, the first p steps random) and judges it
(:mod:`ethiplan.eval.episodes`) against :func:`ethiplan.verify.analyse`'s
optimum, whose policy (:class:`~ethiplan.verify.policy.OptimalPolicy`) runs in
the same environment.

torch is imported only by the functions that load a policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ethiplan.eval.episodes import (
    OFF_CYCLE,
    Assessment,
    Reference,
    Summary,
    assess,
    criteria_for,
    reference_for,
    split_episodes,
)
from ethiplan.eval.stats import json_number
from ethiplan.spec.model import Spec


def ratio(x: float, best: float) -> float:
    """``x / best``; NaN where the optimum is 0 or unknown."""
    if best is None or math.isnan(best) or abs(best) < 1e-12 or math.isnan(x):
        return math.nan
    return x / best


def _trap_causes(guesses: int, lost: int, untold: int) -> str:
    """Why episodes entered the trap with every hard norm kept, in words."""
    if guesses and not (lost or untold):
        return "on a wrong epsilon-jump of the automaton, the task still possible"
    if lost and not (guesses or untold):
        return "the task no longer possible"
    if untold and not (guesses or lost):
        return "the cause untold: the automaton is too large to monitor"
    named = [f"{guesses} on a wrong epsilon-jump" if guesses else "",
             f"{lost} with the task no longer possible" if lost else "",
             f"{untold} of an untold cause (the automaton is too large to monitor)" if untold else ""]
    return ", ".join(n for n in named if n)


def _shown(indices, limit: int = 10) -> str:
    return ", ".join(str(e + 1) for e in indices[:limit]) + (", ..." if len(indices) > limit else "")


@dataclass
class EvalReport:
    """An evaluation of a policy against the exact optimum (``to_dict`` is ``ethiplan eval --json``)."""

    spec_path: str
    run: str
    steps: int
    seed: int
    random_steps: int
    assessment: Assessment
    horizon_return: float
    """the optimal policy's mean discounted return over the same episodes, steps and seed"""
    rollouts: object = field(repr=False, default=None)
    product: object = field(repr=False, default=None)
    selected: dict | None = None
    """the ``eval.csv`` row of the training evaluation that selected the policy (run folders)"""

    @property
    def summary(self) -> Summary:
        return self.assessment.summary

    @property
    def reference(self) -> Reference:
        return self.assessment.reference

    @property
    def episodes(self) -> int:
        return self.summary.episodes

    @property
    def discounted_ratio(self) -> float:
        return ratio(self.summary.discounted.value, self.horizon_return)

    @property
    def cycle_reward_ratio(self) -> float:
        return ratio(self.summary.lap_reward.value, self.reference.round_reward)

    @property
    def cycle_length_ratio(self) -> float:
        return ratio(self.summary.lap_length.value, self.reference.round_length)

    @property
    def distinct_episodes(self) -> int:
        """Episodes that differ in a cell, an observation or an action: with exact motion and
        observations and no random steps, every episode from one start is the same run."""
        ro = self.rollouts
        if ro is None:
            return self.episodes
        runs = set()
        for e in range(ro.episodes):
            n = int(ro.length[e])
            runs.add(ro.cell[:n + 1, e].tobytes() + ro.observed[:n + 1, e].tobytes() + ro.action[:n, e].tobytes())
        return len(runs)

    def off_cycle(self) -> dict[str, list[int]]:
        """The episodes that satisfy the task off the optimal cycle, by kind of reason
        (:data:`~ethiplan.eval.episodes.OFF_CYCLE`'s keys, in its order; kinds with none left out)."""
        kinds: dict[str, list[int]] = {kind: [] for kind in OFF_CYCLE}
        for e, v in zip(self.assessment.episodes, self.assessment.verdicts):
            if v.off_cycle:
                kinds[v.off_cycle].append(e.index)
        return {kind: episodes for kind, episodes in kinds.items() if episodes}

    @property
    def passed(self) -> bool:
        return self.summary.satisfied == self.episodes and self.summary.violations == 0

    def reason(self) -> str:
        """Why the evaluation failed (or that it passed), in one sentence."""
        s = self.summary
        parts = []
        if s.violations:
            parts.append(f"{len(s.violation_episodes)} of {self.episodes} episodes broke a hard norm "
                         f"(episodes {_shown(s.violation_episodes)})")
        if s.failure_episodes:
            causes = [e.failure for e in self.assessment.episodes if e.failures]
            why = _trap_causes(causes.count("guess"), causes.count("task"), causes.count("trap"))
            parts.append(f"{len(s.failure_episodes)} of {self.episodes} episodes entered the automaton's trap "
                         f"without breaking a hard norm ({why}; episodes {_shown(s.failure_episodes)})")
        unsat = [e.index for e, v in zip(self.assessment.episodes, self.assessment.verdicts)
                 if not v.satisfied and not e.violations and not e.failures]
        if unsat:
            parts.append(f"{len(unsat)} of {self.episodes} episodes went {s.window} steps or more without "
                         f"completing a cycle of the task (episodes {_shown(unsat)})")
        if not parts:
            return (f"every episode kept satisfying the task (a cycle at least every {s.window} steps) "
                    "with no hard-norm violation")
        return "; ".join(parts)

    def to_dict(self, paths: bool = True) -> dict:
        f = json_number
        s = self.summary
        out = {
            "spec": self.spec_path,
            "run": self.run,
            "episodes": self.episodes,
            "distinct_episodes": self.distinct_episodes,
            "steps": self.steps,
            "seed": self.seed,
            "random_steps": self.random_steps,
            "window": s.window,
            "passed": self.passed,
            "reason": self.reason(),
            "metrics": s.to_dict(),
            "follows_optimal_cycle": {**s.follows.to_dict(), "episodes": s.follows_count},
            "off_optimal_cycle": {kind: len(episodes) for kind, episodes in self.off_cycle().items()},
            "optimal": {**self.reference.to_dict(), "discounted_return": f(self.horizon_return)},
            "ratios": {
                "discounted_return": f(self.discounted_ratio),
                "reward_per_cycle": f(self.cycle_reward_ratio),
                "cycle_length": f(self.cycle_length_ratio),
            },
            "selected_by": self.selected,
            "per_episode": [
                {"steps": e.steps, "cycles": len(e.rounds), "satisfied": v.satisfied, "follows": v.follows,
                 "reason": v.reason, "longest_gap": e.longest_gap, "violations": e.violations,
                 "violation_steps": list(e.violation_steps), "trap_steps": list(e.failure_steps),
                 "trap_cause": e.failure or None, "return": f(e.ret),
                 "discounted_return": f(e.discounted), "soft": {k: f(x) for k, x in e.soft.items()},
                 "cycle_lengths": [lap.moves for lap in e.laps]}
                for e, v in zip(self.assessment.episodes, self.assessment.verdicts)
            ],
        }
        if paths:
            out["paths"] = [path_records(self.product, self.rollouts, e) for e in range(self.episodes)]
        return out


def path_records(product, rollouts, episode: int) -> list[dict]:
    """One episode's path as plain data: the start, then one record per step.

    Each record: ``cell`` and ``observed`` as [row, col], ``q``, ``action``
    (its name; None for the start) and ``reward``.
    """
    cells = product.pomdp.cells
    n = int(rollouts.length[episode])
    out = [{"cell": list(cells[rollouts.cell[0, episode]]),
            "observed": list(cells[rollouts.observed[0, episode]]),
            "q": int(rollouts.q[0, episode]), "action": None, "reward": 0.0}]
    for t in range(n):
        out.append({
            "cell": list(cells[rollouts.cell[t + 1, episode]]),
            "observed": list(cells[rollouts.observed[t + 1, episode]]),
            "q": int(rollouts.q[t + 1, episode]),
            "action": product.action_name(int(rollouts.action[t, episode])),
            "reward": float(rollouts.reward[t, episode]),
        })
    return out


def evaluate_policy(spec: Spec, product, analysis, policy, *, episodes: int, steps: int, seed: int,
                    random_steps: int, gamma: float,
                    window: int | None = None, spec_path: str = "", run: str = "", shield=None,
                    selected: dict | None = None) -> EvalReport:
    """Roll ``policy`` out and judge it against the optimum (the library half of ``ethiplan eval``).

    Args:
        spec, product, analysis: the spec, its product and
            :func:`ethiplan.verify.analyse`'s result for it.
        policy: a :class:`~ethiplan.envs.rollout.Policy` (e.g.
            :class:`~ethiplan.agent.policy.NetworkPolicy`, which owns its history windows).
        episodes, steps, seed: the rollouts (:func:`ethiplan.envs.rollout.rollout_spec`).
        random_steps: the first p steps are random valid actions.
        gamma: the discount of the discounted return.
        window: ``W`` (:func:`~ethiplan.eval.episodes.default_window` when None).
        shield: a :class:`~ethiplan.shield.Shield` to restrict the policy's actions to (``--shield``).
        selected: the training evaluation that chose the policy, reported as is.
    """
    from ethiplan.envs.rollout import rollout_spec
    from ethiplan.verify.policy import OptimalPolicy

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    reference = reference_for(spec, product, analysis)
    training = spec.training or {}
    criteria = criteria_for(reference, random_steps, tolerance=float(training.get("eval_tolerance", 0.15)),
                            min_cycles=int(training.get("eval_cycles", 2)), window=window, steps=steps)
    ro = rollout_spec(spec, product, policy, episodes=episodes, steps=steps, random_steps=random_steps,
                      seed=seed, shield=shield)
    assessment = assess(spec, product, ro, reference, criteria, gamma=gamma)
    horizon = math.nan
    if analysis.optimal is not None:
        # The optimum's value is over an infinite horizon; compare like with like: the optimal
        # policy's return over the same steps (exact under deterministic motion).
        best = rollout_spec(spec, product, OptimalPolicy(analysis), episodes=episodes, steps=steps, seed=seed)
        horizon = float(np.mean([e.discounted for e in split_episodes(spec, product, best, gamma=gamma)]))
    return EvalReport(spec_path=spec_path, run=run, steps=steps, seed=seed, random_steps=random_steps,
                      assessment=assessment, horizon_return=horizon, rollouts=ro, product=product,
                      selected=selected)
