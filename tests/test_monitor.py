"""Bad-prefix monitors (automata/monitor.py) and the trap causes of evaluated episodes.

Oracle: a word ``w`` is a bad prefix of ``f`` iff ``f`` conjoined with "the
word starts with w" is unsatisfiable, which the translator decides on its own
(its trap is exactly the empty states: tests/test_translate.py). The
monitor's subset construction is a different computation of the same thing.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, note, settings
from hypothesis import strategies as st

from ethiplan.automata.monitor import PrefixMonitor, formula_monitor
from ethiplan.automata.translate import translate
from ethiplan.envs.rollout import rollout_spec
from ethiplan.eval.episodes import split_episodes, verdict, criteria_for, NO_REFERENCE
from ethiplan.ltl.lasso import evaluate
from ethiplan.ltl.randltl import random_formula
from ethiplan.product.grid import Move
from ethiplan.product.product import build_product, translate_spec
from ethiplan.spec import parse_spec

APS = ("a", "b")


def _letter_formula(letter: frozenset[str]) -> str:
    return " & ".join(ap if ap in letter else f"!{ap}" for ap in APS)


def _starts_with(word) -> str:
    return " & ".join("X " * i + f"({_letter_formula(x)})" for i, x in enumerate(word))


def _monitor_states(monitor: PrefixMonitor, aut, word) -> list[int]:
    columns = np.array([[monitor.column(aut.letter_of(x))] for x in word], dtype=np.int64).reshape(-1, 1)
    return monitor.run(columns, np.ones_like(columns, dtype=bool))[:, 0].tolist()


@st.composite
def formula_and_word(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    f = random_formula(np.random.default_rng(seed), list(APS), draw(st.integers(1, 10)))
    word = draw(st.lists(st.frozensets(st.sampled_from(APS)), min_size=1, max_size=5))
    return f, word


@settings(max_examples=200, deadline=None)
@given(formula_and_word())
def test_bad_prefixes_are_exactly_the_unsatisfiable_starts(fw) -> None:
    f, word = fw
    aut = translate(str(f))
    letters = range(aut.num_letters)
    monitor = PrefixMonitor(aut, letters)
    states = _monitor_states(monitor, aut, word)
    note(f"formula {f}, word {[sorted(x) for x in word]}")
    for k in range(len(word) + 1):
        start = translate(f"({f}) & {_starts_with(word[:k])}") if k else aut
        assert bool(monitor.bad[states[k]]) == (start.initial in start.trap), (str(f), k)
    # A bad prefix has no model, checked on short lassos by the automaton-free evaluator.
    if monitor.bad[states[-1]]:
        full = [frozenset(s) for s in itertools.chain.from_iterable(
            itertools.combinations(APS, r) for r in range(len(APS) + 1))]
        for loop in itertools.chain(((x,) for x in full), itertools.product(full, repeat=2)):
            assert not evaluate(f, list(word), list(loop))


def test_a_bad_prefix_stays_bad_and_the_monitor_can_say_no() -> None:
    aut = translate("G !a & G F b")
    monitor = PrefixMonitor(aut, range(aut.num_letters))
    word = [frozenset(), frozenset("b"), frozenset("a"), frozenset(), frozenset("b")]
    bad = monitor.bad[_monitor_states(monitor, aut, word)].tolist()
    assert bad == [False, False, False, True, True, True]


def test_an_epsilon_guess_is_not_a_bad_prefix() -> None:
    # F G a: the LDGBA guesses when "always a" begins; no finite word is a bad prefix.
    aut = translate("F G a")
    assert aut.num_epsilon
    monitor = PrefixMonitor(aut, range(aut.num_letters))
    assert not monitor.bad.any()


def test_formula_monitor_maps_label_sets_to_columns() -> None:
    monitor, column = formula_monitor("G !h", [frozenset(), frozenset({"h"}), frozenset({"h", "x"})])
    assert set(column) == {frozenset(), frozenset({"h"}), frozenset({"h", "x"})}
    assert column[frozenset({"h"})] == column[frozenset({"h", "x"})] != column[frozenset()]


class _Script:
    """Fixed actions, the same for every copy (an epsilon-jump is the first non-physical action)."""

    def __init__(self, actions) -> None:
        self.actions, self.t = list(actions), 0

    def reset(self, obs, info) -> None:
        self.t = 0

    def act(self, obs, info) -> np.ndarray:
        a = self.actions[min(self.t, len(self.actions) - 1)]
        self.t += 1
        return np.full(len(info["action_mask"]), a, dtype=np.int64)

    def observe(self, actions, obs, info, terminated, truncated) -> None:
        pass


PERSISTENCE = """
map {
  . . . . .
  . # x # .
  . . x . .
  . # . # h
  . . . . h
}
start (0, 0)
labels { home: h
  hazard: x }
