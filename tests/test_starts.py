"""Training starts after a word of labels: the words, their automaton states, and the trainer's use of them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent_fixtures import guarded
from ethiplan.agent.starts import PrefixStarts
from ethiplan.compile import compile_spec
from ethiplan.spec import load_spec
from ethiplan.spec.options import resolve

SPECS = Path(__file__).resolve().parent.parent / "specs"


def ldgba_run(product, spec, window: np.ndarray) -> tuple[int, bool]:
    """The LDGBA's state after the window's letters, each followed by an unlabelled cell, read off
    ``ldgba.succ`` (not the product's tables); and whether a state on the way was a trap."""
    aut = product.ldgba
    unlabelled = 0 in set(np.asarray(product.pomdp.label_code).tolist())
    q, trapped = aut.initial, False
    for code in window[window != 0].tolist():
        props = [name for i, name in enumerate(spec.label_names) if code >> i & 1]
        for letter in (aut.letter_of(props),) + ((0,) if unlabelled else ()):
            q = aut.succ[q][letter]
            trapped = trapped or q in aut.trap
    return q, trapped


@pytest.mark.parametrize("name", ["scenario1.eth", "conditional.eth", "scenario3.eth"])
def test_every_start_is_the_ldgba_state_its_window_leads_to_and_never_a_trap(name: str) -> None:
    spec = load_spec(SPECS / name)
    product = compile_spec(spec).product
    starts = PrefixStarts(product, 3)
    assert len(starts) > 0
    for z, table in zip(starts.z.tolist(), starts.windows):
        assert table.shape[1] == 3 and (table[:, -1] != 0).all()
        for window in table:
            word = window[window != 0]
            assert (window[:3 - len(word)] == 0).all()  # right-aligned, as the label window
            assert (word[1:] != word[:-1]).all()  # consecutive label sets differ
            q, trapped = ldgba_run(product, spec, window)
            assert not trapped and product.q_of(z) == q


def test_words_through_a_prohibited_label_are_left_out() -> None:
    spec = guarded()  # hard G !c
    product = compile_spec(spec).product
    c = 1 << spec.label_names.index("c")
    starts = PrefixStarts(product, 2)
    words = np.concatenate(starts.windows)
    assert len(words) and not (words & c).any()
    # a, b, then a after b and b after a: every word of the other labels is there.
    a, b = (1 << spec.label_names.index(x) for x in "ab")
    assert {tuple(w) for w in words.tolist()} == {(0, a), (0, b), (a, b), (b, a)}


def test_draws_cover_every_reached_state_and_are_seeded() -> None:
    product = compile_spec(load_spec(SPECS / "scenario1.eth")).product
    starts = PrefixStarts(product, 3)
    z1, w1 = starts.draw(np.random.default_rng(3), 400)
    z2, w2 = starts.draw(np.random.default_rng(3), 400)
    assert np.array_equal(z1, z2) and np.array_equal(w1, w2)
    assert set(z1.tolist()) == set(starts.z.tolist())
    for z, w in zip(z1.tolist(), w1):
        table = starts.windows[starts.z.tolist().index(z)]
        assert (table == w).all(axis=1).any()


def test_the_trainer_starts_its_episodes_after_words_and_the_env_agrees() -> None:
    from ethiplan.agent.train import Trainer

    spec = guarded()
    cfg = resolve(spec.training, None, {"num_envs": 8, "device": "cpu", "seed": 1, "prefix_starts": 1.0,
                                        "learning_starts": 10_000})
    t = Trainer(spec, cfg)
    assert (t.hist.labels[:, -1] != 0).all()  # every copy starts after a word
    assert np.array_equal(t.env._z, t.z)
    assert np.array_equal(t.mask, t.product.mask[t.z])
    for _ in range(300):  # episodes of 100 steps end and restart after words too
        t.step()
        assert np.array_equal(t.env._z, t.z)
    assert t.episodes >= 8
    off = Trainer(spec, resolve(spec.training, None, {"num_envs": 8, "device": "cpu", "seed": 1}))
    assert off.prefixes is None and (off.hist.labels == 0).all()
    assert (off.z == off.product.initial_z).all()


def test_only_a_copy_that_has_not_stepped_can_be_moved() -> None:
    from ethiplan.envs.batched import BatchedProductEnv

    spec = guarded()
    env = BatchedProductEnv(spec, num_envs=2, seed=0)
    _, info = env.reset()
    env.step(np.flatnonzero(info["action_mask"][0])[:1].repeat(2))
    with pytest.raises(RuntimeError, match="not stepped"):
        env.start_in(np.array([0]), np.array([env.product.initial_z]))
