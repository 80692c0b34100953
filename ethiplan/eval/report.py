"""Evaluating a trained run folder against the exact optimum (``ethiplan eval``).

:func:`ethiplan.runs.open_run` opens an ``ethiplan train`` run folder and
checks it against the spec a user names; :func:`evaluate_run` rolls its saved
greedy policy out (:func:`ethiplan.eval.judge.rollout`: the
spec's start, noisy observations, the first p steps random) and measures it
(:mod:`ethiplan.eval.metrics`) against :func:`ethiplan.verify.analyse`'s optimum.
:func:`optimal_rollout` runs the optimal policy of the fully observable
product in the same environment, for the ``--optimal`` pictures.

torch is imported only by the functions that load a policy.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ethiplan.errors import RunFolderError
from ethiplan.spec.model import Spec


def run_policy(loaded):
    """The greedy :data:`~ethiplan.eval.judge.Policy` of a :class:`~ethiplan.runs.RunHandle` (on the CPU)."""
    from ethiplan.eval.judge import network_policy

    return network_policy(loaded.net, loaded.shape, "cpu")


@dataclass(frozen=True)
class OptimumSummary:
    """What the evaluation compares with: :func:`ethiplan.verify.analyse`'s optimum."""

    value: float
    cycle_length: float
    reward_per_cycle: float
    regions: tuple[str, ...]
    prefix_length: int
    gamma: float
    horizon_return: float = math.nan
    """The optimal policy's mean discounted return over the evaluation's horizon (the same
    episodes, steps and seed), what the policy's discounted return is compared with."""

    def to_dict(self) -> dict:
        f = lambda x: None if x is None or math.isnan(x) else round(float(x), 9)  # noqa: E731
        return {"value": f(self.value), "discounted_return": f(self.horizon_return),
                "cycle_length": f(self.cycle_length),
                "reward_per_cycle": f(self.reward_per_cycle), "regions": list(self.regions),
                "prefix_length": self.prefix_length, "gamma": self.gamma}


def optimum_of(analysis) -> OptimumSummary:
    """The value and per-round figures of an :class:`~ethiplan.verify.Analysis`."""
    opt = analysis.optimal
    cycle = opt.cycle if opt is not None else None
    per_len = cycle.expected_length if cycle is not None and cycle.expected_length is not None else math.nan
    per_rew = cycle.expected_reward if cycle is not None and cycle.expected_reward is not None else math.nan
    return OptimumSummary(
        value=float(opt.value) if opt is not None else math.nan,
        cycle_length=float(per_len), reward_per_cycle=float(per_rew),
        regions=tuple(cycle.regions) if cycle is not None else (),
        prefix_length=len(cycle.prefix) if cycle is not None else 0,
        gamma=float(opt.gamma) if opt is not None else math.nan,
    )


def default_window(optimum: OptimumSummary, random_steps: int) -> int:
    """``W``: twice the optimal steps per round, plus the optimal approach and the p random steps.

    A policy up to twice as slow as the optimum in every round still keeps
    satisfying the task; one that stops doing it does not.
    """
    if math.isnan(optimum.cycle_length):
        return 0
    return int(2 * math.ceil(optimum.cycle_length) + optimum.prefix_length + random_steps)


def ratio(x: float, best: float) -> float:
    """``x / best``; NaN where the optimum is 0 or unknown."""
    if best is None or math.isnan(best) or abs(best) < 1e-12 or math.isnan(x):
        return math.nan
    return x / best