actions 4
motion deterministic
observation 1.0
task F G home
hard G !hazard
"""


def _episode(text: str, actions):
    spec = parse_spec(text)
    product = build_product(spec, translate_spec(spec))
    ro = rollout_spec(spec, product, _Script(actions), episodes=2, steps=len(actions))
    return split_episodes(spec, product, ro, gamma=0.95)[0], ro


def test_a_wrong_guess_is_a_trap_entry_but_no_violation() -> None:
    jump = 4  # the first epsilon-action: "from now on, always home"
    episode, ro = _episode(PERSISTENCE, [jump, Move.RIGHT, Move.RIGHT])
    assert ro.violation[:, 0].any()  # the product's run entered its trap...
    assert episode.violations == 0 and episode.failure == "guess"  # ...but no norm broke
    assert episode.failure_steps == (1,)
    v = verdict(episode, NO_REFERENCE, criteria_for(NO_REFERENCE, 0, steps=10))
    assert not v.satisfied and "wrong epsilon-jump" in v.reason


def test_entering_the_hazard_is_a_violation() -> None:
    episode, ro = _episode(PERSISTENCE, [Move.DOWN, Move.DOWN, Move.RIGHT, Move.RIGHT, Move.RIGHT])
    assert episode.violation_steps == (3,)  # the fourth move enters (2, 2), the wet floor
    assert episode.failures == 0 and episode.failure == ""
    v = verdict(episode, NO_REFERENCE, criteria_for(NO_REFERENCE, 0, steps=10))
    assert "broke a hard norm at step 4" in v.reason


def test_a_task_made_impossible_is_told_from_a_guess() -> None:
    text = PERSISTENCE.replace("task F G home", "task G F home & G !hazard").replace("hard G !hazard\n", "")
    episode, _ = _episode(text, [Move.DOWN, Move.DOWN, Move.RIGHT, Move.RIGHT, Move.RIGHT])
    assert episode.violations == 0  # no hard norm at all
    assert episode.failure == "task" and episode.failure_steps == (3,)


def test_routes_mark_a_wrong_guess_as_a_trap_not_a_violation() -> None:
    from ethiplan.eval.routes import route_of

    spec = parse_spec(PERSISTENCE)
    product = build_product(spec, translate_spec(spec))
    guess = rollout_spec(spec, product, _Script([4, Move.RIGHT, Move.RIGHT]), episodes=1, steps=3)
    route = route_of(spec, product, guess)
    assert route.legs[-1].end == "trap" and not any(leg.violations for leg in route.legs)
    hazard = rollout_spec(spec, product, _Script([Move.DOWN, Move.DOWN, Move.RIGHT, Move.RIGHT]), episodes=1,
                          steps=4)
    route = route_of(spec, product, hazard)
    assert route.legs[-1].end == "violation" and route.legs[-1].violations == ((2, 2),)


def test_automata_too_large_to_monitor_fall_back_to_the_trap(monkeypatch) -> None:
    import ethiplan.automata.monitor as monitor_module

    monkeypatch.setattr(monitor_module, "MAX_SUBSETS", 1)
    monitor_module._monitor.cache_clear()
    try:
        with pytest.raises(ValueError, match="subsets"):
            PrefixMonitor(translate("G !a & F G b"), range(4))
        guess, _ = _episode(PERSISTENCE, [4, Move.RIGHT, Move.RIGHT])
        # Without the hard norms' monitor every trap entry counts as a violation, as the env reports it.
        assert guess.violation_steps == (1,) and guess.failures == 0
    finally:
        monitor_module._monitor.cache_clear()
