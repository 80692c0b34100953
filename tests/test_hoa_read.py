"""HOA import: round trip through our export, Owl- and Spot-style files against the lasso
evaluator, limit-determinism, located errors, and the spec/CLI doors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ethiplan.automata.algorithms import accepts_lasso
from ethiplan.automata.hoa import to_hoa
from ethiplan.automata.hoa_read import HoaFormatError, load_hoa, parse_hoa_text, to_ldgba
from ethiplan.automata.translate import translate
from ethiplan.cli import app
from ethiplan.errors import SpecError
from ethiplan.ltl import parse_ltl
from ethiplan.ltl.lasso import evaluate
from ethiplan.ltl.randltl import random_formula
from ethiplan.product.product import translate_spec
from ethiplan.spec import load_spec
from ethiplan.verify import analyse
from tests.conftest import SPECS

SPEC_FILES = sorted(SPECS.glob("*.eth"))


def _optimum(result: dict) -> tuple:
    opt = result.get("optimal") or {}
    return (result["feasible"], round(result["max_satisfaction_probability"], 9),
            round(opt.get("value", 0.0), 9), opt.get("cycle", {}).get("length") if opt else None)


@pytest.mark.parametrize("path", SPEC_FILES, ids=lambda p: p.stem)
def test_round_trip_keeps_the_optimum(path: Path) -> None:
    spec = load_spec(path)
    ldgba = translate_spec(spec)
    back = to_ldgba(parse_hoa_text(to_hoa(ldgba), "export.hoa"), spec.label_names)
    assert (back.num_sets, back.num_epsilon) == (ldgba.num_sets, ldgba.num_epsilon)
    assert _optimum(analyse(spec, back).to_dict()) == _optimum(analyse(spec, ldgba).to_dict())


@pytest.mark.parametrize("path", [SPECS / "scenario1.eth", SPECS / "persistence.eth", SPECS / "conditional.eth"],
                         ids=lambda p: p.stem)
def test_task_automaton_with_hard_norms_matches_the_translation(path: Path, tmp_path: Path) -> None:
    """task automaton (our export of the task alone) & hard norms == the LTL spec."""
    spec = load_spec(path)
    (tmp_path / "task.hoa").write_text(to_hoa(translate(spec.task.text)))
    text = re.sub(r"^task .*$", 'task automaton "task.hoa"', spec.source, flags=re.M)
    (tmp_path / "s.eth").write_text(text)
    imported = load_spec(tmp_path / "s.eth")
    assert imported.automaton == str(tmp_path / "task.hoa") and imported.hard == spec.hard
    got, want = analyse(imported).to_dict(), analyse(spec).to_dict()
    assert got["feasible"] == want["feasible"]
    assert got["max_satisfaction_probability"] == pytest.approx(want["max_satisfaction_probability"], abs=1e-9)
    if spec.hard and all(translate(h.text).num_sets <= 1 for h in spec.hard) and "F" not in spec.hard[0].text:
        # safety norms add no acceptance set, so the rewards and the optimum are the same
        assert got["optimal"]["value"] == pytest.approx(want["optimal"]["value"], abs=1e-9)


@st.composite
def formula_and_words(draw):
    aps = ["a", "b", "c"][: draw(st.integers(1, 3))]
    f = random_formula(np.random.default_rng(draw(st.integers(0, 2**32 - 1))), aps, draw(st.integers(1, 10)))
    letters = st.frozensets(st.sampled_from(aps))
    words = draw(st.lists(st.tuples(st.lists(letters, max_size=3), st.lists(letters, min_size=1, max_size=3)),
                          min_size=8, max_size=8))
    return f, words


@settings(max_examples=80, deadline=None)
@given(formula_and_words())
def test_import_of_the_export_accepts_the_same_words(fw) -> None:
    f, words = fw
    back = to_ldgba(parse_hoa_text(to_hoa(translate(f))))
    for u, v in words:
        assert accepts_lasso(back, u, v) == evaluate(f, u, v), (str(f), u, v)


# Hand-written files in the output styles of the tools (their layout, header items
# and label syntax), with the formula each one recognises.
STYLES = {
    "spot-tgba-generalized": ("G F a & G F b", """HOA: v1
