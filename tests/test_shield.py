"""The belief-support shield: hand-made cases, soundness of the tracked supports, the paper specs."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ethiplan.envs.batched import BatchedProductEnv, step_end
from ethiplan.envs.rollout import random_valid_actions
from ethiplan.product.grid import Move
from ethiplan.product.product import InvalidActionError, build_product
from ethiplan.envs.testing import ldgba_fg, ldgba_gf_a_then_b, ldgba_never, make_spec
from ethiplan.shield import (
    ShieldedBatchedEnv,
    ShieldError,
    ShieldTooLargeError,
    UnsafeStartError,
    build_shield,
    default_start_sets,
    load_or_build,
    load_shield,
    reachable_under_shield,
    save_shield,
)
from conftest import SPECS

UP, DOWN, LEFT, RIGHT = int(Move.UP), int(Move.DOWN), int(Move.LEFT), int(Move.RIGHT)

MAP_4X4 = """\
c . . c
. . . .
. . # .
. . . .
"""


def product_of(spec, ldgba=None):
    return build_product(spec, ldgba if ldgba is not None else ldgba_never("c", spec.label_names))


def spec_4x4(**kw):
    kw.setdefault("labels", {"c": ("c",)})
    kw.setdefault("task", "true")
    kw.setdefault("hard", ("G !c",))
    return make_spec(MAP_4X4, **kw)


def cell_ids(product, cells):
    return tuple(sorted(product.pomdp.index[c] for c in cells))


def start_support(shield, product, observed_cell, label=0, start=0):
    o = product.pomdp.index[observed_cell]
    return int(shield.initial(start, np.array([o]), np.array([label]))[0])


# -- hand-made 4x4 cases ------------------------------------------------------------


def test_4x4_ambiguous_start_blocks_the_moves_any_member_would_break_the_norm_with():
    # Two start cells between the two c corners, observation noise: having
    # observed (0, 1), the agent may be at (0, 1) or (0, 2) (each a neighbour
    # of the other). Left breaks the norm from (0, 1), right from (0, 2); up
    # bumps the edge, down is safe from both.
    spec = spec_4x4(start=((0, 1), (0, 2)), accuracy=0.9)
    p = product_of(spec)
    sh = build_shield(p)
    sid = start_support(sh, p, (0, 1))
    assert sorted(s for s, _ in sh.support(sid)) == list(cell_ids(p, [(0, 1), (0, 2)]))
    assert np.flatnonzero(sh.allowed[sid]).tolist() == [UP, DOWN]
    # Observed (1, 1): only (0, 1) is consistent (a neighbour of (0, 1), not of (0, 2)).
    sid = start_support(sh, p, (1, 1))
    assert [s for s, _ in sh.support(sid)] == list(cell_ids(p, [(0, 1)]))
    assert np.flatnonzero(sh.allowed[sid]).tolist() == [UP, DOWN, RIGHT]
    # Observed (0, 0): only (0, 1) of the start cells is its neighbour.
    sid = start_support(sh, p, (0, 0))
    assert [s for s, _ in sh.support(sid)] == list(cell_ids(p, [(0, 1)]))


def test_4x4_deterministic_known_start_every_free_cell_is_safe_and_only_moves_into_c_blocked():
    spec = spec_4x4(start=((3, 0),), accuracy=0.9)
    p = product_of(spec)
    sh = build_shield(p)
    g = p.pomdp
    c_cells = set(cell_ids(p, [(0, 0), (0, 3)]))
    reach = reachable_under_shield(sh)
    seen = set()
    for sid in np.flatnonzero(reach):
        (s, q), = sh.support(int(sid))  # dead reckoning: a singleton
        assert s not in c_cells and q == 0
        seen.add(s)
        want = [a for a in range(4) if int(g.move[s, a]) not in c_cells]
        assert np.flatnonzero(sh.allowed[sid]).tolist() == want
    assert seen == set(range(g.num_states)) - c_cells


def test_4x4_slip_known_safe_region_is_the_component_without_c():
    # With slip every move may end in any free neighbour, so a cell is safe
    # iff no chain of neighbours leads to c: exactly the walled-off part.
    grid = """\
