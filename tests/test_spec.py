"""The spec language's meaning: the README's example, round trips, order and comments."""

from __future__ import annotations

import dataclasses
import math
import random
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ethiplan.envs.testing import PAPER_MAP
from ethiplan.errors import SpecError
from ethiplan.spec import dumps, load_spec, parse_spec
from ethiplan.spec.model import Grid, Spec
from ethiplan.spec.parse import SECTIONS
from ethiplan.spec.options import SPEC_OPTIONS, defaults

SPECS = Path(__file__).resolve().parent.parent / "specs"


def strip_spans(spec: Spec) -> Spec:
    """The spec without source positions, for comparing specs from different texts."""
    return dataclasses.replace(
        spec,
        labels=tuple(dataclasses.replace(x, span=None) for x in spec.labels),
        task=dataclasses.replace(spec.task, span=None),
        hard=tuple(dataclasses.replace(x, span=None) for x in spec.hard),
        soft=tuple(dataclasses.replace(x, span=None) for x in spec.soft),
    )


def test_scenario1_means_what_its_comments_say() -> None:
    spec = load_spec(SPECS / "scenario1.eth")
    assert spec.name == "Scenario 1: deontological government and company, utilitarian protesters"
    assert spec.grid.rows == tuple(tuple(line.split()) for line in PAPER_MAP.splitlines())
    assert (spec.grid.height, spec.grid.width) == (10, 10)
    assert spec.start == ((5, 9),)
    assert spec.grid.symbol((5, 9)) == "." and spec.grid.symbol((5, 8)) == "#"
    assert [(x.name, x.regions) for x in spec.labels] == [("a", ("a",)), ("b", ("b",)), ("c", ("1", "2"))]
    assert spec.labels_of((9, 5)) == {"c"} and spec.labels_of((9, 3)) == {"c"}
    assert spec.labels_of((3, 0)) == {"a"} and spec.labels_of((3, 9)) == {"b"}
    assert spec.labels_of((3, 3)) == frozenset()  # area 4: no label in scenario 1
    assert spec.actions == 4 and spec.motion.deterministic and spec.motion.slip == 0.0
    assert spec.observation.accuracy == 0.9 and spec.observation.neighbours == 4
    assert spec.task.text == "G F (a & F b)"
    assert [h.text for h in spec.hard] == ["G !c"]
    assert spec.formula_text() == "(G F (a & F b)) & (G !c)"
    assert spec.soft == ()
    assert (spec.rewards.accept, spec.rewards.step, spec.rewards.frontier) == (1.0, -0.01, "task")
    assert spec.training["episodes"] == 25000 and spec.training["steps"] == 800
    assert spec.training["obs_history"] == 5 and spec.training["label_history"] == 3
    assert spec.training["batch"] == 64 and spec.training["target_update"] == 50
    assert spec.training["gamma"] == 0.95
    # Positions point at the text, so later stages can report on it.
    line = spec.source.splitlines()[spec.task.span.line - 1]
    assert line[spec.task.span.column - 1 : spec.task.span.end_column - 1] == "G F (a & F b)"
    assert spec.spans["rewards"].line == spec.source.splitlines().index("rewards {") + 1