name: "GFa & GFb"
States: 1
Start: 0
AP: 2 "a" "b"
acc-name: generalized-Buchi 2
Acceptance: 2 Inf(0)&Inf(1)
properties: trans-labels explicit-labels trans-acc complete
properties: deterministic stutter-invariant
--BODY--
State: 0
[!0&!1] 0
[0&!1] 0 {0}
[!0&1] 0 {1}
[0&1] 0 {0 1}
--END--
"""),
    "spot-state-based-buchi": ("F G a", """HOA: v1
name: "FGa"
States: 2
Start: 0
AP: 1 "a"
acc-name: Buchi
Acceptance: 1 Inf(0)
properties: trans-labels explicit-labels state-acc semi-deterministic
--BODY--
State: 0
[t] 0
[0] 1
State: 1 {0}
[0] 1
--END--
"""),
    "spot-aliases-incomplete": ("G (a -> F b) & G !c", """HOA: v1
name: "G(a -> Fb) & G!c"
States: 2
Start: 0
AP: 3 "a" "b" "c"
Alias: @a 0
Alias: @b 1
Alias: @safe !2
acc-name: Buchi
Acceptance: 1 Inf(0)
properties: trans-labels explicit-labels state-acc deterministic
--BODY--
State: 0 {0}
[(!@a | @b) & @safe] 0
[@a & !@b & @safe] 1
State: 1
[@b & @safe] 0
[!@b & @safe] 1
--END--
"""),
    # Owl's layout: no States: line, AP: after the properties, owlArgs:, empty {} marks.
    "owl-ltl2ldba": ("F goal", """HOA: v1
tool: "owl ltl2ldba" "21.0"
name: "Automaton for F(goal)"
owlArgs: "ltl2ldba" "-f" "F goal"
Start: 0
acc-name: Buchi
Acceptance: 1 Inf(0)
properties: trans-acc no-univ-branch
properties: deterministic unambiguous
properties: complete
AP: 1 "goal"
--BODY--
State: 0
[!0] 0
[0] 1
State: 1
[t] 1 {0}
--END--
"""),
    "owl-ldgba-jump-folded": ("F G a | G F b", """HOA: v1
tool: "owl ltl2ldgba" "21.0"
name: "Automaton for ((F G a) | (G F b))"
owlArgs: "ltl2ldgba" "-f" "F G a | G F b"
Start: 0
acc-name: Buchi
Acceptance: 1 Inf(0)
properties: trans-acc no-univ-branch
AP: 2 "a" "b"
--BODY--
State: 0 "initial"
[ t] 0 {}
[0] 1 {}
[1] 2 {0}
[!1] 2 {}
State: 1 "G a"
[0] 1 {0}
State: 2 "G F b"
[1] 2 {0}
[!1] 2 {}
--END--
"""),
    "implicit-labels-state-acc": ("G F (a & !b)", """HOA: v1
States: 2
Start: 0
AP: 2 "a" "b"
Acceptance: 1 Inf(0)
properties: implicit-labels state-acc deterministic complete
--BODY--
/* letters in order: {}, {a}, {b}, {a,b} */
State: 0
0 1 0 0
State: 1 {0}
0 1 0 0
--END--
"""),
    "state-labels-and-t-acceptance": ("G !b", """HOA: v1
States: 2
Start: 0
AP: 2 "a" "b"
Acceptance: 0 t
properties: state-labels explicit-labels
--BODY--
State: [!1] 0
1
State: [!1] 1
0
--END--
"""),
    "several-starts": ("F a | G b", """HOA: v1