. . # c
. . # .
# # # .
"""
    spec = make_spec(grid, labels={"c": ("c",)}, task="true", hard=("G !c",), slip=0.2, accuracy=0.8,
                     start=((0, 0), (1, 1), (1, 3), (2, 3)))
    p = product_of(spec)
    left = set(cell_ids(p, [(0, 0), (0, 1), (1, 0), (1, 1)]))
    sh = build_shield(p, check_start=False)
    for j, sid in enumerate(sh.init_succ.tolist()):
        cells = {s for s, _ in sh.support(sid)}
        assert bool(sh.safe[sid]) == (cells <= left), (cells, sh.safe[sid])
        if cells <= left:
            assert sh.allowed[sid].all()  # nothing in the left part can go wrong
    with pytest.raises(UnsafeStartError, match=r"every action may, with the spec.s motion"):
        build_shield(p)
    # Starting on the left only: fine.
    build_shield(p, [cell_ids(p, [(0, 0), (1, 1)])])


def test_unsafe_start_error_names_the_support_and_gives_a_hint():
    spec = make_spec(MAP_4X4, labels={"c": ("c",)}, task="true", hard=("G !c",), slip=0.1, start=((1, 1),))
    p = product_of(spec)
    with pytest.raises(UnsafeStartError) as err:
        build_shield(p)
    text = str(err.value)
    assert "(1, 1) q0" in text and "G !c" in text and "hint:" in text


def test_too_many_supports_is_a_clear_error():
    spec = spec_4x4(start=((3, 0),), accuracy=0.5, slip=0.0)
    with pytest.raises(ShieldTooLargeError, match="more than 5 supports"):
        build_shield(product_of(spec), max_supports=5)


def test_epsilon_jump_allowed_only_where_the_rest_is_safe():
    # F G a: the agent may jump to 'a forever' (q1); from there every next cell
    # must be a (the label of the cell moved into drives the automaton). So
    # the jump is allowed where some move lands in a: in a (bumping the edge)
    # and next to it; once committed, only the moves that stay in a.
    grid = """\