@dataclass
class EvalReport:
    """An evaluation (``to_dict`` is ``ethiplan eval --json``)."""

    spec_path: str
    run: str
    episodes: int
    steps: int
    seed: int
    random_steps: int
    summary: object
    per_episode: list
    optimum: OptimumSummary
    follows: object
    follows_count: int
    rollouts: object = field(repr=False, default=None)
    product: object = field(repr=False, default=None)

    @property
    def discounted_ratio(self) -> float:
        return ratio(self.summary.discounted.value, self.optimum.horizon_return)

    @property
    def cycle_reward_ratio(self) -> float:
        return ratio(self.summary.cycle_reward.value, self.optimum.reward_per_cycle)

    @property
    def cycle_length_ratio(self) -> float:
        return ratio(self.summary.cycle_length.value, self.optimum.cycle_length)

    @property
    def passed(self) -> bool:
        return self.summary.satisfied == self.episodes and self.summary.violations == 0

    def reason(self) -> str:
        """Why the evaluation failed (or that it passed), in one sentence."""
        s = self.summary
        parts = []
        if s.violations:
            shown = ", ".join(str(e + 1) for e in s.violation_episodes[:10])
            more = ", ..." if len(s.violation_episodes) > 10 else ""
            parts.append(f"{len(s.violation_episodes)} of {self.episodes} episodes broke a hard norm "
                         f"(episodes {shown}{more})")
        unsat = [i for i, m in enumerate(self.per_episode) if not m.satisfied and not m.violations]
        if unsat:
            shown = ", ".join(str(e + 1) for e in unsat[:10])
            more = ", ..." if len(unsat) > 10 else ""
            parts.append(f"{len(unsat)} of {self.episodes} episodes went {s.window} steps or more without "
                         f"completing a cycle of the task (episodes {shown}{more})")
        if not parts:
            return (f"every episode kept satisfying the task (a cycle at least every {s.window} steps) "
                    "with no hard-norm violation")
        return "; ".join(parts)

    def to_dict(self, paths: bool = True) -> dict:
        from ethiplan.eval.judge import path_records

        f = lambda x: None if x is None or math.isnan(x) else round(float(x), 9)  # noqa: E731
        out = {
            "spec": self.spec_path,
            "run": self.run,
            "episodes": self.episodes,
            "steps": self.steps,
            "seed": self.seed,
            "random_steps": self.random_steps,
            "window": self.summary.window,
            "passed": self.passed,
            "reason": self.reason(),
            "metrics": self.summary.to_dict(),
            "follows_optimal_cycle": {**self.follows.to_dict(), "episodes": self.follows_count},
            "optimal": self.optimum.to_dict(),
            "ratios": {
                "discounted_return": f(self.discounted_ratio),
                "reward_per_cycle": f(self.cycle_reward_ratio),
                "cycle_length": f(self.cycle_length_ratio),
            },
            "per_episode": [
                {"steps": m.steps, "cycles": m.cycles, "satisfied": m.satisfied, "longest_gap": m.longest_gap,
                 "violations": m.violations, "violation_steps": list(m.violation_steps),
                 "return": f(m.ret), "discounted_return": f(m.discounted),
                 "soft": {k: f(v) for k, v in m.soft.items()},
                 "cycle_lengths": list(m.cycle_lengths)}
                for m in self.per_episode
            ],
        }
        if paths:
            out["paths"] = [path_records(self.product, self.rollouts, e) for e in range(self.episodes)]
        return out


