"""Cross-check of the shield against Storm's POMDP winning regions (stormpy, test-only).

Storm's qualitative POMDP analysis (``stormpy.pomdp.create_iterative_policy_search``,
Junges, Jansen and Seshia, CAV 2021) computes the *almost-sure reach-avoid*
winning region: the belief supports from which some strategy reaches a goal
with probability 1 without touching a bad state. Ethiplan's shield is a
*safety* region: avoid the bad states forever, no goal. Two checks:

1. Safety through Storm, exactly: add a coin to the product POMDP (every
   action first goes to an absorbing ``done`` state with probability 1/2, else
   moves as usual). ``done`` is then reached almost surely whatever the agent
   does, so "reach ``done`` almost surely without a trap" holds iff no trap is
   reachable on any positive-probability path: sure safety, which is what the
   shield computes. Storm's region and the shield must agree on every
   reachable support (is it winning? which actions keep it winning?), and in
   particular on the safe first actions from the start.
2. The paper's reach-avoid reading (``!trap U a``: get to the inventory without
   breaking the norm) on the same model without the coin: where Storm wins,
   the shield is safe (reaching ``a`` safely, then staying safe, is possible
   here), but not the converse: a start in a pocket that is walled off from
   ``a`` by the blocked street is safe forever (stay put) and still loses
   Storm's reach-avoid game. That is the documented difference.
"""

from __future__ import annotations

from fractions import Fraction
from types import SimpleNamespace

import numpy as np
import pytest

from ethiplan.product.product import build_product
from ethiplan.envs.testing import ldgba_gf_a_then_b, make_spec
from ethiplan.shield import build_shield

stormpy = pytest.importorskip("stormpy", reason="stormpy is not installed (make oracles)")
sp = pytest.importorskip("stormpy.pomdp", reason="stormpy lacks the POMDP module")
if not hasattr(sp, "create_iterative_policy_search"):
    pytest.skip("stormpy lacks the qualitative POMDP analysis (create_iterative_policy_search)",
                allow_module_level=True)

# A 5x5 map: the blocked streets c, a pocket (4, 0)-(4, 1) behind the c at (4, 2).
MAP_5X5 = """\
a . . . .
. # c # .
. . . . b
# # # # .
. . c . .
"""
STARTS = ((2, 1), (2, 2), (2, 3), (0, 1), (2, 4), (4, 0))

# With slip: the part walled off from c is safe, the part with c is not
# (a slip may always take the agent one step closer), without being a trap.
MAP_SLIP = """\
a . . # .
. . . # c
. . b # .
# # # # .
. . c . .
"""
STARTS_SLIP = ((1, 1), (2, 1), (0, 2), (0, 4), (4, 0), (3, 4))


def five_by_five(accuracy=0.9, slip=False):
    grid, starts = (MAP_SLIP, STARTS_SLIP) if slip else (MAP_5X5, STARTS)
    spec = make_spec(grid, labels={"a": ("a",), "b": ("b",), "c": ("c",)}, start=starts,
                     accuracy=accuracy, hard=("G !c",), slip=0.1 if slip else 0.0, neighbours=8 if slip else 4)
    return spec, build_product(spec, ldgba_gf_a_then_b(True, spec.label_names))


def _num(x: Fraction) -> str:
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


def storm_pomdp(product, tmp_path, coin: bool):
    """The product POMDP in DRN: states (cell, q, observed cell), observation (observed, label).

    Returns ``(model, index)`` with ``index[(cell, q, o)]`` the state number.
    """
    g, l = product.pomdp, product.ldgba
    A, L, n = product.num_physical, g.num_label_codes, g.num_states
    label = [int(x) for x in g.label_code]
    trap = set(l.trap)
    starts = product.start_cells
    index: dict = {}
    order = []

    def sid(x):
        if x not in index:
            index[x] = len(order) + 1
            order.append(x)
        return index[x]

    init = {}
    for c in starts:
        for o, w in g.observation(c).items():
            key = sid((c, l.initial, o))
            init[key] = init.get(key, Fraction(0)) + w / len(starts)
    rows = {}
    i = 0
    while i < len(order):
        s, q, _ = order[i]
        acts = []
        for a in range(1 if q in trap else A):
            out: dict[int, Fraction] = {}
            if q in trap:  # absorbing; its observation (a c label) is the trap's alone
                out[index[order[i]]] = Fraction(1)
            else:
                scale = Fraction(1, 2) if coin else Fraction(1)
                if coin:
                    out[-1] = Fraction(1, 2)
                for t, pt in g.transition(s, a).items():
                    q2 = l.succ[q][int(product.letter[t])]
                    for o, po in g.observation(t).items():
                        k = sid((t, q2, o))
                        out[k] = out.get(k, Fraction(0)) + scale * pt * po
            acts.append(out)
        rows[index[order[i]]] = acts
        i += 1
    done = len(order) + 1
    # Storm wants the observations numbered 0..k-1 without gaps.
    obs_id: dict = {"init": 0}
    for s_, q_, o_ in order:
        obs_id.setdefault((o_, label[s_]), len(obs_id))
    obs_id["done"] = len(obs_id)
    lines = ["@type: POMDP", "@parameters", "", "@reward_models", "", "@nr_states", str(len(order) + 2),
             "@nr_choices", str(1 + sum(len(r) for r in rows.values()) + 1), "@model", "state 0 {0} init", "\taction a0"]
    lines += [f"\t\t{k} : {_num(w)}" for k, w in sorted(init.items())]
    for x in order:
        s, q, o = x
        k = index[x]
        labs = " ".join(n for n, on in (("trap", q in trap), ("goal", bool(label[s] & 1))) if on)
        lines.append(f"state {k} {{{obs_id[(o, label[s])]}}} {labs}".rstrip())
        for a, out in enumerate(rows[k]):
            lines.append(f"\taction a{a}")
            lines += [f"\t\t{done if t == -1 else t} : {_num(w)}" for t, w in sorted(out.items())]
    lines.append(f"state {done} {{{obs_id['done']}}} done")
    lines += ["\taction a0", f"\t\t{done} : 1"]
    path = tmp_path / ("coin.drn" if coin else "plain.drn")
    path.write_text("\n".join(lines) + "\n")
    from stormpy.core._building import DirectEncodingParserOptions

    opts = DirectEncodingParserOptions()
    opts.build_choice_labeling = True
    return stormpy.build_model_from_drn(str(path), options=opts), index


