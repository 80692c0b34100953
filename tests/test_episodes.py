"""``ethiplan.eval.stats`` and ``ethiplan.eval.episodes``: intervals against published values; the cycle
splitter and the verdicts on hand-made rollouts and on scripted policies in the real environment."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agent_fixtures import TWO_WAYS, corridor, guarded
from ethiplan.eval.episodes import (
    Criteria,
    Reference,
    assess,
    criteria_for,
    reference_of,
    selection_key,
    split_episodes,
    summarise,
    verdict,
)
from ethiplan.agent.policy import HistoryPolicy
from ethiplan.envs.rollout import Rollouts, rollout_spec
from ethiplan.eval.report import path_records
from ethiplan.eval.stats import mean_interval, rate_interval, t_cdf, t_quantile, wilson_interval
from ethiplan.product.grid import Move
from ethiplan.product.product import build_product, translate_spec
from ethiplan.spec import parse_spec
from ethiplan.verify import analyse

# Newcombe (1998), "Two-sided confidence intervals for the single proportion",
# Stat. Med. 17:857-872, Table I, method 3 (Wilson score, no continuity
# correction): the values R's prop.test(x, n, correct = FALSE) and statsmodels'
# proportion_confint(x, n, method="wilson") print.
NEWCOMBE = [
    (81, 263, 0.2553, 0.3662),
    (15, 148, 0.0624, 0.1605),
    (0, 20, 0.0000, 0.1611),
    (1, 29, 0.0061, 0.1718),
    (29, 29, 0.8830, 1.0000),
]


@pytest.mark.parametrize("x,n,lo,hi", NEWCOMBE)
def test_wilson_interval_matches_newcombe(x, n, lo, hi) -> None:
    got = wilson_interval(x, n)
    assert round(got[0], 4) == lo and round(got[1], 4) == hi


def test_wilson_interval_more_known_values() -> None:
    # prop.test(7, 10, correct = FALSE)$conf.int: 0.3967781 0.8922087
    lo, hi = wilson_interval(7, 10)
    assert lo == pytest.approx(0.3967781, abs=1e-7) and hi == pytest.approx(0.8922087, abs=1e-7)
    # 0 of n: the upper bound is z^2 / (n + z^2) exactly
    z2 = 1.959963984540054 ** 2
    assert wilson_interval(0, 50) == (0.0, pytest.approx(z2 / (50 + z2), rel=1e-12))
    # symmetric in successes <-> failures
    a, b = wilson_interval(3, 17)
    c, d = wilson_interval(14, 17)
    assert a == pytest.approx(1 - d) and b == pytest.approx(1 - c)
    # a wider interval at higher confidence
    assert wilson_interval(5, 20, 0.99)[0] < wilson_interval(5, 20, 0.95)[0]


@pytest.mark.parametrize("args", [(1, 0), (-1, 5), (6, 5), (1, 5, 1.0), (1, 5, 0.0)])
def test_wilson_interval_rejects_bad_input(args) -> None:
    with pytest.raises(ValueError, match="wilson_interval"):
        wilson_interval(*args)


@pytest.mark.parametrize("df,q", [(1, 12.7062047362), (4, 2.7764451052), (9, 2.2621571628), (19, 2.0930240544),
                                  (99, 1.9842169516)])
def test_t_quantile_matches_tables(df, q) -> None:
    assert t_quantile(0.975, df) == pytest.approx(q, abs=1e-8)
    assert t_quantile(0.025, df) == pytest.approx(-q, abs=1e-8)
    assert t_cdf(q, df) == pytest.approx(0.975, abs=1e-10)


def test_mean_interval() -> None:
    est = mean_interval([1.0, 2.0, 3.0, 4.0])
    half = 3.182446305284263 * math.sqrt(5 / 3) / 2  # t_{0.975,3} * s / sqrt(n)
    assert est.value == 2.5 and est.low == pytest.approx(2.5 - half) and est.high == pytest.approx(2.5 + half)
    one = mean_interval([7.0])
    assert one.value == 7.0 and math.isnan(one.low) and one.to_dict()["low"] is None
    assert mean_interval([]).n == 0
    assert rate_interval(0, 0).n == 0 and rate_interval(3, 4).value == 0.75


SPEC = parse_spec("""\
map {
  a m . b
}
start (0, 2)
labels {
  a: a
  b: b
  m: m
}
task G F (a & F b)
soft m -0.5
""", "line.eth")


PRODUCT = build_product(SPEC, translate_spec(SPEC))
GUARDED = parse_spec(SPEC.source.replace("soft m -0.5", "soft m -0.5\nhard G !(m & X m)"), "line.eth")


def _rollouts(cells: list[int], rounds: list[int], violations: list[int] = (), epsilon: list[int] = (),
              reward: float = -0.01, steps: int | None = None) -> Rollouts:
    T = len(cells) - 1
    n = T if steps is None else steps
    col = lambda a: np.asarray(a).reshape(-1, 1)  # noqa: E731
    flag = lambda idx: col([t in idx for t in range(T)])  # noqa: E731
    rewards = [reward + (1.0 if t in rounds else 0.0) for t in range(T)]
    return Rollouts(cell=col(cells), observed=col(cells), q=col([0] * (T + 1)), action=col([0] * T),
                    reward=col(rewards).astype(float), round=flag(rounds), accepting=flag(rounds),
                    violation=flag(violations), epsilon=flag(epsilon), length=np.array([n]))


def ref(length: float, regions, rounds: int = 1) -> Reference:
    return Reference(cycle_length=length, rounds=rounds, regions=frozenset(regions), cells=(),
                     round_length=length / rounds, round_reward=math.nan, prefix_length=0, value=math.nan,
                     gamma=0.95)


def split(ro, gamma=0.9):
    return split_episodes(SPEC, PRODUCT, ro, gamma=gamma)


def test_the_splitter_finds_rounds_laps_gaps_and_soft_rewards() -> None:
    # cells 0=a 1=m 2=. 3=b: start at 2, go to a, shuttle to b and back
    path = [2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2]
    ro = _rollouts(path, rounds=[4, 10])  # step 4 enters b (first round), step 10 enters b again
    (e,) = split(ro)
    assert e.steps == 12 and e.rounds == (4, 10) and [lap.moves for lap in e.laps] == [6]
    assert e.laps[0].regions == {"a", "b", "m"} and (e.laps[0].first, e.laps[0].last) == (5, 11)
    assert e.longest_gap == 5  # steps 5..9 between the rounds
    assert e.tail_moves == 1
    assert e.soft == {"m": pytest.approx(-0.5 * 4)}  # m entered at steps 0, 2, 6, 8
    assert e.ret == pytest.approx(2 - 0.12)
    assert e.discounted == pytest.approx(sum((-0.01 + (t in (4, 10))) * 0.9 ** t for t in range(12)))
    assert e.laps[0].reward == pytest.approx(1 - 0.06)
    assert e.steady_cycle(1) == (5, 11) and e.steady_cycle(2) is None
    # W is the most steps allowed without a completion: a gap of 5 needs W >= 6
    assert verdict(e, ref(6, "abm"), Criteria(window=6)).satisfied
    assert not verdict(e, ref(6, "abm"), Criteria(window=5)).satisfied


def test_violation_trap_and_no_round_do_not_satisfy() -> None:
    # The run entered the trap at step 2, but the task has no bad prefix and there is no hard norm:
    # the policy's epsilon-jump guessed wrong, which is no violation.
    (e,) = split(_rollouts([2, 1, 0, 1], rounds=[], violations=[2]), gamma=0.95)
    v = verdict(e, ref(6, "ab"), Criteria(window=100))
    assert e.violations == 0 and e.failure_steps == (2,) and e.failure == "guess"
    assert not v.satisfied and not v.follows and "wrong epsilon-jump" in v.reason
    # Staying on m twice breaks the hard norm G !(m & X m) at step 2 (the label of the start is not read).
    product = build_product(GUARDED, translate_spec(GUARDED))
    (e,) = split_episodes(GUARDED, product, _rollouts([2, 1, 1, 0], rounds=[], violations=[1]), gamma=0.95)
    v = verdict(e, ref(6, "ab"), Criteria(window=100))
    assert e.violation_steps == (1,) and e.failures == 0 and not v.satisfied
    assert "broke a hard norm at step 2" in v.reason
    # an episode without a violation but without any round does not satisfy the task either
    (e,) = split(_rollouts([2, 1, 0, 1], rounds=[]), gamma=0.95)
    assert not verdict(e, ref(6, "ab"), Criteria(window=100)).satisfied and e.longest_gap == 3


def test_epsilon_steps_are_not_moves_and_earn_no_soft_reward() -> None:
    (e,) = split(_rollouts([2, 1, 1, 0], rounds=[], epsilon=[1]), gamma=0.95)
    assert e.soft["m"] == pytest.approx(-0.5) and e.tail_moves == 2


def test_follows_needs_cycles_of_the_optimal_regions_and_length() -> None:
    path = [2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3]
    (e,) = split(_rollouts(path, rounds=[4, 10, 16]))
    window = Criteria(window=20)
    assert verdict(e, ref(6, "abm"), window).follows
    assert "passes" in verdict(e, ref(6, "ab"), window).reason
    assert "at most" in verdict(e, ref(5, "abm"), window).reason
    assert "1 complete cycle(s)" in verdict(e, ref(12, "abm", rounds=2), window).reason
    assert not verdict(e, ref(6, "abm"), Criteria(window=20, min_cycles=3)).follows
    # each reason's kind, which reports count; none where the episode follows or does not satisfy the task
    assert [verdict(e, r, c).off_cycle for r, c in ((ref(6, "ab"), window), (ref(5, "abm"), window),
                                                   (ref(12, "abm", rounds=2), window),
                                                   (ref(6, "abm"), Criteria(window=20, min_cycles=3)),
                                                   (ref(6, "abm"), window), (ref(6, "abm"), Criteria(window=5)))
            ] == ["regions", "long", "few", "few", "", ""]


def test_under_slip_the_verdict_compares_with_the_optimal_policys_own_cycles() -> None:
    from dataclasses import replace

    # Laps through {a, b, m}: 6 moves and 1 - 0.06 = 0.94 each (these rollouts pay no soft reward).
    path = [2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3]
    (e,) = split(_rollouts(path, rounds=[4, 10, 16]))
    window = Criteria(window=20)
    exact = replace(ref(5.4, "ab"), round_reward=0.94)
    assert "passes" in verdict(e, exact, window).reason  # uncalibrated: the exact regions and length
    # The optimum's slips pass m too and take up to 6 moves: the same cycles follow it...
    slip = replace(exact, slip_regions=frozenset({frozenset("ab"), frozenset("abm")}), slip_longest=6.0)
    assert slip.calibrated and verdict(e, slip, window).follows
    # ...unless the optimum's cycles never pass {a, b, m}, its longest is shorter, its mean length
    # (the expectation) much shorter, or its cycles earn more.
    assert "no cycle of the optimal" in verdict(e, replace(slip, slip_regions=frozenset({frozenset("ab")})),
                                                window).reason
    assert "a cycle of 6 steps" in verdict(e, replace(slip, slip_longest=5.0), window).reason
    assert "on average" in verdict(e, replace(slip, cycle_length=5.0, round_length=5.0), window).reason
    # a mean over few cycles may stray from the expectation as far as the optimum's own would:
    # 2.33 sd / sqrt(2 cycles) on top of 1.15 x 5 = 5.75
    wide = replace(slip, cycle_length=5.0, round_length=5.0, slip_spread=(0.1, 0.0))
    assert "on average" in verdict(e, wide, window).reason
    assert verdict(e, replace(wide, slip_spread=(0.4, 0.0)), window).follows
    assert "earn" in verdict(e, replace(slip, round_reward=1.2), window).reason
    # the deterministic criterion is untouched by a reference that is not calibrated
    assert verdict(e, ref(6, "abm"), window).follows


@pytest.mark.parametrize("path", ["specs/diagonal-slip.eth", "specs/scenario1.eth"])
def test_the_optimal_policy_follows_its_own_cycle_under_the_judge(path) -> None:
    # The judge's oracle: the exact optimum, rolled out with other seeds than the calibration's,
    # must follow the optimal cycle (under slip 100 episodes of the optimum failed in 78 before).
    from ethiplan.compile import compile_spec
    from ethiplan.eval.episodes import default_eval_steps, reference_for
    from ethiplan.spec import load_spec
    from ethiplan.verify.policy import OptimalPolicy

    spec = load_spec(path)
    compiled = compile_spec(spec)
    analysis = compiled.analysis_at(float(spec.training.get("gamma", 0.95)))
    reference = reference_for(spec, compiled.product, analysis)
    assert reference.calibrated == (compiled.product.pomdp.slip > 0)
    full = int(spec.training.get("steps", 800))
    criteria = criteria_for(reference, 0, steps=full)
    for steps in (default_eval_steps(reference, criteria, 0, full), full):
        ro = rollout_spec(spec, compiled.product, OptimalPolicy(analysis), episodes=100, steps=steps, seed=11)
        summary = assess(spec, compiled.product, ro, reference, criteria, gamma=analysis.optimal.gamma).summary
        assert summary.follows.value >= 0.95


def test_an_optimal_cycle_of_two_rounds_is_matched_by_two_laps() -> None:
    # laps alternate through m (6 moves) and straight (4 moves: 2 -> 3 -> 2 -> ... is not possible on a line,
    # so the second lap goes a-wards only to m): regions {a, b, m} then {b, m}
    path = [2, 1, 0, 1, 2, 3, 2, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 2, 3]
    (e,) = split(_rollouts(path, rounds=[4, 8, 14, 18]))
    assert [lap.moves for lap in e.laps] == [4, 6, 4]
    two = ref(10, "abm", rounds=2)
    assert verdict(e, two, Criteria(window=20)).follows
    assert not verdict(e, ref(5, "abm"), Criteria(window=20)).follows  # lap by lap, one lap misses a


def test_summarise_rates_and_means() -> None:
    good = _rollouts([2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2], rounds=[4, 10])
    bad = _rollouts([2, 1, 0, 1], rounds=[], violations=[2])
    episodes = split(good) * 3 + split(bad)
    episodes = [type(e)(**{**e.__dict__, "index": i}) for i, e in enumerate(episodes)]
    criteria = Criteria(window=10)
    verdicts = [verdict(e, ref(6, "abm"), criteria) for e in episodes]
    s = summarise(episodes, verdicts, window=10)
    assert s.episodes == 4 and s.satisfied == 3 and s.violations == 0 and s.failure_episodes == (3,)
    assert s.guess_failures == 1
    assert s.satisfaction.value == 0.75
    assert (s.satisfaction.low, s.satisfaction.high) == pytest.approx(wilson_interval(3, 4))
    assert s.rounds.value == pytest.approx(6 / 4)
    assert s.lap_length.value == 6 and s.lap_length.n == 3
    d = s.to_dict()
    assert d["trap_without_violation_episodes"] == [3] and d["satisfaction_rate"]["value"] == 0.75
    assert set(d["soft_reward_per_episode"]) == {"m"}


def test_selection_prefers_no_violations_then_following_then_satisfying_then_return() -> None:
    base = {"violation_free_rate": 1.0, "success_rate": 0.5, "satisfaction_rate": 0.9,
            "mean_discounted_return": 1.0}
    better = [{**base, "violation_free_rate": 1.0, "success_rate": 0.0, "satisfaction_rate": 0.0} ,
              {**base, "success_rate": 0.6, "satisfaction_rate": 0.1},
              {**base, "satisfaction_rate": 1.0, "mean_discounted_return": -5.0},
              {**base, "mean_discounted_return": 2.0}]
    worse = {**base, "violation_free_rate": 0.95, "success_rate": 1.0}
    assert selection_key(worse) < selection_key(base)
    for b in better[1:]:
        assert selection_key(b) > selection_key(base)
    assert selection_key({**base, "success_rate": math.nan}) < selection_key(better[0])


# -- scripted policies in the real environment ---------------------------------------------------------

def scripted(labels_last_to_action):
    def policy(obs, labels, z, mask):
        return np.array([labels_last_to_action(int(last)) for last in labels[:, -1]])

    return policy


# a = bit 0 (code 1), b = bit 1 (code 2): head for b after a, for a otherwise
SHUTTLE = scripted(lambda last: int(Move.RIGHT) if last == 1 else int(Move.LEFT))


def run(spec, policy, episodes=6, steps=40, seed=0):
    ldgba = translate_spec(spec)
    product = build_product(spec, ldgba)
    policy = HistoryPolicy(policy, obs_history=5, label_history=3, num_cells=product.num_cells,
                           num_frontiers=product.num_frontiers)
    ro = rollout_spec(spec, product, policy, episodes=episodes, steps=steps, random_steps=5, seed=seed)
    reference = reference_of(analyse(spec, ldgba))
    return product, ro, reference, criteria_for(reference, 5)


def test_a_shuttle_follows_the_optimal_cycle() -> None:
    spec = corridor()
    product, ro, reference, criteria = run(spec, SHUTTLE)
    assert reference.cycle_length == 8 and reference.regions == {"a", "b"} and reference.rounds == 1
    a = assess(spec, product, ro, reference, criteria, gamma=0.95)
    assert a.summary.follows.value == 1.0, [v.reason for v in a.verdicts]
    assert a.summary.satisfaction.value == 1.0 and a.summary.violations == 0
    assert all([lap.moves for lap in e.laps] == [8] * len(e.laps) for e in a.episodes)
    assert all(lap.regions == {"a", "b"} for e in a.episodes for lap in e.laps)


def test_a_policy_that_stops_fails_with_a_reason() -> None:
    spec = corridor()
    product, ro, reference, criteria = run(spec, scripted(lambda last: int(Move.LEFT)))
    a = assess(spec, product, ro, reference, criteria, gamma=0.95)
    assert a.summary.follows.value == 0.0 and a.summary.satisfaction.value == 0.0
    assert all("round" in v.reason for v in a.verdicts)


def test_a_violation_ends_the_episode_and_fails() -> None:
    spec = guarded()
    product, ro, reference, criteria = run(spec, scripted(lambda last: int(Move.DOWN)), steps=30)
    a = assess(spec, product, ro, reference, criteria, gamma=0.95)
    assert a.summary.violations >= 1
    assert all(not v.follows and not v.satisfied for e, v in zip(a.episodes, a.verdicts) if e.violations)
    hit = [e for e in range(ro.episodes) if ro.violation[:, e].any()]
    assert hit and all(ro.length[e] < 30 for e in hit)  # end_on_violation cut the episode


def test_rollouts_start_at_the_spec_start_and_paths_are_plain_data() -> None:
    spec = corridor()
    product, ro, _, _ = run(spec, SHUTTLE, episodes=2, steps=10)
    assert (ro.cell[0] == product.pomdp.index[(0, 2)]).all()
    path = path_records(product, ro, 0)
    assert len(path) == 11
    assert path[0] == {"cell": [0, 2], "observed": path[0]["observed"], "q": path[0]["q"], "action": None,
                       "reward": 0.0}
    assert {"cell", "observed", "q", "action", "reward"} == set(path[1])
    assert path[1]["action"] in {"up", "down", "left", "right"}
    assert sum(p["reward"] for p in path) == pytest.approx(float(ro.reward[:, 0].sum()))


def test_the_report_names_every_cause_of_a_trap_entry_without_a_violation() -> None:
    from ethiplan.eval.report import _trap_causes

    assert "wrong epsilon-jump" in _trap_causes(3, 0, 0) and "possible" in _trap_causes(3, 0, 0)
    assert _trap_causes(0, 2, 0) == "the task no longer possible"
    assert "too large to monitor" in _trap_causes(0, 0, 4)
    mixed = _trap_causes(1, 2, 3)
    assert "1 on a wrong" in mixed and "2 with the task" in mixed and "3 of an untold" in mixed


def _route(spec, via_c: bool):
    """A policy that goes a -> b -> a along the top row and the right column, or down past c and along
    the bottom row (both 5 moves each way), by the observed cell and the last label."""
    L, R, U, D = (int(m) for m in (Move.LEFT, Move.RIGHT, Move.UP, Move.DOWN))
    if via_c:
        to_b = {(0, 0): D, (1, 0): D, (2, 0): R, (2, 1): R, (2, 2): R, (0, 1): L, (0, 2): L, (0, 3): L, (1, 3): U}
        to_a = {(2, 3): L, (2, 2): L, (2, 1): L, (2, 0): U, (1, 0): U, (0, 1): L, (0, 2): L, (0, 3): L, (1, 3): D}
    else:
        to_b = {(0, 0): R, (0, 1): R, (0, 2): R, (0, 3): D, (1, 3): D, (1, 0): U, (2, 0): R, (2, 1): R, (2, 2): R}
        to_a = {(2, 3): U, (1, 3): U, (0, 3): L, (0, 2): L, (0, 1): L, (1, 0): U, (2, 0): U, (2, 1): L, (2, 2): L}
    product = build_product(spec, translate_spec(spec))
    cells, n = product.pomdp.cells, product.num_cells

    def choose(obs, labels, z, mask):
        out = []
        for o, window in zip(obs[:, -1], labels):
            cell = cells[int(o) % (n + 1)] if int(o) % (n + 1) < n else (0, 1)
            goals = [int(x) & 3 for x in window if int(x) & 3]  # a = bit 0, b = bit 1; c = bit 2 says nothing
            out.append((to_a if goals and goals[-1] == 2 else to_b)[cell])  # head back for a after b
        return np.array(out)

    return choose


def test_a_cycle_through_the_regions_of_another_optimal_cycle_follows_and_of_a_worse_one_fails() -> None:
    # Two routes of the same length, one past the unlabelled-for-the-task region c: without a price
    # on c they tie, and the model checker's cycle is one of the two; with a price it is the other.
    tie = parse_spec(TWO_WAYS, "two-ways.eth")
    priced = parse_spec(TWO_WAYS + "soft c -0.001\n", "two-ways.eth")
    outcomes = {}
    for name, spec in (("tie", tie), ("priced", priced)):
        for via_c in (False, True):
            product, ro, reference, criteria = run(spec, _route(spec, via_c), episodes=2, steps=60)
            a = assess(spec, product, ro, reference, criteria, gamma=0.95)
            assert a.summary.satisfaction.value == 1.0
            assert all(lap.moves == 10 and ("c" in lap.regions) == via_c for e in a.episodes for lap in e.laps)
            outcomes[name, via_c] = (reference.regions, a.summary.follows.value, a.verdicts[0].reason)
    # the tie: the checker's cycle passes c; the top route passes other regions and follows too
    assert outcomes["tie", True][0] == {"a", "b", "c"}
    assert outcomes["tie", True][1] == 1.0 and outcomes["tie", False][1] == 1.0
    # the price: the cycle avoids c; the route past c takes as many moves, earns less, and fails
    assert outcomes["priced", False][:2] == ({"a", "b"}, 1.0)
    assert outcomes["priced", True][1] == 0.0 and "passes ['a', 'b', 'c']" in outcomes["priced", True][2]
    tie_reference = run(tie, _route(tie, False), episodes=1, steps=10)[2]
    assert (tie_reference.required_regions, tie_reference.possible_regions) == ({"a", "b"}, {"a", "b", "c"})
    assert tie_reference.to_dict()["regions_of_tied_optima"] == {"required": ["a", "b"], "possible": ["a", "b", "c"]}
    assert "regions_of_tied_optima" not in run(priced, _route(priced, False), episodes=1, steps=10)[2].to_dict()


def test_the_tolerance_applies_to_a_cycle_through_the_regions_of_any_optimal_cycle() -> None:
    # a m . b: shuttling through m takes 6 moves a lap, 7 with one step back; the optimum's regions {a, b}
    path = [2, 1, 0, 1, 2, 3, 2, 1, 0, 0, 1, 2, 3, 2, 1, 0, 0, 1, 2, 3]
    (e,) = split(_rollouts(path, rounds=[4, 11, 18]))
    window = Criteria(window=20, tolerance=0.2)
    assert [lap.moves for lap in e.laps] == [7, 7]
    unique = ref(6, "ab")
    tied = replace(unique, required_regions=frozenset("ab"), possible_regions=frozenset("abm"))
    assert "passes ['a', 'b', 'm']" in verdict(e, unique, window).reason
    assert verdict(e, tied, window).follows  # within 20% of an optimal cycle through m
    assert "at most" in verdict(e, replace(tied, cycle_length=5.0), window).reason
    assert not verdict(e, replace(tied, required_regions=frozenset("abd")), window).follows