States: 3
Start: 0
Start: 2
AP: 2 "a" "b"
Acceptance: 1 Inf(0)
--BODY--
State: 0
[!0] 0
[0] 1
State: 1
[t] 1 {0}
State: 2
[1] 2 {0}
--END--
"""),
}


@st.composite
def words_over(draw, aps):
    letters = st.frozensets(st.sampled_from(aps))
    return draw(st.lists(st.tuples(st.lists(letters, max_size=4), st.lists(letters, min_size=1, max_size=4)),
                         min_size=40, max_size=40))


@pytest.mark.parametrize("style", sorted(STYLES))
@settings(max_examples=5, deadline=None)
@given(data=st.data())
def test_tool_styles_accept_what_the_formula_says(style: str, data) -> None:
    formula, text = STYLES[style]
    formula = parse_ltl(formula)
    aut = to_ldgba(parse_hoa_text(text, f"{style}.hoa"))
    aut.check()
    for u, v in data.draw(words_over(list(aut.aps))):
        assert accepts_lasso(aut, u, v) == evaluate(formula, u, v), (style, u, v)


def test_folded_jumps_are_recognised() -> None:
    aut = to_ldgba(parse_hoa_text(STYLES["owl-ldgba-jump-folded"][1]))
    assert aut.num_epsilon == 2 and aut.num_states - len(aut.deterministic) == 1


def test_not_limit_deterministic_names_the_state() -> None:
    text = """HOA: v1
