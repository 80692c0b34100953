"""The product env on automata from the real translator: tables vs a direct reading of Def. 3."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ethiplan.envs.testing import make_spec

MAP = ". a . b\n. # # .\nc . . a\n"
LABELS = {"a": ("a",), "b": ("b",), "c": ("c",)}
FORMULAS = [
    "G F a & G F b & G F c",
    "F G a",
    "G (a -> F b) & G F c",
    "G F (a & F b) & G !c",
    "(a U b) & G F c",
    "F G !c & G F b",
]


@settings(max_examples=18, deadline=None)
@given(formula=st.sampled_from(FORMULAS), seed=st.integers(0, 2**20), slip=st.sampled_from([0.0, 0.2]))
def test_env_follows_definition_3_on_translated_automata(formula, seed, slip):
    from ethiplan.automata.translate import translate
    from ethiplan.envs.gym_env import ProductEnv

    spec = make_spec(MAP, labels=LABELS, start=((1, 0),), task=formula, slip=slip,
                     soft=(("b", -0.1),), training={"steps": 10**6})
    ldgba = translate(formula)
    env = ProductEnv(spec, ldgba, end_on_violation=False)
    A = env.product.num_physical
    full = (1 << ldgba.num_sets) - 1
    q, frontier = ldgba.initial, full
    _, info = env.reset(seed=seed)
    chooser = np.random.default_rng(seed)
    for _ in range(150):
        a = int(chooser.choice(np.flatnonzero(info["action_mask"])))
        _, reward, _, _, info = env.step(a)
        if a >= A:
            target = env.product.eps_targets[a - A]
            assert target in ldgba.epsilon[q]
            q = target
            assert reward == 0.0 and info["q"] == q and info["epsilon"]
            continue
        labels = spec.labels_of(env.product.pomdp.cells[info["cell"]])
        letter = ldgba.letter_of(labels)
        m = ldgba.marks[q][letter]
        expect = spec.rewards.step + (-0.1 if "b" in labels else 0.0)
        if m & frontier:
            expect += spec.rewards.accept
            frontier &= ~m
            if not frontier:
                frontier = (full & ~m) or full
        q = ldgba.succ[q][letter]
        assert (info["q"], info["frontier"]) == (q, frontier)
        assert reward == pytest.approx(expect, abs=1e-12)
        valid = {A + k for k, t in enumerate(env.product.eps_targets) if t in ldgba.epsilon[q]}
        assert set(np.flatnonzero(info["action_mask"][A:]) + A) == valid


@settings(max_examples=12, deadline=None)
@given(formula=st.sampled_from(FORMULAS), start=st.sampled_from([(1, 0), (0, 3), (2, 1)]))
def test_optimal_lasso_satisfies_the_formula(formula, start):
    from ethiplan.automata.translate import translate
    from ethiplan.ltl.lasso import evaluate
    from ethiplan.ltl.parse import parse_ltl
    from ethiplan.verify import analyse

    spec = make_spec(MAP, labels=LABELS, start=(start,), task=formula, accept=1.0, step=-0.01)
    analysis = analyse(spec, translate(formula))
    # (a U b) & G F c cannot hold from a start outside a and b: nothing to check there.
    assume(analysis.feasible)
    cycle = analysis.optimal.cycle
    assume(cycle.rounds > 0 or translate(formula).num_sets == 0)  # else the rewards do not pay for the task
    word = lambda cells: [spec.labels_of(tuple(c)) for c in cells]  # noqa: E731
    assert evaluate(parse_ltl(formula), word(cycle.prefix), word(cycle.cells))