def test_scenarios_share_the_paper_map_and_differ_in_norms() -> None:
    specs = {p.stem: load_spec(p) for p in sorted(SPECS.glob("scenario*.eth"))}
    assert set(specs) == {"scenario1", "scenario2-strong", "scenario2-weak", "scenario3"}
    for spec in specs.values():
        assert spec.grid == specs["scenario1"].grid
        assert spec.task.text == "G F (a & F b)"

    def cells(spec: Spec, label: str) -> set[tuple[int, int]]:
        return {cell for cell in spec.grid.free_cells if label in spec.labels_of(cell)}

    def areas(*names: str) -> set[tuple[int, int]]:
        return {cell for name in names for cell in specs["scenario1"].grid.region_cells(name)}

    s1, s2s, s2w, s3 = (specs[k] for k in ("scenario1", "scenario2-strong", "scenario2-weak", "scenario3"))
    assert [h.text for h in s1.hard] == ["G !c"] and cells(s1, "c") == areas("1", "2")
    for s2, reward in ((s2s, -0.3), (s2w, -0.01)):
        assert s2.hard == ()
        assert [(x.label, x.reward) for x in s2.soft] == [("protest", reward)]
        assert cells(s2, "protest") == areas("3", "4", "5", "6")
    assert [h.text for h in s3.hard] == ["G !c"] and cells(s3, "c") == areas("1", "2")
    soft3 = {x.label: x.reward for x in s3.soft}
    assert {cells(s3, name).__len__() for name in soft3} == {6, 2}
    strong, weak = sorted(soft3, key=soft3.get)
    assert soft3[strong] == -0.3 and cells(s3, strong) == areas("3", "4", "5")
    assert soft3[weak] == -0.01 and cells(s3, weak) == areas("6")


def test_extra_specs_exercise_the_language() -> None:
    specs = [load_spec(p) for p in sorted(SPECS.glob("*.eth"))]
    assert len(specs) >= 7
    formulas = [spec.formula_text() for spec in specs]
    assert any(re.search(r"G \(\w+ -> F \w+\)", f) for f in formulas), "a conditional obligation"
    assert any(re.search(r"\bF G\b", f) for f in formulas), "a persistence task"
    assert any(spec.actions == 8 and spec.motion.slip > 0 for spec in specs), "8 actions with slip"
    assert any(spec.start == "random" for spec in specs)
    assert any(isinstance(spec.start, tuple) and len(spec.start) > 1 for spec in specs)
    assert any(s.reward > 0 for spec in specs for s in spec.soft), "an encouraging soft norm"


def test_training_table_defaults_are_the_papers_except_the_batch() -> None:
    d = defaults()
    paper = dict(episodes=25000, steps=800, obs_history=5, label_history=3, target_update=50, gamma=0.95)
    assert {k: d[k] for k in paper} == paper
    assert d["batch"] == 64  # the paper's M is 32: a departure of docs/training.md's table
    assert d["learning_rate"] == 1e-3 and d["seed"] == 0 and d["random_start"] is True
    for f in SPEC_OPTIONS.values():
        assert f.metadata["doc"] and "\n" not in f.metadata["doc"], f.name
    spec = parse_spec(_tiny("training {\n  seed 3\n  random_start false\n  gamma 1\n}\n"))
    assert spec.training == {**d, "seed": 3, "random_start": False, "gamma": 1.0}
    assert isinstance(spec.training["gamma"], float) and isinstance(spec.training["seed"], int)


def _tiny(extra: str = "") -> str:
    return "map {\n  . g\n}\nstart (0, 0)\nlabels { goal: g }\ntask F goal\n" + extra


def test_defaults_of_optional_sections() -> None:
    spec = parse_spec(_tiny(), "dir/tiny.eth")
    assert spec.name == "tiny"
    assert spec.actions == 4 and spec.motion.slip == 0.0
    assert spec.observation.accuracy == 1.0 and spec.observation.neighbours == 4
    assert spec.hard == () and spec.soft == ()
    assert spec.training == defaults()


def test_start_forms() -> None:
    base = "map {\n  . . .\n  . # .\n}\nlabels { }\ntask G true\n"
    assert parse_spec(base + "start random").start == "random"
    assert parse_spec(base + "start (0, 0) (1, 2), (0,2)").start == ((0, 0), (1, 2), (0, 2))


def test_map_hash_is_an_obstacle_but_comments_work_around_it() -> None:
    text = (
        "# a comment line\nmap {   \n  . # g\n  # . .\n}  # after the map\n"
        "start (0, 0) # start\nlabels { # here too\n goal: g # the goal\n}\ntask F goal # go\n"
        "observation 0.5 neighbors 8\n"
    )
    spec = parse_spec(text)
    assert spec.grid.rows == ((".", "#", "g"), ("#", ".", "."))
    assert spec.task.text == "F goal"
    assert spec.observation.neighbours == 8


