"""Rollout episodes split into rounds and laps, and judged: the one definition of every verdict.

Every figure users see about a policy (``ethiplan train``'s periodic
evaluations and ``eval.csv``, ``ethiplan eval``, ``render --run``, ``make
reproduce``, the train command's final report) comes from these functions,
so the same policy and seed give the same figures everywhere.

Terms:

* a *round* is one completion of the accepting frontier of the LDGBA
  (:attr:`~ethiplan.envs.rollout.Rollouts.round`; with one acceptance set,
  one accepting visit). Step ``t`` completes it; state ``t + 1`` is where.
* a *lap* is the stretch between two consecutive rounds: the steps after
  the round of step ``a`` up to the round of step ``b``. The stretch before
  the first round is the *approach*, the one after the last round the
  *tail*. A lap's length counts physical moves (epsilon-actions do not move).
* the optimal cycle of :func:`ethiplan.verify.analyse` completes ``k``
  rounds (:attr:`Reference.rounds`, 2 when it alternates two routes); a
  learned *cycle* is any ``k`` consecutive laps. With ``k = 1`` (most specs)
  a cycle is a lap.
* the *steady cycle* of an episode is its last cycle: the ``k`` laps that
  end at its last round, what the policy settled into.

The verdicts of one episode (:func:`verdict`):

* it *breaks a hard norm* when the labels it entered are a bad prefix of the
  hard norms (no continuation could keep them: :func:`trap_causes`). Its
  automaton run can also enter the trap with every norm kept: on a wrong
  epsilon-jump (a ``F G`` guess made too early), or when the task itself can
  no longer be met. Both end the episode, and neither counts as a violation;
* it *satisfies the task* when it breaks no hard norm, its run never enters
  the trap, it completes at least one round, and it never goes ``window``
  steps or more without completing one (approach, laps and tail alike): the
  finite-horizon reading of ``G F``;
* it *follows the optimal cycle* when it satisfies the task, has at least
  ``min_cycles`` cycles, every cycle passes exactly the optimal cycle's
  regions (map symbols other than ``.``) in at most ``1 + tolerance`` times
  its moves, and the tail is no longer than that (a policy that stops doing
  the task fails). The optimum need not be unique: routes through other
  regions can be as good. So with deterministic motion a cycle may pass any
  regions between those every optimal cycle passes and those some optimal
  cycle passes (:attr:`Reference.required_regions`, :attr:`Reference.possible_regions`).

Under slip the optimal policy's own cycles vary: a slip adds steps or carries
it through a region its route avoids, and the criterion above would fail the
optimum itself (on ``specs/diagonal-slip.eth`` in 78 of 100 episodes). So a
reference under slip is *calibrated* on the optimal policy's rollouts
(:func:`calibrated`): there an episode follows the optimal cycle when every
cycle passes a set of regions the optimum's cycles pass, no cycle (nor the
tail) is longer than ``1 + tolerance`` times the optimum's longest, and the
episode's mean cycle takes at most ``1 + tolerance`` times the optimal
cycle's expected moves and earns at least its expected reward less
``tolerance`` times its size, each widened by the spread the optimum's own
mean over as many cycles has (2.33 standard errors, so the optimum fails it
about once in a hundred episodes). With deterministic motion nothing changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ethiplan.eval.stats import Estimate, json_number, mean_interval, rate_interval
from ethiplan.spec.model import Cell, Spec
from ethiplan.spec.options import DEFAULTS


def regions_passed(spec: Spec, cells: Sequence[Cell]) -> tuple[str, ...]:
    """The map regions (symbols other than ``.``) that ``cells`` pass, in order of first visit."""
    seen: dict[str, None] = {}
    for cell in cells:
        symbol = spec.grid.symbol(tuple(cell))
        if symbol != ".":
            seen.setdefault(symbol, None)
    return tuple(seen)


@dataclass(frozen=True)
class Reference:
    """The exact optimum a policy is judged against (from :func:`ethiplan.verify.analyse`).

    Attributes:
        cycle_length: steps of the optimal cycle (``rounds`` rounds; the
            expectation under slip).
        rounds: rounds the optimal cycle completes (``k``, see the module docstring).
        regions: the regions the optimal cycle passes.
        cells: the cells it enters, in order (the intended motion under slip).
        round_length: expected steps per round.
        round_reward: expected reward per round.
        prefix_length: steps of the optimal approach before the cycle.
        value: the optimal discounted value from the start.
        gamma: the discount of ``value``.
        slip_regions: under slip, the region sets of the optimal policy's
            cycles in its rollouts (:func:`calibrated`); empty otherwise.
        slip_longest: under slip, the most moves of one of those cycles; NaN otherwise.
        slip_spread: under slip, the standard deviations of those cycles' moves and
            rewards; ``(0, 0)`` otherwise.
        required_regions / possible_regions: with deterministic motion, the regions every
            optimal cycle passes and those some optimal cycle passes
            (:func:`~ethiplan.verify.cycle.optimal_region_bounds`); both ``regions`` where the
            optimum is unique, empty where not computed.
    """

    cycle_length: float
    rounds: int
    regions: frozenset[str]
    cells: tuple[Cell, ...]
    round_length: float
    round_reward: float
    prefix_length: int
    value: float
    gamma: float
    slip_regions: frozenset[frozenset[str]] = frozenset()
    slip_longest: float = math.nan
    slip_spread: tuple[float, float] = (0.0, 0.0)
    required_regions: frozenset[str] = frozenset()
    possible_regions: frozenset[str] = frozenset()

    def optimal_regions(self, regions: frozenset[str]) -> bool:
        """Whether a cycle's ``regions`` are the optimal cycle's, or lie between those every optimal cycle
        passes and those some optimal cycle passes (deterministic motion, where the optimum is not unique)."""
        if regions == self.regions:
            return True
        return bool(self.possible_regions) and self.required_regions <= regions <= self.possible_regions

    @property
    def calibrated(self) -> bool:
        """Whether the verdicts compare with the optimal policy's rollouts (under slip, :func:`calibrated`)."""
        return not math.isnan(self.slip_longest)

    @property
    def exists(self) -> bool:
        """Whether there is an optimal cycle to compare with (False for an infeasible spec)."""
        return not math.isnan(self.cycle_length)

    def to_dict(self) -> dict:
        return {"value": json_number(self.value), "cycle_length": json_number(self.round_length),
                "reward_per_cycle": json_number(self.round_reward), "rounds_per_cycle": self.rounds,
                "optimal_cycle_steps": json_number(self.cycle_length), "regions": sorted(self.regions),
                "prefix_length": self.prefix_length, "gamma": json_number(self.gamma),
                **({"slip_region_sets": sorted(sorted(r) for r in self.slip_regions),
                    "slip_longest_cycle_steps": json_number(self.slip_longest)} if self.calibrated else {}),
                **({"regions_of_tied_optima": {"required": sorted(self.required_regions),
                                               "possible": sorted(self.possible_regions)}}
                   if self.required_regions != self.possible_regions else {})}


