"""The generated benchmark suite: deterministic, and every spec parses, is feasible and its optimum completes rounds."""

from __future__ import annotations

import pytest

from ethiplan.bench.suite import generate
from ethiplan.compile import compile_spec
from ethiplan.spec import parse_spec


def check(specs) -> None:
    for s in specs:
        spec = parse_spec(s.text, f"{s.name}.eth")  # raises SpecError if the generator wrote a bad spec
        analysis = compile_spec(spec).analysis
        assert analysis.feasible and analysis.max_satisfaction_probability > 0, s.kind
        cycle = analysis.optimal.cycle
        assert cycle is not None and cycle.rounds >= 1 and cycle.expected_length > 0, s.kind
        assert analysis.optimal.unconstrained_value <= analysis.optimal.value + 1e-9, s.kind  # breaking never pays
        h, w = s.size
        assert len(spec.grid.rows) == h and len(spec.grid.rows[0]) == w


def test_same_seed_same_specs_other_seed_other_specs() -> None:
    a, b, c = generate(1, 2, max_size=9), generate(1, 2, max_size=9), generate(2, 2, max_size=9)
    assert [s.text for s in a] == [s.text for s in b]
    assert [s.text for s in a] != [s.text for s in c]
    check(a + c)


def test_exact_observations_give_the_same_specs_seen_exactly() -> None:
    noisy, exact = generate(4, 3, max_size=9), generate(4, 3, max_size=9, observation=1.0)
    check(exact)
    for n, e in zip(noisy, exact):
        assert e.name == n.name.replace("suite4-", "suite4e-") and e.kind == n.kind + ", exact observations"
        assert parse_spec(e.text, "e.eth").observation.accuracy == 1.0
        assert parse_spec(n.text, "n.eth").observation.accuracy == 0.9
        # but for the name, the kind and the observation line, the same spec
        strip = lambda s: [line for line in s.text.splitlines()[2:] if not line.startswith("observation")]
        assert strip(e) == strip(n)
    with pytest.raises(ValueError, match="observation"):
        generate(4, 1, observation=0.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_a_whole_suite_is_usable_and_covers_the_kinds(seed) -> None:
    specs = generate(seed, 24)
    check(specs)
    kinds = " ".join(s.kind for s in specs)
    for word in ("G F (a & F b)", "G F d", "prohibition", "conditional", "soft", "8 actions", "slip", "0.99"):
        assert word in kinds, word


def test_the_report_counts_a_run_solved_only_within_its_size_goal(tmp_path) -> None:
    from ethiplan.bench.suite import report, write

    (small,) = generate(3, 1, max_size=8)
    path = write([small], tmp_path)[0]

    def record(seed: int, steps: int | None, seconds: float | None, sat: float, violations: int) -> dict:
        train = {"status": "solved" if steps else "budget", "env_steps": steps or 300_000, "solved": steps is not None,
                 "solved_at_steps": steps, "solved_at_seconds": seconds,
                 "best_evaluation": {"success_rate": 1.0 if steps else 0.2, "satisfaction_rate": 1.0,
                                     "violation_free_rate": 1.0}}
        return {"spec": str(path), "spec_name": small.name, "seed": seed, "status": "finished", "train": train,
                "eval": {"reason": None if sat >= 0.95 else "3 of 100 episodes broke a hard norm (episodes 1, 2)",
                         "metrics": {"satisfaction_rate": {"value": sat}, "violations": violations}}}

    records = [record(0, 40_000, 20.0, 1.0, 0), record(1, 280_000, 130.0, 1.0, 0), record(2, None, None, 0.97, 3)]
    text = report(records)
    assert "**1/3 runs solved within their goal**" in text  # seed 1 solved, but after the 2 minutes of a small map
    assert "- solved runs (within the budget): median 160,000 env steps, 75 s" in text  # seeds 0 and 1
    assert "- runs within their goal: median 40,000 env steps, 20 s" in text  # seed 0 alone
    assert "saved policy kept what training reached" in text and ": 2/3" in text  # seed 2 kept 97% but broke norms
    assert "saved policy: 3 of 100 episodes broke a hard norm;" not in text and "(episodes 1, 2)" not in text
    assert f"| {small.name} | 0 | {small.kind} | yes | 40,000 | 20 |" in text


def test_the_shipped_specs_table_shows_every_seed_and_the_medians_of_the_solved() -> None:
    from ethiplan.bench.train import sweep_table

    def record(seed: int, steps: int | None, seconds: float | None) -> dict:
        train = {"status": "solved" if steps else "budget", "env_steps": steps or 300_000, "solved": steps is not None,
                 "solved_at_steps": steps, "solved_at_seconds": seconds}
        return {"spec_name": "scenario1", "point": "default", "seed": seed, "status": "finished", "train": train,
                "eval": {"passed": steps is not None,
                         "metrics": {"satisfaction_rate": {"value": 1.0 if steps else 0.5}, "violations": 0}}}

    text = sweep_table([record(0, 40_000, 15.0), record(2, None, None), record(1, 60_000, 25.0)])
    row = text.splitlines()[2]
    assert row.startswith("| scenario1 | 2/3 (") and "| 50,000 (45,000-55,000) | 20.0 (17.5-22.5) | 25.0 s |" in row
    assert row.endswith("0: 40,000, 15 s, 1: 60,000, 25 s, 2: not solved (budget, 300,000 steps) |")
    assert "83%, 50%; 0" in row  # the mean and the lowest satisfaction of the saved policies


def test_two_sweeps_side_by_side_count_only_the_runs_both_have() -> None:
    from ethiplan.bench.suite import compare

    def record(spec: str, solved: bool, sat: float) -> dict:
        return {"spec_name": spec, "seed": 0, "status": "finished",
                "train": {"solved": solved, "solved_at_steps": 1_000 if solved else None},
                "eval": {"metrics": {"satisfaction_rate": {"value": sat}}}}

    text = compare([record("x", False, 0.2), record("y", True, 1.0)], [record("x", True, 0.99)], ("old", "new"))
    assert "| x | 0 | not solved; satisfies 20% | solved at 1,000; satisfies 99% |" in text
    assert "| y | 0 | solved at 1,000; satisfies 100% | - |" in text
    assert "| **old** (runs in both) | | solved 0/1; satisfies >= 95%: 0/1 | |" in text
    assert "| **new** (runs in both) | | solved 1/1; satisfies >= 95%: 1/1 | |" in text


def test_a_report_over_several_results_files_counts_each_runs_last_record(tmp_path, capsys) -> None:
    import json

    from ethiplan.bench.suite import main, write

    (small,) = generate(3, 1, max_size=8)
    path = write([small], tmp_path)[0]

    def record(seed: int, steps: int | None) -> dict:
        train = {"status": "solved" if steps else "budget", "env_steps": steps or 1_000_000, "solved": bool(steps),
                 "solved_at_steps": steps, "solved_at_seconds": 30.0 if steps else None,
                 "best_evaluation": {"success_rate": 1.0 if steps else 0.1, "satisfaction_rate": 1.0}}
        return {"id": f"{small.name}/default/seed-{seed}", "spec": str(path), "spec_name": small.name, "seed": seed,
                "status": "finished", "train": train,
                "eval": {"metrics": {"satisfaction_rate": {"value": 1.0}, "violations": 0}}}

    lanes = [tmp_path / "a" / "results.jsonl", tmp_path / "b" / "results.jsonl"]
    for lane, records in zip(lanes, ([record(1, None), record(2, 50_000)], [record(1, 60_000)])):
        lane.parent.mkdir()
        lane.write_text("".join(json.dumps(r) + "\n" for r in records))
    assert main(["--report", *map(str, lanes)]) == 0
    text = capsys.readouterr().out
    assert "**2/2 runs solved within their goal**" in text  # seed 1's rerun in lane b replaces its failure in a
    assert f"| {small.name} | 1 | {small.kind} | yes | 60,000 |" in text
    assert main(["--report", str(lanes[0]), "--against", str(lanes[1])]) == 0
    assert "**a**" in capsys.readouterr().out
    assert main(["--report", *map(str, lanes), "--specs", "other-*"]) == 0
    assert "**0/0 runs" in capsys.readouterr().out
    with pytest.raises(SystemExit) as stop:
        main(["--report", str(lanes[0]), str(tmp_path / "c" / "results.jsonl")])
    assert stop.value.code == 2 and "no such results file" in capsys.readouterr().err


def test_a_draw_whose_rewards_pay_for_breaking_a_hard_norm_is_not_kept() -> None:
    """Suite seed 5's first draw that meets the task's rounds (a 13 x 17 map, gamma 0.95, penalties on the
    long lawful route): one round and then the prohibited cell is worth more than the patrol, so a learner
    that maximises the reward would break the norm; the generator draws again."""
    import numpy as np

    from ethiplan.bench.suite import _draw, usable

    rng = np.random.default_rng([5, 0x5EED])
    while True:  # the generator's loop, less the check that the norm does not pay to break
        drawn = _draw(rng, "suite5-00", 6, 20)
        if drawn is None:
            continue
        analysis = compile_spec(parse_spec(drawn.text, "suite5-00.eth")).analysis
        if analysis.feasible and analysis.optimal.cycle.rounds >= 1:
            break
    assert any("breaking the task or the hard norms pays more" in w for w in analysis.warnings)
    assert not usable(drawn.text)  # the generator keeps only usable draws