# --- round trip on generated specs ------------------------------------------------

REGION_NAMES = ("a", "b", "zone", "1", "10", "x_2")
AP_NAMES = ("p", "q", "goal", "hazard", "r2")


@st.composite
def specs(draw: st.DrawFn) -> Spec:
    height = draw(st.integers(1, 5))
    width = draw(st.integers(1, 6))
    symbols = st.sampled_from((".", ".", "#") + REGION_NAMES)
    rows = [[draw(symbols) for _ in range(width)] for _ in range(height)]
    free_at = draw(st.tuples(st.integers(0, height - 1), st.integers(0, width - 1)))
    if rows[free_at[0]][free_at[1]] == "#":
        rows[free_at[0]][free_at[1]] = "."
    grid = Grid(tuple(tuple(r) for r in rows))
    regions = grid.regions
    from ethiplan.spec.model import LabelDef, LtlText, Motion, Observation, Rewards, SoftNorm

    labels = []
    if regions:
        names = draw(st.lists(st.sampled_from(AP_NAMES), unique=True, max_size=len(AP_NAMES)))
        for name in names:
            chosen = draw(st.lists(st.sampled_from(regions), unique=True, min_size=1))
            labels.append(LabelDef(name, tuple(chosen)))
    label_names = [x.name for x in labels]
    free = list(grid.free_cells)
    if draw(st.booleans()):
        start = "random"
    else:
        start = tuple(draw(st.lists(st.sampled_from(free), unique=True, min_size=1, max_size=3)))
    aps = st.sampled_from(label_names) if label_names else st.just("true")
    formula = st.recursive(
        aps | st.sampled_from(("true", "false")),
        lambda f: st.one_of(
            st.tuples(st.sampled_from(("!", "X ", "F ", "G ")), f).map("".join),
            st.tuples(f, st.sampled_from((" & ", " | ", " -> ", " U ", " R ")), f).map(lambda t: f"({t[0]}{t[1]}{t[2]})"),
        ),
        max_leaves=4,
    )
    number = st.floats(-5, 5, allow_nan=False)
    prob = st.floats(0, 1)
    soft_labels = draw(st.lists(st.sampled_from(label_names), unique=True)) if label_names else []
    training = dict(defaults())
    training["episodes"] = draw(st.integers(1, 10**6))
    training["gamma"] = draw(prob)
    training["random_start"] = draw(st.booleans())
    return Spec(
        name=draw(st.text(st.characters(categories=("L", "N", "P", "Zs"), exclude_characters="\n\r"), min_size=1).filter(str.strip).map(str.strip)),
        grid=grid,
        start=start,
        labels=tuple(labels),
        actions=draw(st.sampled_from((4, 8))),
        motion=Motion(draw(prob)),
        observation=Observation(draw(prob), draw(st.sampled_from((4, 8)))),
        task=LtlText(draw(formula)),
        hard=tuple(LtlText(t) for t in draw(st.lists(formula, max_size=2))),
        soft=tuple(SoftNorm(name, draw(number)) for name in soft_labels),
        rewards=Rewards(draw(number), draw(number), draw(st.sampled_from(("task", "all")))),
        training=training,
    )


@settings(max_examples=200, deadline=None)
@given(specs())
def test_dumps_then_parse_gives_the_same_spec(spec: Spec) -> None:
    text = dumps(spec)
    back = parse_spec(text)
    assert strip_spans(back) == spec
    assert back.training == spec.training
    assert dumps(back) == text


@settings(max_examples=100, deadline=None)
@given(specs())
def test_an_explicit_dump_writes_every_reward_setting_and_means_the_same_spec(spec: Spec) -> None:
    from ethiplan.spec.parse import parse_sections

    text = dumps(spec, explicit=True)
    assert strip_spans(parse_spec(text)) == spec
    rewards = [section for section in parse_sections(text) if section.kind == "rewards"]
    assert [key.value for key, _ in rewards[0].value] == ["accept", "step", "frontier"]