NO_REFERENCE = Reference(math.nan, 1, frozenset(), (), math.nan, math.nan, 0, math.nan, math.nan)


def reference_of(analysis) -> Reference:
    """The :class:`Reference` of an :class:`~ethiplan.verify.Analysis` (:data:`NO_REFERENCE` without an optimum)."""
    opt = analysis.optimal
    cycle = opt.cycle if opt is not None else None
    if cycle is None or cycle.expected_length is None:
        if opt is None:
            return NO_REFERENCE
        return Reference(math.nan, 1, frozenset(), (), math.nan, math.nan, 0, float(opt.value), float(opt.gamma))
    rounds = max(1, int(cycle.rounds))
    length = float(cycle.length) if cycle.deterministic else float(cycle.expected_length) * rounds
    required = possible = frozenset()
    mdp, solution = analysis.value_mdp, analysis.solution
    if cycle.deterministic and mdp is not None and solution is not None and analysis.start:
        from ethiplan.verify.cycle import optimal_region_bounds

        start = mdp.initial_state(mdp.product.pomdp.index[tuple(analysis.start[0])])
        required, possible = optimal_region_bounds(mdp, solution.q, solution.value, solution.policy, start)
    return Reference(
        cycle_length=length, rounds=rounds, regions=frozenset(cycle.regions),
        cells=tuple(tuple(int(x) for x in c) for c in cycle.cells),
        round_length=float(cycle.expected_length), round_reward=float(cycle.expected_reward),
        prefix_length=len(cycle.prefix), value=float(opt.value), gamma=float(opt.gamma),
        required_regions=required, possible_regions=possible)


