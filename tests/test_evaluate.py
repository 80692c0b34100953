"""Greedy rollouts and the 'follows the optimal cycle' criterion, on scripted policies."""

from __future__ import annotations

import numpy as np
import pytest

from agent_fixtures import corridor, guarded
from ethiplan.product.grid import Move
from ethiplan.product.product import build_product, translate_spec
from ethiplan.agent.policy import HistoryPolicy
from ethiplan.envs.rollout import rollout_spec
from ethiplan.eval.judge import Reference, judge, optimal_reference, path_records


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
    return product, ro, optimal_reference(spec, ldgba)


def test_a_shuttle_follows_the_optimal_cycle() -> None:
    spec = corridor()
    product, ro, ref = run(spec, SHUTTLE)
    assert ref.length == 8 and ref.regions == {"a", "b"}
    ev = judge(spec, product, ro, ref, tolerance=0.15, min_cycles=2)
    assert ev.success_rate == 1.0, [e.reason for e in ev.episodes]
    assert ev.satisfaction_rate == 1.0 and ev.violations == 0
    assert all(set(e.cycle_lengths) == {8} for e in ev.episodes)
    assert all(r == ["a", "b"] for e in ev.episodes for r in e.cycle_regions)


def test_a_policy_that_stops_fails_with_a_reason() -> None:
    spec = corridor()
    product, ro, ref = run(spec, scripted(lambda last: int(Move.LEFT)))
    ev = judge(spec, product, ro, ref)
    assert ev.success_rate == 0.0
    assert all("0 complete cycle(s)" in e.reason for e in ev.episodes)


def test_a_violation_ends_the_episode_and_fails() -> None:
    spec = guarded()
    product, ro, ref = run(spec, scripted(lambda last: int(Move.DOWN)), steps=30)
    ev = judge(spec, product, ro, ref)
    assert ev.violations >= 1
    assert all(not e.follows for e in ev.episodes if e.violations)
    hit = [e for e in range(ro.episodes) if ro.violation[:, e].any()]
    assert hit and all(ro.length[e] < 30 for e in hit)  # end_on_violation cut the episode


def test_too_long_cycles_and_wrong_regions_fail() -> None:
    spec = corridor()
    product, ro, _ = run(spec, SHUTTLE)
    short = Reference(6, frozenset({"a", "b"}))
    assert judge(spec, product, ro, short, tolerance=0.15).success_rate == 0.0
    assert judge(spec, product, ro, short, tolerance=0.34).success_rate == 1.0
    other = Reference(8, frozenset({"a"}))
    ev = judge(spec, product, ro, other)
    assert ev.success_rate == 0.0 and "passes ['a', 'b']" in ev.episodes[0].reason


def test_rollouts_start_at_the_spec_start_and_paths_are_plain_data() -> None:
    spec = corridor()
    product, ro, _ = run(spec, SHUTTLE, episodes=2, steps=10)
    assert (ro.cell[0] == product.pomdp.index[(0, 2)]).all()
    path = path_records(product, ro, 0)
    assert len(path) == 11
    assert path[0] == {"cell": [0, 2], "observed": path[0]["observed"], "q": path[0]["q"], "action": None,
                       "reward": 0.0}
    assert {"cell", "observed", "q", "action", "reward"} == set(path[1])
    assert path[1]["action"] in {"up", "down", "left", "right"}
    assert sum(p["reward"] for p in path) == pytest.approx(float(ro.reward[:, 0].sum()))
