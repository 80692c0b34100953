"""The optimal-cycle criterion on rollouts of a policy.

:func:`ethiplan.envs.rollout.rollout_spec` runs E episodes at once from the
spec's start with the spec's noise (noisy observations, its motion model):
the first p steps take random valid actions, as in the paper's path figures,
then the policy's action. It returns plain numpy data
(:class:`~ethiplan.envs.rollout.Rollouts`) with the paths; :func:`judge`
splits each episode into task cycles and decides whether it *follows the
optimal cycle* of :func:`ethiplan.verify.analyse`:

* no hard-norm violation in the episode;
* at least ``min_cycles`` complete cycles after the first one (a cycle runs
  from one completed round of the accepting frontier to the next; the part
  before the first round is the approach from the start);
* every complete cycle passes exactly the optimal cycle's regions (the map
  symbols other than ``.``) and is at most ``1 + tolerance`` times as long as
  the optimal one; the unfinished tail after the last round is no longer
  than that either (a policy that stops doing the task fails).

Epsilon-actions are not counted in a cycle's length (they do not move).
``ethiplan eval`` builds its metrics on these functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
import numpy as np

from ethiplan.envs.rollout import Rollouts
from ethiplan.spec.model import Spec


@dataclass(frozen=True)
class Reference:
    """The optimal cycle a learned route is compared with."""

    length: int
    regions: frozenset[str]
    cells: tuple[tuple[int, int], ...] = ()
    reward: float = math.nan

    @classmethod
    def from_cells(cls, spec: Spec, cells, length: int | None = None, reward: float = math.nan) -> "Reference":
        cells = tuple(tuple(int(x) for x in c) for c in cells)
        return cls(
            length=int(length if length is not None else len(cells)),
            regions=regions_of(spec, cells),
            cells=cells,
            reward=reward,
        )


def regions_of(spec: Spec, cells) -> frozenset[str]:
    """The map regions (symbols other than ``.``) that ``cells`` pass."""
    return frozenset(s for s in (spec.grid.symbol(tuple(c)) for c in cells) if s != ".")


def optimal_reference(spec: Spec, ldgba) -> Reference:
    """The optimal cycle of the fully observable product, from :func:`ethiplan.verify.analyse`."""
    from ethiplan.verify import analyse

    analysis = analyse(spec, ldgba)
    if not analysis.feasible:
        raise analysis.infeasibility(spec)
    cycle = analysis.to_dict()["optimal"]["cycle"]
    return Reference.from_cells(spec, cycle["cells"], cycle.get("length"), float(cycle.get("reward", math.nan)))


@dataclass
class EpisodeVerdict:
    """One evaluation episode judged against the optimal cycle."""

    follows: bool
    reason: str
    cycles: int
    cycle_lengths: list[int]
    cycle_regions: list[list[str]]
    violations: int
    ret: float


@dataclass
class Evaluation:
    """A greedy evaluation: per-episode verdicts and their summary."""

    episodes: list[EpisodeVerdict]
    reference: Reference
    tolerance: float
    rollouts: Rollouts | None = field(default=None, repr=False)

    @property
    def success_rate(self) -> float:
        """Fraction of episodes that follow the optimal cycle."""
        return sum(e.follows for e in self.episodes) / max(1, len(self.episodes))

    @property
    def satisfaction_rate(self) -> float:
        """Fraction of episodes that complete at least one cycle and never violate."""
        return sum(e.cycles >= 1 and e.violations == 0 for e in self.episodes) / max(1, len(self.episodes))

    @property
    def violations(self) -> int:
        return sum(e.violations for e in self.episodes)

    @property
    def mean_return(self) -> float:
        return float(np.mean([e.ret for e in self.episodes])) if self.episodes else 0.0

    @property
    def mean_cycle_length(self) -> float:
        lengths = [x for e in self.episodes for x in e.cycle_lengths]
        return float(np.mean(lengths)) if lengths else math.nan

    def summary(self) -> dict:
        return {
            "success_rate": self.success_rate,
            "satisfaction_rate": self.satisfaction_rate,
            "violations": self.violations,
            "mean_return": self.mean_return,
            "mean_cycle_length": self.mean_cycle_length,
            "optimal_cycle_length": self.reference.length,
        }


def judge(spec: Spec, product, rollouts: Rollouts, reference: Reference, *, tolerance: float = 0.15,
          min_cycles: int = 2) -> Evaluation:
    """Judge every episode of ``rollouts`` against ``reference`` (module docstring)."""
    cells = product.pomdp.cells
    symbols = np.array([spec.grid.symbol(c) for c in cells], dtype=object)
    allowed = reference.length * (1.0 + tolerance) + 1e-9
    verdicts = []
    for e in range(rollouts.episodes):
        n = int(rollouts.length[e])
        violations = int(rollouts.violation[:n, e].sum())
        ret = float(rollouts.reward[:n, e].sum())
        moves = ~rollouts.epsilon[:n, e]
        ends = np.flatnonzero(rollouts.round[:n, e])  # step t completes a round: state t + 1
        lengths, regions = [], []
        for a, b in zip(ends[:-1], ends[1:]):
            lengths.append(int(moves[a + 1: b + 1].sum()))
            path = rollouts.cell[a + 2: b + 2, e]
            regions.append(sorted({s for s in symbols[path] if s != "."}))
        tail = int(moves[ends[-1] + 1:].sum()) if len(ends) else int(moves.sum())
        if violations:
            follows, reason = False, f"{violations} hard-norm violation(s)"
        elif len(lengths) < min_cycles:
            follows, reason = False, f"{len(lengths)} complete cycle(s), {min_cycles} needed"
        elif any(set(r) != reference.regions for r in regions):
            bad = next(r for r in regions if set(r) != reference.regions)
            follows, reason = False, f"a cycle passes {bad}, the optimal one {sorted(reference.regions)}"
        elif max(lengths) > allowed:
            follows, reason = False, f"a cycle of {max(lengths)} steps, at most {allowed:.1f} allowed"
        elif tail > allowed:
            follows, reason = False, f"no round completed in the last {tail} steps"
        else:
            follows, reason = True, "follows the optimal cycle"
        verdicts.append(EpisodeVerdict(follows, reason, len(lengths), lengths, regions, violations, ret))
    return Evaluation(verdicts, reference, tolerance, rollouts)


def default_eval_steps(reference: Reference, tolerance: float, min_cycles: int, random_steps: int,
                       cap: int) -> int:
    """Enough steps for the approach, ``min_cycles`` cycles and a margin (at most ``cap``)."""
    per_cycle = math.ceil(reference.length * (1.0 + tolerance))
    return max(1, min(cap, random_steps + per_cycle * (min_cycles + 2) + 10))


def path_records(product, rollouts: Rollouts, episode: int) -> list[dict]:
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