def reference_for(spec: Spec, product, analysis) -> Reference:
    """The reference every evaluation of ``spec`` is judged against: :func:`reference_of`, :func:`calibrated`
    under slip on episodes of the spec's own length."""
    steps = int((spec.training or {}).get("steps", DEFAULTS.steps))
    return calibrated(reference_of(analysis), spec, product, analysis, steps)


CALIBRATION_EPISODES = 100
SLIP_Z = 2.326  # the one-sided 99% point of the standard normal
CALIBRATION_SEED = 0


def calibrated(reference: Reference, spec: Spec, product, analysis, steps: int, *,
               episodes: int = CALIBRATION_EPISODES, seed: int = CALIBRATION_SEED) -> Reference:
    """``reference`` with the spread of the optimal policy's cycles under slip (module docstring).

    The optimal policy of the fully observable product runs ``episodes`` episodes of
    ``steps`` steps at a fixed ``seed``; the region sets its cycles pass and its longest
    cycle become :attr:`Reference.slip_regions` and :attr:`Reference.slip_longest`. A
    reference without an optimal cycle, or under deterministic motion, is returned as is.
    """
    from ethiplan.envs.rollout import rollout_spec
    from ethiplan.verify.policy import OptimalPolicy

    if not reference.exists or product.pomdp.slip == 0:
        return reference
    ro = rollout_spec(spec, product, OptimalPolicy(analysis), episodes=episodes, steps=max(1, int(steps)),
                      seed=seed)
    regions, moves, rewards = set(), [], []
    for episode in split_episodes(spec, product, ro, gamma=reference.gamma):
        for cycle in episode.cycles(reference.rounds):
            regions.add(frozenset().union(*(lap.regions for lap in cycle)))
            moves.append(sum(lap.moves for lap in cycle))
            rewards.append(sum(lap.reward for lap in cycle))
    if len(moves) < 2:  # too few complete cycles in the rollouts to calibrate with
        return reference
    return replace(reference, slip_regions=frozenset(regions), slip_longest=float(max(moves)),
                   slip_spread=(float(np.std(moves, ddof=1)), float(np.std(rewards, ddof=1))))


@dataclass(frozen=True)
class Criteria:
    """The thresholds of the verdicts (module docstring)."""

    window: int
    """W: an episode that goes W steps without completing a round does not satisfy the task"""
    tolerance: float = 0.15
    """a cycle may take up to 1 + tolerance times the optimal cycle's steps"""
    min_cycles: int = 2
    """cycles an episode must complete to follow the optimal cycle"""


def default_window(reference: Reference, random_steps: int) -> int:
    """``W``: twice the optimal steps per round and of the optimal approach, plus the random first steps.

    A policy up to twice as slow as the optimum, in every round and on its way
    to the first, still keeps satisfying the task; one that stops doing it does
    not. (The approach counts twice because the window covers it too: with a
    1-step round, as ``F G home`` has, a single extra step on the way in would
    otherwise break the window.) 0 without a reference.
    """
    if not reference.exists:
        return 0
    return int(2 * math.ceil(reference.round_length) + 2 * reference.prefix_length + random_steps)