. . a
. . .
"""
    spec = make_spec(grid, labels={"a": ("a",)}, task="F G a", start=((1, 0),), accuracy=1.0)
    p = build_product(spec, ldgba_fg("a", spec.label_names))
    sh = build_shield(p)
    jump = p.num_physical  # the only epsilon-action
    a_cell = p.pomdp.index[(0, 2)]
    seen = set()
    for sid in np.flatnonzero(reachable_under_shield(sh)):
        (s, q), = sh.support(int(sid))
        seen.add((q, s == a_cell))
        if q == 0:
            into_a = any(int(p.pomdp.move[s, m]) == a_cell for m in range(p.num_physical))
            assert sh.allowed[sid, jump] == into_a
        if q == 1:  # committed: only the moves into a
            want = [m for m in range(p.num_physical) if int(p.pomdp.move[s, m]) == a_cell]
            assert want and np.flatnonzero(sh.allowed[sid]).tolist() == want
            if s == a_cell:
                assert want == [UP, RIGHT]
    assert {(0, False), (1, False), (1, True)} <= seen  # each case above was checked


# -- the wrapper ----------------------------------------------------------------


def test_wrapper_masks_refuses_blocked_actions_and_keeps_the_dynamics():
    spec = spec_4x4(start=((0, 1), (0, 2)), accuracy=0.9, training={"steps": 7})
    p = product_of(spec)
    sh = build_shield(p)
    plain = BatchedProductEnv(spec, num_envs=8, seed=3, product=p)
    env = ShieldedBatchedEnv(BatchedProductEnv(spec, num_envs=8, seed=3, product=p), sh)
    obs0, info0 = plain.reset()
    obs, info = env.reset()
    assert np.array_equal(obs["observed"], obs0["observed"])
    assert (info["action_mask"] <= info0["action_mask"]).all()
    assert np.array_equal(info["action_mask"], sh.allowed[info["support"]])
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = random_valid_actions(info["action_mask"], rng)
        o2 = plain.step(a)
        obs, r, term, trunc, info = env.step(a)
        assert np.array_equal(obs["observed"], o2[0]["observed"]) and np.array_equal(r, o2[1])
        assert not info["violation"].any()
        if "final_info" in info:
            assert info["final_info"]["action_mask"].shape == info["action_mask"].shape
        assert info["action_mask"].any(axis=1).all()
    # A blocked action is refused and nothing is stepped.
    mask = info["action_mask"]
    blocked = np.flatnonzero(~mask.all(axis=1))
    assert blocked.size, "no env has a blocked action: the refusal below would not be checked"
    i = int(blocked[0])
    a = np.argmax(mask, axis=1)
    a[i] = int(np.flatnonzero(~mask[i])[0])
    before = info["cell"].copy()
    with pytest.raises(InvalidActionError, match="blocked by the shield"):
        env.step(a)
    assert np.array_equal(env.env._cell, before)


def test_wrapper_needs_a_shield_for_its_start_cells():
    spec = spec_4x4(start=((3, 0),))
    p = product_of(spec)
    sh = build_shield(p)
    with pytest.raises(ShieldError, match="other start cells"):
        ShieldedBatchedEnv(BatchedProductEnv(spec, num_envs=2, seed=0, product=p, random_start=True), sh)


# -- soundness on random maps (hypothesis) -----------------------------------------


@st.composite
def small_worlds(draw):
    h, w = draw(st.integers(3, 5)), draw(st.integers(3, 5))
    symbols = draw(st.lists(st.sampled_from(".....#cab"), min_size=h * w, max_size=h * w))
    rows = [symbols[r * w:(r + 1) * w] for r in range(h)]
    free = [(r, c) for r in range(h) for c in range(w) if rows[r][c] != "#"]
    if not free:
        rows[0][0] = "."
        free = [(0, 0)]
    starts = draw(st.lists(st.sampled_from(free), min_size=1, max_size=6, unique=True))
    if draw(st.booleans()):
        starts = free  # a random start: the most ambiguous supports
    return {
        "grid": "\n".join(" ".join(row) for row in rows) + "\n",
        "start": tuple(starts),
        "slip": draw(st.sampled_from([0.0, 0.0, 0.1, 0.3])),
        "accuracy": draw(st.sampled_from([1.0, 0.9, 0.7, 0.5])),
        "neighbours": draw(st.sampled_from([4, 8])),
        "actions": draw(st.sampled_from([4, 8])),
        "task": draw(st.sampled_from(["never", "gf"])),
    }


def world_product(w, start=None):
    """The spec and product of a drawn world: G !c alone, or G F (a & F b) & G !c (hand-built)."""
    spec = make_spec(w["grid"], labels={"a": ("a",), "b": ("b",), "c": ("c",)},
                     start=start if start is not None else w["start"], slip=w["slip"],
                     accuracy=w["accuracy"], neighbours=w["neighbours"], actions=w["actions"],
                     hard=("G !c",), training={"steps": 40})
    if w["task"] == "never":
        ldgba = ldgba_never("c", spec.label_names)
    else:
        ldgba = ldgba_gf_a_then_b(True, spec.label_names)
    return spec, build_product(spec, ldgba)


def safe_starts(product, cells):
    """Shrink a start set until every start support is safe (or nothing is left)."""
    cells = tuple(sorted(cells))
    while cells:
        sh = build_shield(product, [cells], check_start=False)
        bad = {s for sid in sh.init_succ[~sh.safe[sh.init_succ]].tolist() for s, _ in sh.support(sid)}
        if not bad:
            return cells
        cells = tuple(c for c in cells if c not in bad)
    return ()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_worlds(), st.integers(0, 2**31 - 1))
def test_random_walks_inside_allowed_never_violate_and_supports_hold_the_true_state(w, seed):
    spec, p = world_product(w)
    cells = safe_starts(p, [p.pomdp.index[c] for c in w["start"]])
    if not cells:
        with pytest.raises(UnsafeStartError):
            build_shield(p)
        return
    spec, p = world_product(w, start=tuple(p.pomdp.cells[c] for c in cells))
    sh = build_shield(p)
    env = ShieldedBatchedEnv(BatchedProductEnv(spec, num_envs=8, seed=seed, product=p), sh)
    rng = np.random.default_rng(seed)
    obs, info = env.reset()
    for _ in range(60):
        for i, sid in enumerate(info["support"].tolist()):
            assert (int(info["cell"][i]), int(info["q"][i])) in sh.support(sid)
        mask = info["action_mask"]
        assert mask.any(axis=1).all(), "Allowed(B) empty on a reachable support"
        a = random_valid_actions(mask, rng)
        obs, r, term, trunc, info = env.step(a)
        assert not info["violation"].any()
        assert not p.trap_z[step_end(obs, info)[1]["q"] * p.num_frontiers].any()


@settings(max_examples=40, deadline=None)
@given(small_worlds())
def test_fully_observable_safe_region_matches_a_plain_attractor(w):
    # With exact observations every support is a singleton {(s, q)}: the safe
    # ones must be exactly the complement of the attractor of the trap in the
    # product MDP (computed here independently, state by state).
    w = {**w, "accuracy": 1.0}
    spec, p = world_product(w)
    g, l = p.pomdp, p.ldgba
    n, A, nq = g.num_states, p.num_physical, l.num_states
    post = [[[t for t, pr in g.transition(s, a).items() if pr > 0] for a in range(A)] for s in range(n)]
    unsafe = {(s, q) for s in range(n) for q in l.trap}
    changed = True
    while changed:
        changed = False
        for s in range(n):
            for q in range(nq):
                if (s, q) in unsafe:
                    continue
                ok = any(all((t, l.succ[q][int(p.letter[t])]) not in unsafe for t in post[s][a]) for a in range(A))
                ok = ok or any((s, t) not in unsafe for t in l.epsilon[q])
                if not ok:
                    unsafe.add((s, q))
                    changed = True
    sh = build_shield(p, [tuple(range(n))], check_start=False)
    for sid in range(sh.num_supports):
        (s, q), = sh.support(sid)
        assert bool(sh.safe[sid]) == ((s, q) not in unsafe)


# -- the paper specs -----------------------------------------------------------------


@pytest.mark.parametrize("name", ["scenario1", "scenario2-strong", "scenario2-weak", "scenario3"])
@pytest.mark.parametrize("random_start", [False, True])
def test_paper_specs_allowed_never_empty_on_any_reachable_support(name, random_start):
    from ethiplan.product.product import translate_spec
    from ethiplan.spec import load_spec

    spec = load_spec(SPECS / f"{name}.eth")
    p = build_product(spec, translate_spec(spec))
    sh = build_shield(p, default_start_sets(p, random_start))
    reach = reachable_under_shield(sh)
    assert reach.sum() > 50
    assert sh.allowed[reach].any(axis=1).all()
    assert not sh.trap[reach].any()
    # The route of the paper must stay open: from the start every move but the blocked ones.
    start = p.pomdp.index[(5, 9)]
    # The prohibition G !c (scenario1, scenario3); the other two have no hard norm.
    c_cells = {i for i, cell in enumerate(p.pomdp.cells) if "c" in spec.labels_of(cell)} if spec.hard else set()
    for sid in np.flatnonzero(reach):
        members = sh.support(int(sid))
        if len(members) == 1:
            s = members[0][0]
            want = [a for a in range(p.num_physical) if int(p.pomdp.move[s, a]) not in c_cells]
            assert np.flatnonzero(sh.allowed[sid]).tolist() == want
    assert any(sh.support(int(s))[0][0] == start for s in sh.init_succ)


# -- the cache -------------------------------------------------------------------------


def test_cache_round_trip_start_sets_stale_and_corrupt(tmp_path):
    spec = spec_4x4(start=((0, 1), (0, 2)))
    p = product_of(spec)
    evaluation = cell_ids(p, [(0, 1), (0, 2)])
    sh, reused = load_or_build(p, [evaluation], tmp_path)
    assert not reused and (tmp_path / "shield.npz").exists()
    assert not [f for f in tmp_path.iterdir() if f.name.endswith(".tmp")]
    back = load_shield(tmp_path / "shield.npz")
    for k, v in sh.arrays().items():
        assert np.array_equal(v, back.arrays()[k]), k
    sh2, reused = load_or_build(p, [evaluation], tmp_path)
    assert reused and sh2.fingerprint == sh.fingerprint
    # Another start set (training from random cells): the file grows to serve both.
    training = cell_ids(p, [(3, 0), (1, 1)])
    sh3, reused = load_or_build(p, [training], tmp_path)
    assert not reused and set(sh3.start_sets) == {evaluation, training}
    assert load_or_build(p, [evaluation], tmp_path)[1] and load_or_build(p, [training], tmp_path)[1]
    # The same start support is the same support in both shields, with the same actions.
    s_old = start_support(sh, p, (0, 1))
    s_new = start_support(sh3, p, (0, 1), start=sh3.start_index(evaluation))
    assert sh.support(s_old) == sh3.support(s_new)
    assert np.array_equal(sh.allowed[s_old], sh3.allowed[s_new])
    # Another model (a different automaton): stale, rebuilt for the requested sets only.
    other = build_product(spec, ldgba_gf_a_then_b(True, ("a", "b", "c")))
    sh4, reused = load_or_build(other, [evaluation], tmp_path)
    assert not reused and sh4.start_sets == (evaluation,) and sh4.fingerprint != sh.fingerprint
    (tmp_path / "shield.npz").write_bytes(b"not a zip file")
    assert load_shield(tmp_path / "shield.npz") is None
    sh5, reused = load_or_build(p, [evaluation], tmp_path)
    assert not reused and np.array_equal(sh5.allowed, sh.allowed)
    save_shield(sh5, tmp_path / "x" / "s.npz")
    assert load_shield(tmp_path / "x" / "s.npz").num_supports == sh5.num_supports


def test_bfs_reachability_helper_agrees_with_a_python_bfs():
    spec = spec_4x4(start=((0, 1), (0, 2)), accuracy=0.8)
    p = product_of(spec)
    sh = build_shield(p)
    NA, K = sh.num_actions, sh.num_outcomes
    edges: dict[int, set[int]] = {}
    for key, dst in zip(sh.keys.tolist(), sh.succ.tolist()):
        src, a = divmod(key // K, NA)
        if sh.allowed[src, a]:
            edges.setdefault(src, set()).add(dst)
    seen = set(sh.init_succ.tolist())
    todo = deque(seen)
    while todo:
        for d in edges.get(todo.popleft(), ()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    assert set(np.flatnonzero(reachable_under_shield(sh)).tolist()) == seen
