"""The tabular oracle of exploration (``ethiplan.bench.tabular``) on a tiny spec."""

from __future__ import annotations

from agent_fixtures import corridor

from ethiplan.bench.tabular import tabular_rounds


def rounds(**options) -> float:
    # 100-step episodes on the 5-cell corridor, greedy (epsilon 0.05) after 1,000 of the 8,000 steps:
    # shuttling a -> b takes 8 steps a round, so a learnt table completes about 12 rounds an episode.
    run = tabular_rounds(corridor(), budget=8_000, num_envs=4, epsilon_decay_steps=1_000, **options)
    assert run.buckets == (0,) and run.episodes == (80,)
    return run.rounds[0]


def test_a_step_cost_traps_a_pessimistic_table_and_optimism_frees_it() -> None:
    optimistic = rounds(init=0.0)
    assert optimistic > 8
    # Initialised at idling's value (the step cost forever), the table never leaves it...
    assert rounds(init=-1.0) < 1
    # ...unless untried actions count more, on the state or on the agent's own view.
    assert rounds(init=-1.0, optimism=1.0) > 8
    assert rounds(init=-1.0, optimism=1.0, view=True) > 8


def test_the_same_seed_gives_the_same_run() -> None:
    assert rounds(init=0.0, seed=3) == rounds(init=0.0, seed=3)