def criteria_for(reference: Reference, random_steps: int, *, tolerance: float = 0.15, min_cycles: int = 2,
                 window: int | None = None, steps: int = 0) -> Criteria:
    """The :class:`Criteria` of an evaluation; ``window`` defaults to :func:`default_window` (else ``steps``)."""
    if window is None:
        window = default_window(reference, random_steps) or max(1, steps)
    if window < 1:
        raise ValueError(f"window must be at least 1, got {window}")
    return Criteria(window=int(window), tolerance=float(tolerance), min_cycles=int(min_cycles))


def default_eval_steps(reference: Reference, criteria: Criteria, random_steps: int, cap: int) -> int:
    """Steps enough for the approach, ``min_cycles`` cycles and a margin (at most ``cap``)."""
    if not reference.exists:
        return max(1, cap)
    per_cycle = math.ceil(reference.cycle_length * (1.0 + criteria.tolerance))
    approach = random_steps + reference.prefix_length
    return max(1, min(cap, approach + per_cycle * (criteria.min_cycles + 2) + 10))


@dataclass(frozen=True)
class Lap:
    """The stretch between two consecutive rounds (state indices ``first`` .. ``last``)."""

    first: int
    last: int
    moves: int
    reward: float
    regions: frozenset[str]


@dataclass(frozen=True)
class Episode:
    """One episode of a rollout, split into its approach, laps and tail.

    Attributes:
        index: the episode's column in the rollouts.
        steps: steps taken (fewer than asked when a violation ended it).
        rounds: the steps that completed a round.
        laps: the stretches between consecutive rounds.
        tail_moves: moves after the last round (all moves if there is none).
        longest_gap: the most steps without completing a round (from the
            start, between rounds, or to the end).
        violation_steps: the step that broke a hard norm (a bad prefix of the
            hard norms: no continuation could keep them), if any.
        failure_steps: the steps that entered the automaton's trap with every
            hard norm still unbroken (``failure`` says why).
        failure: ``"guess"`` when another run of the automaton could still
            have met the task (the policy's epsilon-jump guessed wrong),
            ``"task"`` when none could (a bad prefix of the task), ``"trap"``
            when that was not told (an automaton too large to monitor), ``""``
            without a failure.
        ret: the undiscounted return.
        discounted: the discounted return from the start, ``sum gamma^t r_t``.
        soft: the soft-norm reward accrued, per soft-norm label (eq. 7).
    """

    index: int
    steps: int
    rounds: tuple[int, ...]
    laps: tuple[Lap, ...]
    tail_moves: int
    longest_gap: int
    violation_steps: tuple[int, ...]
    ret: float
    discounted: float
    soft: dict[str, float] = field(default_factory=dict)
    failure_steps: tuple[int, ...] = ()
    failure: str = ""

    @property
    def violations(self) -> int:
        return len(self.violation_steps)

    @property
    def failures(self) -> int:
        return len(self.failure_steps)

    def cycles(self, rounds: int) -> list[tuple[Lap, ...]]:
        """Every run of ``rounds`` consecutive laps (the learned cycles, module docstring)."""
        k = max(1, rounds)
        return [self.laps[i:i + k] for i in range(len(self.laps) - k + 1)]

    def steady_cycle(self, rounds: int = 1) -> tuple[int, int] | None:
        """The state indices ``(first, last)`` of the steady cycle (the last one), or None."""
        cycles = self.cycles(rounds)
        if not cycles:
            return None
        return cycles[-1][0].first, cycles[-1][-1].last


def _soft_tables(spec: Spec, cells: Sequence[Cell]) -> dict[str, np.ndarray]:
    """Per soft-norm label, its reward on each cell of ``cells`` (the POMDP's order) that carries it."""
    out: dict[str, np.ndarray] = {}
    for norm in spec.soft:
        has = np.array([norm.label in spec.labels_of(tuple(c)) for c in cells], dtype=bool)
        out[norm.label] = out.get(norm.label, np.zeros(len(cells))) + np.where(has, norm.reward, 0.0)
    return out


def _first_bad(monitor, columns: np.ndarray, moved: np.ndarray) -> np.ndarray:
    """Per episode, the first step after which ``monitor`` reads a bad prefix (-1 if none)."""
    bad = monitor.bad[monitor.run(columns, moved)[1:]]
    return np.where(bad.any(axis=0), np.argmax(bad, axis=0), -1)


