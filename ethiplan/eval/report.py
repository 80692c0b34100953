"""Evaluating a trained run folder against the exact optimum (``ethiplan eval``).

:func:`load_run` opens an ``ethiplan train`` run folder and checks it against
the spec a user names (the run's ``spec.eth`` must describe the same model:
map, start, labels, actions, motion, observation, task, norms, rewards; the
name, the comments and the ``training`` table may differ), :func:`evaluate_run`
rolls its saved greedy policy out (:func:`ethiplan.envs.rollout.rollout_spec`
with :class:`~ethiplan.agent.policy.NetworkPolicy`: the spec's start, noisy
observations, the first p steps random) and measures it
(:mod:`ethiplan.eval.metrics`) against :func:`ethiplan.verify.analyse`'s optimum,
whose policy (:class:`~ethiplan.verify.policy.OptimalPolicy`) runs in the same
environment.

torch is imported only by the functions that load a policy.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ethiplan.errors import RunFolderError
from ethiplan.spec.model import Spec

MODEL_FIELDS = ("grid", "start", "labels", "actions", "motion", "observation", "task", "hard", "soft", "rewards")
"""The parts of a spec a trained policy depends on (compared by :func:`spec_differences`)."""


def _model_view(spec: Spec, name: str):
    value = getattr(spec, name)
    if name == "labels":
        return tuple((label.name, label.regions) for label in value)
    if name == "task":
        return value.text
    if name == "hard":
        return tuple(h.text for h in value)
    if name == "soft":
        return tuple((s.label, s.reward) for s in value)
    return value


def spec_differences(a: Spec, b: Spec) -> list[str]:
    """The :data:`MODEL_FIELDS` in which two specs differ (empty: the same model)."""
    return [name for name in MODEL_FIELDS if _model_view(a, name) != _model_view(b, name)]


@dataclass
class LoadedRun:
    """A run folder opened for evaluation."""

    path: Path
    net: object
    shape: object
    config: dict
    obs_history: int
    label_history: int
    gamma: float


def _int_option(config: dict, key: str, default: int, where: Path) -> int:
    value = config.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise RunFolderError(f"{where}: corrupt ({key} must be a positive integer, got {value!r})")
    return value


def load_run(run: str | Path, spec: Spec, product) -> LoadedRun:
    """Open the run folder ``run`` trained on ``spec`` (see the module docstring).

    Raises:
        RunFolderError: the folder or one of its files is missing or corrupt,
            it was trained on another model than ``spec``, or its network does
            not fit the spec's product.
    """
    from ethiplan.agent.checkpoint import CONFIG, POLICY, RunFolder, load_policy
    from ethiplan.errors import SpecError
    from ethiplan.spec import parse_spec

    path = Path(run)
    if not path.is_dir():
        raise RunFolderError(f"{path}: no such run folder (train one with `ethiplan train SPEC --out {path}`)")
    folder = RunFolder(path)
    source = folder.read_spec_source()
    try:
        trained = parse_spec(source, str(path / "spec.eth"))
    except SpecError as err:
        raise RunFolderError(f"{path}/spec.eth: corrupt, it does not parse:\n{err}") from None
    differ = spec_differences(trained, spec)
    if differ:
        raise RunFolderError(
            f"{path}: the run was trained on another spec than {spec.path} "
            f"(its spec.eth differs in: {', '.join(differ)}); evaluate it with {path}/spec.eth, "
            "or train on this spec")
    config = folder.read_config()
    where = path / CONFIG
    obs_history = _int_option(config, "obs_history", 5, where)
    label_history = _int_option(config, "label_history", 3, where)
    gamma = config.get("gamma", spec.training.get("gamma", 0.95))
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0 < gamma <= 1:
        raise RunFolderError(f"{where}: corrupt (gamma must lie in (0, 1], got {gamma!r})")
    net, shape = load_policy(path / POLICY)
    expected = {"num_cells": product.num_cells, "num_actions": product.num_actions,
                "num_label_bits": len(spec.label_names), "obs_history": obs_history,
                "label_history": label_history}
    wrong = [f"{k} {getattr(shape, k)} (the spec needs {v})" for k, v in expected.items()
             if getattr(shape, k) != v]
    if wrong:
        raise RunFolderError(f"{path / POLICY}: the network does not fit the spec: " + ", ".join(wrong))
    return LoadedRun(path, net, shape, config, obs_history, label_history, float(gamma))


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
                    random_steps: int, gamma: float,
                    window: int | None = None, spec_path: str = "", run: str = "", shield=None) -> EvalReport:
    """Roll ``policy`` out and measure it (the library half of ``ethiplan eval``).

    Args:
        spec, product, analysis: the spec, its product and
            :func:`ethiplan.verify.analyse`'s result for it.
        policy: a :class:`~ethiplan.envs.rollout.Policy` (e.g. a
            :class:`~ethiplan.agent.policy.NetworkPolicy`, which owns its history windows).
        episodes, steps, seed: the rollouts (:func:`ethiplan.envs.rollout.rollout_spec`).
        random_steps: the first p steps are random valid actions.
        gamma: the discount of the discounted return.
        window: ``W`` (:func:`default_window` when None).
        shield: a :class:`~ethiplan.shield.Shield` to restrict the policy's actions to (``--shield``).
    """
    from ethiplan.envs.rollout import rollout_spec
    from ethiplan.eval.judge import Reference, judge
    from ethiplan.eval.metrics import episode_metrics, rate_interval, summarise
    from ethiplan.verify.policy import OptimalPolicy

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    optimum = optimum_of(analysis)
    if window is None:
        window = default_window(optimum, random_steps) or steps
    ro = rollout_spec(spec, product, policy, episodes=episodes, steps=steps, random_steps=random_steps,
                      seed=seed, shield=shield)
    per = episode_metrics(spec, product, ro, window=window, gamma=gamma)
    summary = summarise(per, window)
    if analysis.optimal is not None:
        # The optimum's value is over an infinite horizon; compare like with like: the optimal
        # policy's return over the same steps (exact under deterministic motion).
        best = rollout_spec(spec, product, OptimalPolicy(analysis), episodes=episodes, steps=steps, seed=seed)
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
