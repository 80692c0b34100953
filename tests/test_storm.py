"""Cross-check with Storm: the exported product MDP's Pmax and discounted value.

Storm gets reachability only (``Pmax=? [F "accept"]`` on the states of the
accepting end components, and ``R{"r"}max=? [ Cdiscount=gamma ]``), never an
LTL formula: stormpy 2.0.0's LTL path returned wrong values in our trials.
"""

from __future__ import annotations

import glob

import numpy as np
import pytest

from ethiplan.envs.testing import (
    ldgba_fg,
    ldgba_gf_a_gf_b,
    ldgba_gf_a_then_b,
    ldgba_until,
    make_spec,
    paper_scenario,
)
from ethiplan.verify import analyse
from ethiplan.verify.storm import dumps_drn

stormpy = pytest.importorskip("stormpy", reason="stormpy is not installed (make oracles)")

TOL = 1e-6


def _environment(method: str):
    import stormpy.developer as dev

    env = stormpy.Environment()
    minmax = env.solver().min_max()
    # The default (topological value iteration, relative precision 1e-6) would
    # only just meet TOL. Reachability: sound interval iteration (policy
    # iteration may not terminate on end components); discounted rewards:
    # policy iteration, exact up to round-off.
    minmax.method = getattr(dev.MinMaxMethod, method)
    minmax.precision = stormpy.Rational("1/10000000000")
    return env


def _storm_values(tmp_path, text, prop, method):
    path = tmp_path / "model.drn"
    path.write_text(text)
    model = stormpy.build_model_from_drn(str(path))
    formula = stormpy.parse_properties(prop)[0]
    result = stormpy.model_checking(model, formula, only_initial_states=False,
                                    environment=_environment(method))
    return np.array(result.get_value_vector(), dtype=float)


def _cross_check(tmp_path, analysis):
    sat = analysis.sat
    mdp = sat.mdp
    start = mdp.initial_state(analysis.value_mdp.product.start_cells[0]
                              if analysis.value_mdp.product.start_cells else 0)
    text = dumps_drn(mdp, start, labels={"accept": sat.accepting}, rewards=False)
    pmax = _storm_values(tmp_path, text, 'Pmax=? [F "accept"]', "INTERVAL_ITERATION")
    assert np.max(np.abs(pmax - sat.probability)) < TOL
    if analysis.optimal is None:
        return
    vm = analysis.value_mdp
    start = vm.initial_state(vm.product.start_cells[0] if vm.product.start_cells else 0)
    gamma = analysis.optimal.gamma
    values = _storm_values(tmp_path, dumps_drn(vm, start),
                           f'R{{"r"}}max=? [ Cdiscount={gamma!r} ]', "POLICY_ITERATION")
    assert np.max(np.abs(values - analysis.solution.value)) < TOL
    assert abs(values[start] - analysis.optimal.value) < TOL or len(vm.product.start_cells) != 1


@pytest.mark.parametrize("name", ["scenario1", "scenario2-strong"])
def test_storm_agrees_on_paper_scenarios_hand_built(tmp_path, name):
    ldgba = ldgba_gf_a_then_b(avoid_c=not name.startswith("scenario2"))
    _cross_check(tmp_path, analyse(paper_scenario(name), ldgba))


SMALL = ". . c\n. # .\nb . a"
LABELS = {"a": ("a",), "b": ("b",), "c": ("c",)}


@pytest.mark.parametrize("case", ["until-slip", "fg-epsilon", "two-sets-slip", "gf-slip-soft"])
def test_storm_agrees_with_slip_and_epsilon(tmp_path, case):
    if case == "until-slip":
        spec, ldgba = make_spec(SMALL, labels=LABELS, start=((0, 0),), slip=0.3,
                                task="!c U b"), ldgba_until()
    elif case == "fg-epsilon":
        # (with slip F G a has probability 0: the agent slips out of a infinitely often)
        spec, ldgba = make_spec(SMALL, labels=LABELS, start=((0, 0),), task="F G a",
                                soft=(("b", 0.5),)), ldgba_fg()
    elif case == "two-sets-slip":
        spec, ldgba = make_spec(SMALL, labels={"a": ("a",), "b": ("b",)}, start=((0, 0),),
                                slip=0.25, task="G F a & G F b",
                                training={"gamma": 0.9}), ldgba_gf_a_gf_b()
    else:
        spec, ldgba = make_spec(slip=0.1, soft=(("c", -0.2),)), ldgba_gf_a_then_b(avoid_c=False)
    analysis = analyse(spec, ldgba)
    assert analysis.feasible
    _cross_check(tmp_path, analysis)


def _real_specs():
    return sorted(glob.glob(str(pytest.importorskip("pathlib").Path(__file__).parent.parent
                                / "specs" / "*.eth")))


def test_storm_agrees_on_the_spec_files(tmp_path):
    load = pytest.importorskip("ethiplan.spec").load_spec
    from ethiplan.automata.translate import translate

    paths = _real_specs()
    if not paths:
        pytest.skip("no spec files yet")
    for path in paths:
        spec = load(path)
        _cross_check(tmp_path, analyse(spec, translate(spec.formula_text())))


def test_drn_has_exact_fractions():
    spec = make_spec(SMALL, labels=LABELS, start=((0, 0),), slip=0.3, task="!c U b")
    analysis = analyse(spec, ldgba_until())
    text = dumps_drn(analysis.sat.mdp, 0, labels={"accept": analysis.sat.accepting}, rewards=False)
    assert "@type: MDP" in text and " : 7/10" in text and " : 3/20" in text
