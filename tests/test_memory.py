"""The label window derived from the spec: the ambiguity of windows, the choice of k, and where k is used."""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.agent.memory import (LONGEST, SHORTEST, SLACK, ambiguity, choose_window, derived_label_history,
                                   with_label_history)
from ethiplan.compile import compile_spec
from ethiplan.spec import load_spec, parse_spec
from ethiplan.spec.options import resolve

SPECS = Path(__file__).resolve().parents[1] / "specs"

# Two goals at the ends of a corridor of four labelled cells: a step back on the way
# between them fills a short window with the corridor's labels, so only a longer one
# still holds the goal that was visited last (which the frontier remembers).
CORRIDOR = """
map {
  a 1 2 3 4 b
}
start (0, 0)
labels { a: a  b: b  s1: 1  s2: 2  s3: 3  s4: 4 }
task G F a & G F b
soft s1 -0.01
soft s2 -0.01
soft s3 -0.01
soft s4 -0.01
"""


def _oracle(windows: np.ndarray, states: np.ndarray, k: int) -> float:
    groups: dict[tuple, Counter] = defaultdict(Counter)
    for window, state in zip(windows.tolist(), states.tolist()):
        groups[tuple(window[-k:])][state] += 1
    return 1.0 - sum(max(c.values()) for c in groups.values()) / len(states)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 6), st.lists(st.tuples(st.lists(st.integers(0, 3), min_size=6, max_size=6),
                                              st.integers(0, 2)), min_size=1, max_size=80))
def test_ambiguity_is_the_share_of_steps_outside_their_windows_most_frequent_state(width, rows) -> None:
    windows = np.array([w[-width:] for w, _ in rows], dtype=np.int64)
    states = np.array([s for _, s in rows], dtype=np.int64)
    amb = ambiguity(windows, states)
    assert amb == pytest.approx([_oracle(windows, states, k) for k in range(1, width + 1)])
    # A longer window only splits the groups of a shorter one.
    assert all(longer <= shorter + 1e-12 for shorter, longer in zip(amb, amb[1:]))


def test_the_chosen_window_is_the_shortest_within_the_slack_of_the_longest() -> None:
    assert choose_window(np.zeros(LONGEST)) == SHORTEST
    assert choose_window(np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.04, 0.04])) == 6
    assert choose_window(np.array([0.5, 0.4, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3])) == SHORTEST  # nothing to gain
    amb = np.array([0.5, 0.4, 0.3, 0.2, 0.1 + SLACK, 0.1 + SLACK, 0.1 + SLACK, 0.1])
    assert choose_window(amb) == 5


def test_a_corridor_of_labels_needs_a_longer_window_than_an_open_map() -> None:
    corridor = parse_spec(CORRIDOR, "corridor.eth")
    k = derived_label_history(corridor, compile_spec(corridor).product, 0.95)
    assert SHORTEST < k <= LONGEST
    assert derived_label_history(corridor, compile_spec(corridor).product, 0.95) == k  # a function of the spec
    scenario1 = load_spec(SPECS / "scenario1.eth")
    assert derived_label_history(scenario1, compile_spec(scenario1).product, 0.95) == SHORTEST


def test_options_keep_a_set_window_and_resolve_a_zero_one() -> None:
    corridor = parse_spec(CORRIDOR, "corridor.eth")
    product = compile_spec(corridor).product
    cfg = resolve(corridor.training, None, {"label_history": 0})
    derived = with_label_history(cfg, corridor, product)
    assert derived.label_history == derived_label_history(corridor, product, cfg.gamma)
    assert with_label_history(derived, corridor, product) is derived
    set_by_hand = resolve(corridor.training, None, {"label_history": 2})
    assert with_label_history(set_by_hand, corridor, product).label_history == 2


def test_the_trainer_builds_its_network_and_replay_for_the_derived_window() -> None:
    from ethiplan.agent.train import Trainer

    corridor = parse_spec(CORRIDOR, "corridor.eth")
    product = compile_spec(corridor).product
    options = resolve(corridor.training, None, {"device": "cpu", "num_envs": 2, "label_history": 0})
    trainer = Trainer(corridor, options, product=product)
    k = derived_label_history(corridor, product, trainer.cfg.gamma)
    assert trainer.cfg.label_history == trainer.shape.label_history == k
    assert trainer.hist.labels.shape == (2, k) and trainer.replay.labels.shape[-1] == k


def test_without_a_spec_the_window_is_the_papers() -> None:
    from ethiplan.agent.memory import label_history_of

    cfg = resolve({}, None, {"label_history": 0})
    assert label_history_of(cfg, None, None) == SHORTEST