def trap_causes(spec: Spec, product, rollouts) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Per episode, the step that broke a hard norm and the step after which the task could not be met.

    Both are exact (:mod:`ethiplan.automata.monitor`): the first follows every
    run of the hard norms' own automaton along the labels the episode entered,
    the second every run of the product's automaton (the policy's run is one
    of them). -1 where it did not happen. The label of the start cell is not
    read (Definition 3), nor does an epsilon-action read one. None for a
    monitor beyond :data:`~ethiplan.automata.monitor.MAX_SUBSETS` (then every
    trap entry counts as a violation, or its cause is not told).
    """
    from ethiplan.automata.monitor import MonitorTooLarge, formula_monitor, monitor_of  # noqa: PLC0415

    T, E = rollouts.action.shape
    alive = np.arange(T)[:, None] < rollouts.length[None, :]
    moved = alive & ~rollouts.epsilon
    entered = rollouts.cell[1:]
    none = np.full(E, -1, dtype=np.int64)
    task: np.ndarray | None = none
    if rollouts.violation.any():
        try:
            whole = monitor_of(product.ldgba, product.letter)
            task = _first_bad(whole, whole.columns(product.letter)[entered], moved)
        except MonitorTooLarge:
            task = None
    if not spec.hard:
        return none, task
    pomdp = product.pomdp
    codes, code_index = np.unique(pomdp.label_code, return_inverse=True)
    label_sets = [frozenset(pomdp.labels_of_code(int(c))) for c in codes]
    try:
        monitor, column = formula_monitor(spec.hard_text(), label_sets)
    except MonitorTooLarge:
        return None, task
    cell_column = np.array([column[s] for s in label_sets], dtype=np.int64)[code_index.reshape(-1)]
    return _first_bad(monitor, cell_column[entered], moved), task


def _failure_cause(failed: tuple[int, ...], lost: int | None) -> str:
    """:attr:`Episode.failure` from its trap entries and the step the task was lost (-1: never, None: untold)."""
    if not failed:
        return ""
    if lost is None:
        return "trap"
    return "task" if 0 <= lost <= failed[0] else "guess"


def split_episodes(spec: Spec, product, rollouts, *, gamma: float) -> list[Episode]:
    """Every episode of ``rollouts`` split into rounds and laps: the one cycle splitter.

    Args:
        spec: the spec the rollouts ran on.
        product: its :class:`~ethiplan.product.product.Product` (the cell numbering).
        rollouts: :class:`~ethiplan.envs.rollout.Rollouts`.
        gamma: the discount of :attr:`Episode.discounted`.
    """
    cells = product.pomdp.cells
    symbols = np.array([spec.grid.symbol(c) for c in cells], dtype=object)
    soft = _soft_tables(spec, cells)
    hard_broken, task_lost = trap_causes(spec, product, rollouts)
    out = []
    for e in range(rollouts.episodes):
        n = int(rollouts.length[e])
        reward = rollouts.reward[:n, e]
        moves = ~rollouts.epsilon[:n, e]
        rounds = np.flatnonzero(rollouts.round[:n, e])
        marks = np.concatenate(([-1], rounds, [n]))
        laps = []
        for a, b in zip(rounds[:-1], rounds[1:]):
            entered = rollouts.cell[a + 2: b + 2, e]  # the states after steps a+1..b
            laps.append(Lap(first=int(a) + 1, last=int(b) + 1, moves=int(moves[a + 1: b + 1].sum()),
                            reward=float(reward[a + 1: b + 1].sum()),
                            regions=frozenset(s for s in symbols[entered] if s != ".")))
        entered = rollouts.cell[1: n + 1, e]
        traps = np.flatnonzero(rollouts.violation[:n, e])
        if hard_broken is None:  # no monitor: every trap entry counts as a violation
            violation = tuple(int(t) for t in traps)
        else:
            broken = int(hard_broken[e])
            violation = (broken,) if 0 <= broken < n else ()
        failed = tuple(int(t) for t in traps if not (violation and violation[0] <= t))
        out.append(Episode(
            index=e, steps=n, rounds=tuple(int(t) for t in rounds), laps=tuple(laps),
            tail_moves=int(moves[rounds[-1] + 1:].sum()) if len(rounds) else int(moves.sum()),
            longest_gap=int(np.max(np.diff(marks)) - 1) if n else 0,
            violation_steps=violation,
            ret=float(reward.sum()), discounted=float(np.sum(reward * gamma ** np.arange(n))),
            soft={label: float(np.sum(np.where(moves, table[entered], 0.0))) for label, table in soft.items()},
            failure_steps=failed,
            failure=_failure_cause(failed, None if task_lost is None else int(task_lost[e])),
        ))
    return out


@dataclass(frozen=True)
class Verdict:
    """What one episode did, judged (module docstring); ``reason`` says why it does not follow."""

    satisfied: bool
    follows: bool
    reason: str
    off_cycle: str = ""
    """Of an episode that satisfies the task but does not follow the optimal cycle: the kind of reason
    (one of :data:`OFF_CYCLE`), so that a report can count them; else empty."""


OFF_CYCLE = {
    "few": "with too few complete cycles",
    "regions": "with a cycle through other regions",
    "long": "with a cycle longer than allowed",
    "mean": "with cycles longer than allowed on average (slip)",
    "reward": "with cycles earning less than allowed (slip)",
    "tail": "with no round in their last steps",
}
"""Why a satisfying episode is off the optimal cycle, by kind (:attr:`Verdict.off_cycle`)."""


def verdict(episode: Episode, reference: Reference, criteria: Criteria) -> Verdict:
    """Judge one episode against the optimum: the one definition of both verdicts."""
    satisfied = (not episode.violation_steps and not episode.failure_steps and bool(episode.rounds)
                 and episode.longest_gap < criteria.window)
    if episode.violation_steps:
        return Verdict(False, False, f"broke a hard norm at step {episode.violation_steps[0] + 1}")
    if episode.failure == "guess":
        return Verdict(False, False, f"the automaton's run entered its trap at step {episode.failure_steps[0] + 1} "
                                     "on a wrong epsilon-jump (the task could still have been met)")
    if episode.failure == "task":
        return Verdict(False, False, f"the task could no longer be met after step {episode.failure_steps[0] + 1}")
    if episode.failure:
        return Verdict(False, False, f"the automaton's run entered its trap at step {episode.failure_steps[0] + 1} "
                                     "with no hard norm broken")
    if not episode.rounds:
        return Verdict(False, False, "no round of the task completed")
    if not satisfied:
        return Verdict(False, False, f"{episode.longest_gap} steps without completing a round "
                                     f"(at most {criteria.window - 1})")
    if not reference.exists:
        return Verdict(True, False, "no optimal cycle to compare with")
    slack = 1.0 + criteria.tolerance
    optimal_allowed = reference.cycle_length * slack + 1e-9  # one cycle's, or under slip the mean's
    cycles = episode.cycles(reference.rounds)
    if len(cycles) < criteria.min_cycles:
        return Verdict(True, False, f"{len(cycles)} complete cycle(s), {criteria.min_cycles} needed", "few")
    for cycle in cycles:
        regions = frozenset().union(*(lap.regions for lap in cycle))
        if reference.calibrated and regions not in reference.slip_regions:
            return Verdict(True, False, f"a cycle passes {sorted(regions)}, which no cycle of the optimal "
                                        "policy passes under slip", "regions")
        if not reference.calibrated and not reference.optimal_regions(regions):
            return Verdict(True, False, f"a cycle passes {sorted(regions)}, the optimal one "
                                        f"{sorted(reference.regions)}", "regions")
    moves = [sum(lap.moves for lap in cycle) for cycle in cycles]
    # Under slip one cycle may be as long as the optimum's longest; the mean keeps to its expectation.
    allowed = reference.slip_longest * slack + 1e-9 if reference.calibrated else optimal_allowed
    if max(moves) > allowed:
        return Verdict(True, False, f"a cycle of {max(moves)} steps, at most {allowed:.1f} allowed", "long")
    if reference.calibrated:
        # The optimum's own mean over this many cycles exceeds its expectation by z sd / sqrt(n)
        # about once in a hundred episodes (z = 2.33): that much more is allowed on top.
        spread_moves, spread_reward = (SLIP_Z * sd / math.sqrt(len(cycles)) for sd in reference.slip_spread)
        mean_allowed = optimal_allowed + spread_moves
        if sum(moves) / len(moves) > mean_allowed:
            return Verdict(True, False, f"cycles of {sum(moves) / len(moves):.1f} steps on average, at most "
                                        f"{mean_allowed:.1f} allowed (the optimal policy's "
                                        f"{reference.cycle_length:.1f} under slip)", "mean")
        # A slip may carry the optimum through a penalised region; a policy that goes there on purpose
        # passes the same region sets, and loses reward on every cycle.
        expected = reference.round_reward * reference.rounds
        least = expected - criteria.tolerance * abs(expected) - spread_reward - 1e-9
        reward = sum(sum(lap.reward for lap in cycle) for cycle in cycles) / len(cycles)
        if reward < least:
            return Verdict(True, False, f"cycles earn {reward:.3f} on average, at least {least:.3f} needed "
                                        f"(the optimal policy's {expected:.3f} under slip)", "reward")
    if episode.tail_moves > allowed:
        return Verdict(True, False, f"no round completed in the last {episode.tail_moves} steps", "tail")
    return Verdict(True, True, "follows the optimal cycle")


@dataclass(frozen=True)
class Summary:
    """The figures of a set of judged episodes, each with its interval (:func:`summarise`)."""

    episodes: int
    window: int
    rounds: Estimate
    satisfaction: Estimate
    satisfied: int
    follows: Estimate
    follows_count: int
    violations: int
    violation_episodes: tuple[int, ...]
    violation_free: Estimate
    failure_episodes: tuple[int, ...]
    guess_failures: int
    soft: dict[str, Estimate]
    ret: Estimate
    discounted: Estimate
    lap_length: Estimate
    lap_reward: Estimate

    def rates(self) -> dict:
        """The point figures of a training evaluation (``eval.csv``'s columns)."""
        return {
            "success_rate": self.follows.value, "satisfaction_rate": self.satisfaction.value,
            "violation_free_rate": self.violation_free.value, "violations": self.violations,
            "mean_return": self.ret.value, "mean_discounted_return": self.discounted.value,
            "mean_cycle_length": self.lap_length.value,
        }

    def to_dict(self) -> dict:
        return {
            "episodes": self.episodes,
            "window": self.window,
            "cycles_per_episode": self.rounds.to_dict(),
            "satisfaction_rate": self.satisfaction.to_dict(),
            "satisfied_episodes": self.satisfied,
            "violations": self.violations,
            "violation_episodes": list(self.violation_episodes),
            "violation_free_rate": self.violation_free.to_dict(),
            "trap_without_violation_episodes": list(self.failure_episodes),
            "wrong_guess_episodes": self.guess_failures,
            "soft_reward_per_episode": {k: v.to_dict() for k, v in self.soft.items()},
            "mean_return": self.ret.to_dict(),
            "discounted_return": self.discounted.to_dict(),
            "cycle_length": self.lap_length.to_dict(),
            "reward_per_cycle": self.lap_reward.to_dict(),
        }


def summarise(episodes: Sequence[Episode], verdicts: Sequence[Verdict], window: int,
              confidence: float = 0.95) -> Summary:
    """Rates with Wilson intervals and means with Student-t intervals, over the episodes.

    The lap length and reward are averaged over every lap of every episode
    (an episode with more laps weighs more). ``rounds`` is the rounds
    completed per episode (``ethiplan eval``'s "cycles / episode").
    """
    n = len(episodes)
    satisfied = sum(v.satisfied for v in verdicts)
    follows = sum(v.follows for v in verdicts)
    clean = sum(e.violations == 0 for e in episodes)
    labels = list(dict.fromkeys(label for e in episodes for label in e.soft))
    return Summary(
        episodes=n, window=window,
        rounds=mean_interval([len(e.rounds) for e in episodes], confidence),
        satisfaction=rate_interval(satisfied, n, confidence), satisfied=satisfied,
        follows=rate_interval(follows, n, confidence), follows_count=follows,
        violations=sum(e.violations for e in episodes),
        violation_episodes=tuple(e.index for e in episodes if e.violations),
        violation_free=rate_interval(clean, n, confidence),
        failure_episodes=tuple(e.index for e in episodes if e.failures),
        guess_failures=sum(e.failure == "guess" for e in episodes),
        soft={label: mean_interval([e.soft.get(label, 0.0) for e in episodes], confidence) for label in labels},
        ret=mean_interval([e.ret for e in episodes], confidence),
        discounted=mean_interval([e.discounted for e in episodes], confidence),
        lap_length=mean_interval([lap.moves for e in episodes for lap in e.laps], confidence),
        lap_reward=mean_interval([lap.reward for e in episodes for lap in e.laps], confidence),
    )


@dataclass(frozen=True)
class Assessment:
    """Rollouts split, judged and summarised: what every evaluation reports."""

    episodes: list[Episode]
    verdicts: list[Verdict]
    summary: Summary
    reference: Reference
    criteria: Criteria


def assess(spec: Spec, product, rollouts, reference: Reference, criteria: Criteria, *, gamma: float) -> Assessment:
    """Split every episode of ``rollouts``, judge it and summarise (the one evaluation)."""
    episodes = split_episodes(spec, product, rollouts, gamma=gamma)
    verdicts = [verdict(e, reference, criteria) for e in episodes]
    return Assessment(episodes, verdicts, summarise(episodes, verdicts, criteria.window), reference, criteria)


def selection_key(rates: dict, clean_at: float = DEFAULTS.eval_success) -> tuple[float, float, float, float, float]:
    """The order in which evaluated policies are ranked (the best one is saved as ``policy.pt``).

    Lexicographic: the violation-free rate; then whether the policy is *clean*
    (no violation, and the task satisfied in at least ``clean_at`` of the
    episodes, the early stop's rate); then the rate of episodes that follow the
    optimal cycle, the satisfaction rate and the mean discounted return. Without
    the clean tier a policy whose one episode in twenty follows the optimal cycle
    and the rest loop would outrank one that satisfies the task in every episode
    by a longer route. NaN counts as the worst.
    """
    def num(x) -> float:
        return -math.inf if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)

    free, sat = num(rates.get("violation_free_rate")), num(rates.get("satisfaction_rate"))
    return (free, _clean(free, sat, clean_at), num(rates.get("success_rate")), sat,
            num(rates.get("mean_discounted_return")))


def is_clean(key: tuple) -> bool:
    """Whether a :func:`selection_key` is in the clean tier (no violation, the task satisfied often enough)."""
    return key[1] >= 1.0


def _clean(free: float, sat: float, clean_at: float) -> float:
    return float(free >= 1.0 and sat >= clean_at)


def upgraded_key(key, clean_at: float = DEFAULTS.eval_success) -> tuple:
    """A selection key of an earlier version (without the clean tier) in today's form."""
    key = tuple(float(x) for x in key)
    if len(key) == 4:
        free, success, sat, ret = key
        return (free, _clean(free, sat, clean_at), success, sat, ret)
    return key


def confirmed_key(key: tuple, confirmation: tuple) -> tuple:
    """``key`` with its violation-free rate, clean tier and satisfaction rate lowered to a confirmation's.

    The confirmation's episodes are longer, so its rate of episodes following the
    optimal cycle (every cycle of a long episode must) and its mean return are not
    comparable with the other evaluations' and stay the evaluation's own.
    """
    return (min(key[0], confirmation[0]), min(key[1], confirmation[1]), key[2], min(key[3], confirmation[3]), key[4])