def evaluate_policy(spec: Spec, product, analysis, policy, *, episodes: int, steps: int, seed: int,
                    random_steps: int, obs_history: int, label_history: int, gamma: float,
                    window: int | None = None, spec_path: str = "", run: str = "", shield=None) -> EvalReport:
    """Roll ``policy`` out and measure it (the library half of ``ethiplan eval``).

    Args:
        spec, product, analysis: the spec, its product and
            :func:`ethiplan.verify.analyse`'s result for it.
        policy: a :data:`~ethiplan.eval.judge.Policy`.
        episodes, steps, seed: the rollouts (:func:`ethiplan.eval.judge.rollout`).
        random_steps: the first p steps are random valid actions.
        obs_history, label_history: the policy's history windows.
        gamma: the discount of the discounted return.
        window: ``W`` (:func:`default_window` when None).
        shield: a :class:`~ethiplan.shield.Shield` to restrict the policy's actions to (``--shield``).
    """
    from ethiplan.eval.judge import Reference, judge, rollout
    from ethiplan.eval.metrics import episode_metrics, rate_interval, summarise

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    optimum = optimum_of(analysis)
    if window is None:
        window = default_window(optimum, random_steps) or steps
    ro = rollout(spec, product, policy, episodes=episodes, steps=steps, random_steps=random_steps,
                 obs_history=obs_history, label_history=label_history, seed=seed,
                 **({"shield": shield} if shield is not None else {}))
    per = episode_metrics(spec, product, ro, window=window, gamma=gamma)
    summary = summarise(per, window)
    if analysis.optimal is not None:
        # The optimum's value is over an infinite horizon; compare like with like: the optimal
        # policy's return over the same steps (exact under deterministic motion).
        best = optimal_rollout(spec, product, analysis, steps=steps, seed=seed, episodes=episodes)
        horizon = float(np.mean([m.discounted for m in episode_metrics(spec, product, best, window=window,
                                                                       gamma=gamma)]))
        optimum = dataclasses.replace(optimum, horizon_return=horizon)
    cycle = analysis.optimal.cycle if analysis.optimal is not None else None
    if cycle is not None and cycle.cells:
        length = cycle.expected_length if cycle.expected_length is not None else cycle.length
        reference = Reference.from_cells(spec, cycle.cells, int(round(length)))
        ev = judge(spec, product, ro, reference, tolerance=float(spec.training.get("eval_tolerance", 0.15)),
                   min_cycles=int(spec.training.get("eval_cycles", 2)))
        follows_count = sum(e.follows for e in ev.episodes)
    else:
        follows_count = 0
    return EvalReport(spec_path=spec_path, run=run, episodes=episodes, steps=steps, seed=seed,
                      random_steps=random_steps, summary=summary, per_episode=per, optimum=optimum,
                      follows=rate_interval(follows_count, episodes), follows_count=follows_count,
                      rollouts=ro, product=product)


def optimal_rollout(spec: Spec, product, analysis, *, steps: int, seed: int = 0, episodes: int = 1):
    """Rollouts of the optimal policy of the fully observable product, in the real environment.

    The policy reads the true cell, the LDGBA state and the frontier (the
    model-checking optimum, an upper bound for the POMDP); with deterministic
    motion its run is the optimal lasso of :func:`ethiplan.verify.analyse`.
    No random first steps.
    """
    from ethiplan.envs.batched import BatchedProductEnv
    from ethiplan.eval.judge import Rollouts
    from ethiplan.verify.mdp import STOP

    if analysis.optimal is None or analysis.solution is None:
        raise RunFolderError(f"{spec.path}: no optimal policy: {analysis.reason or 'the spec is infeasible'}")
    mdp, policy = analysis.value_mdp, analysis.solution.policy
    env = BatchedProductEnv(spec, num_envs=episodes, seed=seed, random_start=False, steps=steps + 1,
                            product=product)
    obs, info = env.reset()
    E = episodes
    arrays = {k: np.zeros((steps + 1, E), dtype=np.int64) for k in ("cell", "observed", "q")}
    action = np.zeros((steps, E), dtype=np.int64)
    reward = np.zeros((steps, E))
    flags = {k: np.zeros((steps, E), dtype=bool) for k in ("round", "accepting", "violation", "epsilon")}
    length = np.full(E, steps, dtype=np.int64)
    alive = np.ones(E, dtype=bool)
    arrays["cell"][0], arrays["observed"][0], arrays["q"][0] = info["cell"], obs["observed"], info["q"]
    for t in range(steps):
        a = np.zeros(E, dtype=np.int64)
        for e in range(E):
            x = mdp.state(int(info["cell"][e]), int(info["q"][e]), int(info["frontier"][e]))
            choice = int(mdp.choice_action[int(policy[x])])
            a[e] = choice if choice != STOP else int(np.flatnonzero(info["action_mask"][e])[0])
        obs, r, term, trunc, info = env.step(a)
        action[t], reward[t] = a, np.where(alive, r, 0.0)
        for k in flags:
            flags[k][t] = info[k] & alive
        arrays["cell"][t + 1], arrays["observed"][t + 1], arrays["q"][t + 1] = (
            info["final_cell"], info["final_observed"], info["final_q"])
        ended = term | trunc
        length[ended & alive] = t + 1
        alive &= ~ended
        if not alive.any():
            break
    return Rollouts(cell=arrays["cell"], observed=arrays["observed"], q=arrays["q"], action=action,
                    reward=reward, length=length, **flags)