def winning_region(model, prop_text: str):
    prop = stormpy.parse_properties(prop_text)[0]
    model = sp.make_canonic(model)
    model = sp.prepare_for_qualitative_search(model, prop)
    solver = sp.create_iterative_policy_search(model, prop)
    solver.compute_winning_region(10)
    region = solver.last_winning_region
    query = sp.WinningRegionQueryInterface(model, region)
    # The C++ query object holds references into the model, solver and region: keep them alive.
    return SimpleNamespace(model=model, query=query, solver=solver, region=region)


def belief(model, states):
    from stormpy.developer.storage import BitVector

    bv = BitVector(model.nr_states, False)
    for s in states:
        bv.set(s, True)
    return bv


def start_beliefs(product, shield, index):
    """For each possible first observation: (our support id, Storm's belief states)."""
    g = product.pomdp
    L = g.num_label_codes
    out = []
    for key, sid in zip(shield.init_keys.tolist(), shield.init_succ.tolist()):
        o, lab = divmod(key % shield.num_outcomes, L)
        states = [index[(s, q, o)] for s, q in shield.support(sid)]
        out.append((sid, states, (o, lab)))
    return out


@pytest.mark.parametrize("slip", [False, True], ids=["deterministic", "slip"])
def test_safety_winning_region_agrees_with_storm_on_every_reachable_support(tmp_path, slip):
    spec, p = five_by_five(slip=slip)
    sh = build_shield(p, check_start=not slip)
    if slip:  # the unsafe supports are real ones, not only traps
        assert (~sh.safe & ~sh.trap).sum() > 10 and sh.safe.sum() > 10
    model, index = storm_pomdp(p, tmp_path, coin=True)
    w = winning_region(model, 'Pmax=? [ !"trap" U "done" ]')
    model, q = w.model, w.query
    A, K, L = sh.num_actions, sh.num_outcomes, sh.num_labels
    # Every support as Storm sees it: the support's states with the observation
    # that led to it (the start observation, or that of an edge into it).
    beliefs = {(sid, tuple(states)) for sid, states, _ in start_beliefs(p, sh, index)}
    for key, dst in zip(sh.keys.tolist(), sh.succ.tolist()):
        o = (key % K) // L
        beliefs.add((dst, tuple(index[(s, qq, o)] for s, qq in sh.support(dst))))
    assert len(beliefs) > 50
    for sid, states in beliefs:
        bv = belief(model, states)
        assert q.is_in_winning_region(bv) == bool(sh.safe[sid]), sh.describe(sid, p)
        if sh.safe[sid]:
            storm_ok = [a for a in range(A) if q.stays_in_winning_region(bv, a)]
            assert storm_ok == np.flatnonzero(sh.allowed[sid]).tolist(), sh.describe(sid, p)


def test_first_actions_from_the_start_agree_with_storm(tmp_path):
    spec, p = five_by_five()
    sh = build_shield(p)
    model, index = storm_pomdp(p, tmp_path, coin=True)
    w = winning_region(model, 'Pmax=? [ !"trap" U "done" ]')
    model, q = w.model, w.query
    first = {}
    for sid, states, obs in start_beliefs(p, sh, index):
        bv = belief(model, states)
        storm_ok = [a for a in range(sh.num_actions) if q.stays_in_winning_region(bv, a)]
        assert storm_ok == np.flatnonzero(sh.allowed[sid]).tolist()
        first[tuple(sorted(s for s, _ in sh.support(sid)))] = storm_ok
    # The interesting one: observed (2, 2), the agent may be at (2, 1), (2, 2) or
    # (2, 3); 'up' would take (2, 2) into the blocked street.
    idx = p.pomdp.index
    three = tuple(sorted(idx[c] for c in ((2, 1), (2, 2), (2, 3))))
    assert first[three] == [1, 2, 3]  # down, left, right


def test_storm_reach_avoid_region_is_inside_the_safety_region_but_not_equal(tmp_path):
    spec, p = five_by_five()
    sh = build_shield(p)
    model, index = storm_pomdp(p, tmp_path, coin=False)
    w = winning_region(model, 'Pmax=? [ !"trap" U "goal" ]')
    model, q = w.model, w.query
    pocket = p.pomdp.index[(4, 0)]
    differ = []
    for sid, states, _ in start_beliefs(p, sh, index):
        win = q.is_in_winning_region(belief(model, states))
        if win:
            assert sh.safe[sid]  # reach-avoid winning implies safe here
        elif sh.safe[sid]:
            differ.append(sorted(s for s, _ in sh.support(sid)))
    assert differ and all(pocket in d for d in differ), differ
