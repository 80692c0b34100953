"""Bad specs: every error kind with its message, line and column; fuzzing for tracebacks."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ethiplan.errors import SpecError
from ethiplan.spec import parse_spec

ROOT = Path(__file__).resolve().parent.parent

BASE = """\
name "tiny"
map {
  . . g
  . # h
}
start (0, 0)
labels {
  goal: g
  hazard: h
}
actions 4
motion deterministic
observation 0.9
task G F goal
hard G !hazard
soft hazard -0.5
rewards {
  accept 1.0
  step -0.01
}
training {
  episodes 10
}
"""

# (case id, old text, new text, message fragment, line, column, hint fragment or None)
# Lines and columns are counted by hand from BASE above (1-based).
CASES = [
    ("syntax-character", "actions 4", "actions = 4", "unexpected character '='", 11, 9, "expected an integer"),
    ("syntax-keyword-typo", "actions 4", "actoins 4", "unexpected name 'actoins'", 11, 1, "did you mean 'actions'?"),
    ("syntax-missing-brace", "  step -0.01\n}\n", "  step -0.01\n", "unexpected '{'", 20, 10, "is a '}' missing"),
    ("syntax-label-colon", "goal: g", "goal g", "expected a label name followed by ':'", 8, 3, "name: region"),
    ("syntax-start", "start (0, 0)", "start 0, 0", "expected a start cell", 6, 7, "start random"),
    ("syntax-name-unquoted", 'name "tiny"', "name tiny", "the name must be a quoted string", 1, 6, None),
    ("syntax-unterminated-string", 'name "tiny"', 'name "tiny', "unterminated string", 1, 6, None),
    ("syntax-missing-formula", "task G F goal", "task", "missing LTL formula", 15, 1, "same line"),
    ("syntax-wrapped-formula", "task G F goal", "task G F (goal &\n  goal)", "unexpected name 'goal'", 15, 3, "must fit on its keyword's line"),
    ("syntax-negative-space", "soft hazard -0.5", "soft hazard - 0.5", "unexpected character '-'", 16, 13, "without a space"),
    ("map-ragged", "  . # h", "  . # h .", "ragged map", 4, 3, "row lengths: 3, 4"),
    ("map-bad-symbol", "  . # h", "  . # h!", "invalid cell symbol 'h!'", 4, 7, None),
    ("map-comment-inside", "  . # h", "  . # h  #wall", "invalid cell symbol '#wall'", 4, 10, "comments cannot go there"),
    ("map-empty", "map {\n  . . g\n  . # h\n}", "map {\n}", "empty map", 2, 1, None),
    ("map-not-closed", "  . # h\n}\n", "  . # h\n", "not closed before this '{'", 6, 8, None),
    ("map-no-free-cell", "  . . g\n  . # h", "  # # #\n  # # #", "the map has no free cell", 2, 1, None),
    ("label-unknown-symbol", "goal: g", "goal: q", "unknown cell symbol 'q' in label 'goal'", 8, 9, "regions of the map: g, h"),
    ("label-no-region", "goal: g", "goal:", "label 'goal' names no region", 8, 3, "regions of the map: g, h"),
    ("label-keyword", "goal: g", "F: g", "label name 'F' is an LTL keyword", 8, 3, None),
    ("label-duplicate", "hazard: h", "goal: h", "duplicate label 'goal'", 9, 3, "line 8"),
    ("label-bad-name", "goal: g", "9lives: g", "invalid label name '9lives'", 8, 3, None),
    ("ltl-unknown-ap", "task G F goal", "task G F goal2", "unknown proposition 'goal2'", 14, 10, "declared labels: goal, hazard"),
    ("ltl-unknown-ap-hard", "hard G !hazard", "hard G !hazrd", "unknown proposition 'hazrd'", 15, 9, "did you mean 'hazard'?"),
    ("ltl-syntax-eof", "task G F goal", "task G F (goal", "LTL syntax error", 14, 15, "')'"),
    ("ltl-syntax-operand", "task G F goal", "task G F & goal", "LTL syntax error", 14, 10, None),
    ("start-obstacle", "start (0, 0)", "start (1, 1)", "start (1, 1) is on an obstacle", 6, 7, None),
    ("start-off-map", "start (0, 0)", "start (0, 3)", "start (0, 3) is off the map", 6, 7, "columns 0..2"),
    ("start-negative", "start (0, 0)", "start (-1, 0)", "start (-1, 0) is off the map", 6, 7, "rows 0..1"),
    ("start-twice", "start (0, 0)", "start (0, 0) (0, 0)", "start (0, 0) is listed twice", 6, 14, None),
    ("probability-observation", "observation 0.9", "observation 1.5", "observation probability must be in [0, 1]", 13, 13, None),
    ("probability-slip", "motion deterministic", "motion slip -0.1", "slip probability must be in [0, 1]", 12, 13, None),
    ("neighbours", "observation 0.9", "observation 0.9 neighbours 6", "neighbours must be 4 or 8", 13, 28, None),
    ("actions", "actions 4", "actions 6", "actions must be 4 or 8, got 6", 11, 9, "diagonals"),
    ("duplicate-section", "}\n", "}\nactions 8\n", "duplicate 'actions' section", 24, 1, "first given at line 11"),
    ("missing-task", "task G F goal\n", "", "missing 'task' section", 22, 2, "task G F goal"),
    ("soft-unknown-label", "soft hazard -0.5", "soft hazrd -0.5", "unknown label 'hazrd' in soft norm", 16, 6, "did you mean 'hazard'?"),
    ("soft-twice", "soft hazard -0.5", "soft hazard -0.5\nsoft hazard 1", "second soft norm on label 'hazard'", 17, 6, "line 16"),
    ("reward-unknown", "accept 1.0", "acept 1.0", "unknown reward 'acept'", 18, 3, "did you mean 'accept'?"),
    ("reward-infinite", "step -0.01", "step -1e999", "reward 'step' must be a finite number", 19, 8, None),
    ("reward-not-number", "step -0.01", "step cheap", "reward 'step' must be a number", 19, 8, None),
    ("reward-frontier", "step -0.01", "step -0.01 frontier some", "frontier must be task or all", 19, 23,
     "task: the task's acceptance sets earn R_acc"),
    ("training-unknown", "episodes 10", "episdes 10", "unknown training option 'episdes'", 22, 3, "did you mean 'episodes'?"),
    ("training-int", "episodes 10", "episodes 2.5", "'episodes' must be an integer", 22, 12, None),
    ("training-bool", "episodes 10", "random_start yes", "'random_start' must be true or false", 22, 16, None),
    ("training-range", "episodes 10", "gamma 1.5", "'gamma' must be in [0, 1]", 22, 9, "discount"),
    ("training-twice", "episodes 10", "episodes 10\n  episodes 20", "'episodes' given twice", 23, 3, "line 22"),
    ("training-cross", "episodes 10", "epsilon_end 0.9\n  epsilon_start 0.5", "epsilon_end must not exceed epsilon_start", 22, 3, None),
    ("name-empty", 'name "tiny"', 'name "  "', "name is empty", 1, 6, None),
]


def test_base_spec_is_valid() -> None:
    spec = parse_spec(BASE, "tiny.eth")
    assert spec.name == "tiny" and spec.formula_text() == "(G F goal) & (G !hazard)"


def _bad(old: str, new: str) -> str:
    assert BASE.count(old) >= 1, old
    return BASE.replace(old, new, 1) if old != "}\n" else BASE + new[2:]


@pytest.mark.parametrize(("case", "old", "new", "message", "line", "column", "hint"), CASES, ids=[c[0] for c in CASES])
def test_error_kind(case: str, old: str, new: str, message: str, line: int, column: int, hint: str | None) -> None:
    text = _bad(old, new)
    with pytest.raises(SpecError) as info:
        parse_spec(text, "bad.eth")
    err = info.value
    assert message in err.message, str(err)
    assert (err.line, err.column) == (line, column), str(err)
    if hint is not None:
        assert err.hint and hint in err.hint, str(err)
    rendered = str(err)
    assert rendered.startswith(f"bad.eth:{line}:{column}: error: ")
    # The source line is quoted and the caret stands under the reported column.
    lines = rendered.split("\n")
    source_lines = text.splitlines()
    if line <= len(source_lines):
        assert lines[1] == "    " + source_lines[line - 1].expandtabs(1)
        assert lines[2].startswith("    " + " " * (column - 1) + "^")


def test_every_issue_error_kind_is_in_the_table() -> None:
    kinds = {c[0].split("-")[0] for c in CASES}
    ids = {c[0] for c in CASES}
    assert {"syntax", "map", "label", "ltl", "start", "probability", "duplicate", "actions"} <= kinds
    assert {"map-ragged", "label-unknown-symbol", "label-no-region", "ltl-unknown-ap", "ltl-syntax-eof"} <= ids
    assert {"start-obstacle", "start-off-map", "map-empty", "duplicate-section"} <= ids


def test_huge_formula_is_a_clean_error() -> None:
    text = BASE.replace("task G F goal", "task " + " & ".join(["goal"] * 3000))
    with pytest.raises(SpecError) as info:
        parse_spec(text)
    assert (info.value.line, info.value.column) == (14, 6)


def test_swapped_start_gets_a_hint() -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(BASE.replace("start (0, 0)", "start (1, 0)").replace("  . # h", "  # . h"))
    assert "did you mean (0, 1)?" in info.value.hint


def test_empty_file_and_error_output_golden(check_golden) -> None:
    """The full rendered errors, for review: tests/golden/errors-table.txt."""
    chunks = []
    for case, old, new, *_ in CASES:
        try:
            parse_spec(_bad(old, new), "bad.eth")
        except SpecError as err:
            chunks.append(f"## {case}\n{err}\n")
    for case, text in (("empty-file", ""), ("only-comment", "# nothing here\n")):
        with pytest.raises(SpecError) as info:
            parse_spec(text, "bad.eth")
        assert info.value.message == "missing 'map' section"
        chunks.append(f"## {case}\n{info.value}\n")
    actual = "\n".join(chunks)
    check_golden("errors-table.txt", actual)


# --- fuzzing: mutated specs give a clean SpecError or a valid spec, nothing else ------

EXAMPLES = [p.read_text() for p in sorted((ROOT / "specs").glob("*.eth"))] + [BASE]
ALPHABET = list("{}()#:,.-+\n \t\"'0123456789aceFGXU!&|<>[]=;e") + ["->", "<->", "true", "map", "labels", "soft", "task "]

_ERROR_HEAD = re.compile(r"^fuzz\.eth:(\d+):(\d+): error: \S")


@st.composite
def mutated(draw: st.DrawFn) -> str:
    text = draw(st.sampled_from(EXAMPLES))
    for _ in range(draw(st.integers(1, 4))):
        how = draw(st.sampled_from(("delete-chars", "insert", "swap-tokens", "delete-token", "dup-line", "delete-line")))
        if how in ("delete-chars", "insert") or not text.split():
            i = draw(st.integers(0, len(text)))
            if how == "delete-chars":
                text = text[:i] + text[i + draw(st.integers(1, 5)) :]
            else:
                text = text[:i] + draw(st.sampled_from(ALPHABET)) + text[i:]
        elif how in ("swap-tokens", "delete-token"):
            tokens = list(re.finditer(r"\S+", text))
            a = draw(st.integers(0, len(tokens) - 1))
            if how == "delete-token":
                text = text[: tokens[a].start()] + text[tokens[a].end() :]
            else:
                b = draw(st.integers(0, len(tokens) - 1))
                a, b = sorted((a, b))
                ta, tb = tokens[a], tokens[b]
                if a != b:
                    text = text[: ta.start()] + tb.group() + text[ta.end() : tb.start()] + ta.group() + text[tb.end() :]
        else:
            lines = text.split("\n")
            k = draw(st.integers(0, len(lines) - 1))
            if how == "dup-line":
                lines.insert(k, lines[k])
            else:
                del lines[k]
            text = "\n".join(lines)
    return text


def _check_clean(text: str) -> None:
    try:
        spec = parse_spec(text, "fuzz.eth")
    except SpecError as err:
        rendered = str(err)
        m = _ERROR_HEAD.match(rendered)
        assert m, rendered
        line, column = int(m.group(1)), int(m.group(2))
        assert 1 <= line <= max(1, len(text.splitlines()) + 1), rendered
        assert column >= 1, rendered
        assert "Token(" not in rendered and "Tree(" not in rendered and "Traceback" not in rendered
        return
    assert spec.grid.free_cells  # a valid result is a real spec


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_mutated_specs_fail_cleanly(text: str) -> None:
    _check_clean(text)


@pytest.mark.slow
@settings(max_examples=20000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_many_mutated_specs_fail_cleanly(text: str) -> None:
    _check_clean(text)


@settings(max_examples=500, deadline=None)
@given(st.lists(st.sampled_from(ALPHABET), max_size=40).map("".join))
def test_random_text_fails_cleanly(text: str) -> None:
    _check_clean(text)


# --- locations as properties: the error points exactly at the planted mistake ------

SCENARIO1 = (ROOT / "specs" / "scenario1.eth").read_text()


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_unknown_proposition_is_located_exactly(data: st.DataObject) -> None:
    lines = SCENARIO1.split("\n")
    formula_lines = [i for i, line in enumerate(lines) if line.startswith(("task ", "hard "))]
    i = data.draw(st.sampled_from(formula_lines))
    line = lines[i]
    aps = [m for m in re.finditer(r"\b[abc]\b", line.split("#")[0][5:])]
    m = data.draw(st.sampled_from(aps))
    name = data.draw(st.from_regex(r"[d-z][a-z0-9_]{0,6}", fullmatch=True).filter(lambda n: n not in ("xor", "true", "false")))
    column = 5 + m.start() + 1
    lines[i] = line[: column - 1] + name + line[column:]
    with pytest.raises(SpecError) as info:
        parse_spec("\n".join(lines))
    err = info.value
    assert err.message == f"unknown proposition '{name}'"
    assert (err.line, err.column, err.location.length) == (i + 1, column, len(name))
    assert err.hint.endswith("declared labels: a, b, c")


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_ragged_row_is_located_exactly(data: st.DataObject) -> None:
    lines = SCENARIO1.split("\n")
    first = lines.index("map {") + 1
    rows = list(range(first + 1, first + 10))  # rows 1..9 (row 0 fixes the width)
    i = data.draw(st.sampled_from(rows))
    cells = lines[i].split()
    k = data.draw(st.integers(0, len(cells)))
    if data.draw(st.booleans()) or not cells:
        cells.insert(k, data.draw(st.sampled_from([".", "#", "a", "zz"])))
    else:
        del cells[min(k, len(cells) - 1)]
    lines[i] = "  " + " ".join(cells)
    with pytest.raises(SpecError) as info:
        parse_spec("\n".join(lines))
    err = info.value
    assert err.message.startswith(f"ragged map: this row has {len(cells)} cell")
    assert (err.line, err.column) == (i + 1, 3)
    expected = ", ".join(str(len(lines[j].split())) for j in range(first, first + 10))
    assert err.hint.endswith(f"row lengths: {expected}")


def test_spec_error_helper_points_into_the_source() -> None:
    spec = parse_spec(BASE, "tiny.eth")
    err = spec.error("hard norm cannot be met", spec.hard[0].span, "drop it")
    assert str(err) == (
        "tiny.eth:15:6: error: hard norm cannot be met\n    hard G !hazard\n         ^^^^^^^^^\nhint: drop it"
    )
    assert str(spec.error("no location")) == "tiny.eth: error: no location"