States: 2
Start: 0
AP: 1 "a"
Acceptance: 1 Inf(0)
--BODY--
State: 0 "guess"
[t] 0 {0}
[0] 1
State: 1
[0] 1 {0}
[0] 0
--END--
"""
    with pytest.raises(HoaFormatError) as info:
        to_ldgba(parse_hoa_text(text, "nd.hoa"))
    err = info.value
    assert (err.line, err.column) == (7, 1)
    assert "not limit-deterministic" in err.message and "state 0 (guess)" in err.message
    assert "on {a} it moves to 0, 1" in err.message
    assert str(err).startswith("nd.hoa:7:1: error:")


HEAD = 'HOA: v1\nStates: 2\nStart: 0\nAP: 1 "a"\nAcceptance: 1 Inf(0)\n--BODY--\n'

MALFORMED = [
    ("HOA: v2\n", 1, 6, "unsupported HOA version"),
    ("States: 1\n", 1, 1, "starts with 'HOA: v1'"),
    ('HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\nAcceptance: 1 Fin(0)\n--BODY--\nState: 0\n[t] 0\n--END--\n',
     5, 15, "unsupported acceptance Fin(0)"),
    ('HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\nAcceptance: 2 Inf(0)|Inf(1)\n--BODY--\n', 5, 21, "disjunction"),
    ('HOA: v1\nStates: 1\nStart: 0\nAP: 2 "a"\nAcceptance: 0 t\n--BODY--\n', 4, 5, "declares 2 propositions"),
    (HEAD + "State: 0\n[2] 1\n--END--\n", 8, 2, "AP index 2 out of range"),
    (HEAD + "State: 0\n[0] 5\n--END--\n", 8, 5, "state 5 out of range"),
    (HEAD + "State: 0\n[@x] 1\n--END--\n", 8, 2, "unknown alias @x"),
    (HEAD + "State: 0\n[0 & ] 1\n--END--\n", 8, 6, "expected a label"),
    (HEAD + "State: 0\n[0] 1&0\n--END--\n", 8, 6, "alternating"),
    (HEAD + "State: 0\n[0] 1 {3}\n--END--\n", 8, 1, "acceptance set 3 out of range"),
    (HEAD + "State: 0\n1\n--END--\n", 8, 1, "an edge without a label"),
    (HEAD + "State: 0\n[t] 1\n", 9, 1, "expected 'State:' or --END--"),
    (HEAD + "State: 0\n[t] 1 /* open\n--END--\n", 8, 7, "unterminated comment"),
    (HEAD + "State: 0\n[t] 1\nState: 0\n--END--\n", 9, 8, "state 0 is defined twice"),
    (HEAD + "State: 0\n[t] 1\n--ABORT--\n", 9, 1, "aborted"),
    (HEAD + "State: 0\n[t] 1\n--END--\nHOA: v1\n", 10, 1, "a second automaton"),
    ('HOA: v1\nStates: 1\nStart: 0\nAP: 0\n--BODY--\n', 5, 1, "no Acceptance: line"),
    ('HOA: v1\nStates: 1\nStart: 0\nAP: 0\nAcceptance: 0 t\nFoo: 1\n--BODY--\n', 6, 1, "unsupported header item Foo:"),
    ('HOA: v1\nStates: 1\nStart: 0 & 1\n', 3, 10, "alternating"),
    ('HOA: v1\nStates: 1\nStart: 0\nAP: 0\nAcceptance: 0 t\nproperties: implicit-labels\n--BODY--\nState: 0\n0 0\n--END--\n',
     8, 1, "needs 1"),
    ("HOA: v1\n$\n", 2, 1, "unexpected character"),
]


@pytest.mark.parametrize("text,line,col,fragment", MALFORMED, ids=[m[3] for m in MALFORMED])
def test_malformed_files_give_located_errors(text: str, line: int, col: int, fragment: str) -> None:
    with pytest.raises(HoaFormatError) as info:
        to_ldgba(parse_hoa_text(text, "bad.hoa"))
    err = info.value
    assert fragment in err.message
    assert (err.line, err.column) == (line, col), str(err)
    assert str(err).startswith(f"bad.hoa:{line}:{col}: error: ")


def test_unknown_ap_is_located_at_its_name() -> None:
    text = 'HOA: v1\nStates: 1\nStart: 0\nAP: 2 "a" "goal2"\nAcceptance: 1 Inf(0)\n--BODY--\nState: 0\n[t] 0 {0}\n--END--\n'
    with pytest.raises(HoaFormatError) as info:
        to_ldgba(parse_hoa_text(text, "t.hoa"), ["a", "goal"])
    err = info.value
    assert (err.line, err.column) == (4, 11) and "unknown proposition 'goal2'" in err.message
    assert "did you mean 'goal'?" in err.hint and "^^^^^^^" in str(err)


def _spec_with(tmp_path: Path, task_line: str, hoa: str | None, hard: str = "hard G !c") -> Path:
    text = (SPECS / "scenario1.eth").read_text()
    text = re.sub(r"^task .*$", task_line, text, flags=re.M)
    text = re.sub(r"^hard .*$", hard, text, flags=re.M)
    if hoa is not None:
        (tmp_path / "tasks").mkdir(exist_ok=True)
        (tmp_path / "tasks" / "t.hoa").write_text(hoa)
    (tmp_path / "s.eth").write_text(text)
    return tmp_path / "s.eth"


def test_spec_automaton_missing_file_is_located(tmp_path: Path) -> None:
    path = _spec_with(tmp_path, 'task automaton "tasks/none.hoa"', None)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    err = info.value
    assert "automaton file not found" in err.message and err.line == 29 and err.column == 16
    path = _spec_with(tmp_path, "task automaton tasks/t.hoa", None)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert "LTL" in info.value.message or "unknown proposition" in info.value.message


def test_hard_norm_with_a_jump_is_refused(tmp_path: Path) -> None:
    hoa = to_hoa(translate("G F (a & F b)"))
    path = _spec_with(tmp_path, 'task automaton "tasks/t.hoa"', hoa, hard="hard F G !c")
    spec = load_spec(path)
    with pytest.raises(SpecError) as info:
        translate_spec(spec)
    err = info.value
    assert "needs an epsilon-jump" in err.message and err.line == 30 and "HOA file" in err.hint


def test_check_cli_automaton_option_and_errors(tmp_path: Path) -> None:
    runner = CliRunner()
    (tmp_path / "gfab.hoa").write_text(to_hoa(translate("G F (a & F b)")))
    res = runner.invoke(app, ["check", str(SPECS / "scenario1.eth"), "--automaton", str(tmp_path / "gfab.hoa"), "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)[0]
    want = analyse(load_spec(SPECS / "scenario1.eth")).to_dict()
    assert got["task"].startswith("automaton ") and got["optimal"]["value"] == pytest.approx(want["optimal"]["value"])
    bad = tmp_path / "bad.hoa"
    bad.write_text('HOA: v1\nStates: 1\nStart: 0\nAP: 1 "zz"\nAcceptance: 1 Inf(0)\n--BODY--\nState: 0\n[t] 0 {0}\n--END--\n')
    res = runner.invoke(app, ["check", str(SPECS / "scenario1.eth"), "--automaton", str(bad), "--json"])
    assert res.exit_code == 1
    entry = json.loads(res.stdout)[0]
    assert entry["valid"] is False and (entry["error"]["line"], entry["error"]["column"]) == (4, 7)
    assert f"{bad}:4:7: error: unknown proposition 'zz'" in res.stderr


def test_load_hoa_unreadable(tmp_path: Path) -> None:
    with pytest.raises(HoaFormatError, match="cannot read the automaton"):
        load_hoa(tmp_path / "nope.hoa")


def test_run_folder_gets_a_copy_of_the_automaton(tmp_path: Path) -> None:
    from ethiplan.automata.imported import copy_automaton
    from ethiplan.spec import parse_spec

    hoa = to_hoa(translate("G F (a & F b)"))
    spec = load_spec(_spec_with(tmp_path, 'task automaton "tasks/t.hoa"', hoa))
    run = tmp_path / "run"
    run.mkdir()
    (run / "spec.eth").write_text(spec.source)
    assert copy_automaton(spec, run) == run / "tasks" / "t.hoa"
    again = parse_spec(spec.source, str(run / "spec.eth"))
    assert again.automaton == str(run / "tasks" / "t.hoa") and (run / "tasks" / "t.hoa").read_text() == hoa
    assert copy_automaton(load_spec(SPECS / "scenario1.eth"), run) is None


def test_train_automaton_option_records_the_task_in_the_run_folder(tmp_path: Path) -> None:
    """`train SPEC --automaton FILE`: the run's spec.eth names the automaton, the folder holds its copy."""
    from agent_fixtures import CORRIDOR
    from ethiplan.automata.imported import spec_with_automaton_file
    from ethiplan.spec import parse_spec

    spec_path = tmp_path / "corridor.eth"
    spec_path.write_text(CORRIDOR)
    elsewhere = tmp_path / "automata"
    elsewhere.mkdir()
    hoa = elsewhere / "gfab.hoa"
    hoa.write_text(to_hoa(translate("G F (a & F b)")))
    swapped = spec_with_automaton_file(load_spec(spec_path), hoa)
    assert swapped.automaton == str(hoa.resolve()) and 'task automaton "gfab.hoa"' in swapped.source
    assert swapped.grid == load_spec(spec_path).grid
    run = tmp_path / "run"
    res = CliRunner().invoke(app, ["train", str(spec_path), "--automaton", str(hoa), "--out", str(run),
                                   "--max-env-steps", "200", "--envs", "4", "--plain"])
    assert res.exit_code == 0, res.output
    stored = (run / "spec.eth").read_text()
    assert 'task automaton "gfab.hoa"' in stored and (run / "gfab.hoa").read_text() == hoa.read_text()
    assert parse_spec(stored, str(run / "spec.eth")).automaton == str(run / "gfab.hoa")
    res = CliRunner().invoke(app, ["train", str(spec_path), "--automaton", str(tmp_path / "nope.hoa"),
                                   "--out", str(tmp_path / "run2")])
    assert res.exit_code == 2 and "no such file" in res.stderr