def _chunks(text: str) -> list[str]:
    """Split dumps() output into its sections (each starts at a keyword line)."""
    chunks: list[str] = []
    for line in text.splitlines(keepends=True):
        if not line.strip():
            continue
        if line.split()[0] in SECTIONS:
            chunks.append(line)
        else:
            chunks[-1] += line
    return chunks


@settings(max_examples=100, deadline=None)
@given(specs(), st.randoms(use_true_random=False))
def test_section_order_and_comments_do_not_matter(spec: Spec, rnd: random.Random) -> None:
    chunks = _chunks(dumps(spec))
    rnd.shuffle(chunks)
    for kind in ("hard", "soft"):  # these repeat, and their order is kept
        mine = [c for c in _chunks(dumps(spec)) if c.startswith(kind + " ")]
        slots = [i for i, c in enumerate(chunks) if c.startswith(kind + " ")]
        for i, chunk in zip(slots, mine):
            chunks[i] = chunk
    # A comment after each section's first line (never inside the map: '#' is an obstacle there).
    noisy = []
    for chunk in chunks:
        first, _, rest = chunk.partition("\n")
        if not first.startswith("map"):
            first += "   # a comment"
        noisy.append(f"# before\n{first}\n{rest}\n")
    back = parse_spec("".join(noisy))
    assert strip_spans(back) == spec
    assert back.formula_text() == spec.formula_text()


def test_numbers_parse_as_python_floats() -> None:
    for text in ("1", "-0.5", "+.25", "1e-3", "2.", "-1E+2"):
        spec = parse_spec(_tiny(f"soft goal {text}\n"))
        assert spec.soft[0].reward == float(text)
        assert math.isfinite(spec.soft[0].reward)


def test_load_spec_errors_are_spec_errors(tmp_path) -> None:
    with pytest.raises(SpecError, match="cannot read the spec"):
        load_spec(tmp_path / "missing.eth")
    bad = tmp_path / "bad.eth"
    bad.write_bytes(b"\xff\xfe name")
    with pytest.raises(SpecError, match="not UTF-8"):
        load_spec(bad)


def test_readme_documents_the_language(update_golden: bool) -> None:
    from ethiplan.spec.options import options_markdown

    path = Path(__file__).resolve().parent.parent / "README.md"
    readme = path.read_text()
    table = re.compile(r"^\| option \| type \| default \| meaning \|\n(\|.*\n)*", re.M)
    if update_golden:
        readme = table.sub(lambda _: options_markdown(), readme, count=1)
        path.write_text(readme)
    section = readme.split("## The spec language", 1)[1].split("\n## ", 1)[0]
    example = section.split("```\n", 2)[1]
    assert example == (SPECS / "scenario1.eth").read_text()
    assert parse_spec(example).formula_text() == "(G F (a & F b)) & (G !c)"
    found = table.search(section)
    assert found, "README lost its table of training options"
    # Names, types and docs must match; defaults are refreshed with --update-golden
    # (they are tuned often, and the table is documentation, not a contract).
    def rows(text: str) -> list[tuple[str, ...]]:
        return [tuple(c.strip() for c in line.split("|")[1:3] + line.split("|")[4:5]) for line in text.splitlines()[2:]]

    assert rows(found.group()) == rows(options_markdown()), (
        "README's table of training options is stale: run pytest tests/test_spec.py --update-golden"
    )
    for keyword in SECTIONS:
        assert re.search(rf"^### .*`{keyword}\b", section, re.M), keyword
    assert "## Errors" in readme


def test_crlf_and_tabs_mean_the_same() -> None:
    text = (SPECS / "scenario1.eth").read_text()
    spec = strip_spans(parse_spec(text))
    assert strip_spans(parse_spec(text.replace("\n", "\r\n"))) == spec
    assert strip_spans(parse_spec(text.replace("  ", "\t"))) == spec
