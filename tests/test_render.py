"""``ethiplan render`` and ``ethiplan.viz.text``: golden plain maps, colours, overlays."""

from __future__ import annotations

import io
import re
from pathlib import Path

import pytest
from rich.console import Console
from typer.testing import CliRunner

from ethiplan.cli import app
from ethiplan.viz.text import START, draw_map, path_overlay
from ethiplan.spec import load_spec, parse_spec

ROOT = Path(__file__).resolve().parent.parent
SPEC_FILES = sorted((ROOT / "specs").glob("*.eth"))
ANSI = re.compile(r"\x1b\[")


@pytest.mark.parametrize("path", SPEC_FILES, ids=[p.stem for p in SPEC_FILES])
def test_render_plain_golden(path: Path, check_golden, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, ["render", str(path.relative_to(ROOT))])
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    assert not ANSI.search(result.stdout)
    check_golden(f"render-{path.stem}.txt", result.stdout)


@pytest.mark.parametrize("path", SPEC_FILES, ids=[p.stem for p in SPEC_FILES])
def test_plain_map_rows_are_the_grid(path: Path) -> None:
    """Independent of the golden files: the drawn rows are the spec's rows, start as '@'."""
    spec = load_spec(path)
    lines = draw_map(spec).plain().splitlines()
    starts = set() if spec.start == "random" else set(spec.start)
    for r, row in enumerate(spec.grid.rows):
        expected = " ".join(START if (r, c) in starts else sym for c, sym in enumerate(row))
        drawn = [line for line in lines if re.match(rf"^ *{r}  ", line)]
        assert drawn and drawn[0].split("  ", 1)[1].strip() == expected
    for label in spec.labels:
        assert any(line.strip().startswith(f"{label.name}: ") for line in lines)


def test_render_colour_on_a_terminal(monkeypatch) -> None:
    import ethiplan.commands.render as command

    buffer = io.StringIO()
    monkeypatch.setattr(command, "stdout", Console(file=buffer, force_terminal=True, color_system="standard", width=100))
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, ["render", "specs/scenario3.eth"])
    assert result.exit_code == 0, result.output
    assert ANSI.search(buffer.getvalue())
    plain = ANSI.sub("", re.sub(r"\x1b\[[0-9;]*m", "", buffer.getvalue()))
    assert [line.rstrip() for line in plain.splitlines()] == draw_map(load_spec(ROOT / "specs/scenario3.eth")).plain().splitlines()
    buffer.truncate(0)
    result = CliRunner().invoke(app, ["render", "--plain", "specs/scenario3.eth"])
    assert result.exit_code == 0 and not ANSI.search(result.stdout) and buffer.getvalue() == ""


def test_render_bad_spec(tmp_path) -> None:
    bad = tmp_path / "bad.eth"
    bad.write_text("map {\n  . g .\n  . .\n}\n")
    result = CliRunner().invoke(app, ["render", str(bad)])
    assert result.exit_code == 2
    assert result.stdout == ""
    assert "ragged map" in result.stderr and "row lengths: 3, 2" in result.stderr


def test_path_overlay_arrows() -> None:
    path = [(0, 0), (0, 1), (1, 1), (1, 0), (0, 1), (0, 1)]
    overlay = path_overlay(path)
    assert overlay.glyphs == {(0, 0): ">", (0, 1): "*", (1, 1): "<", (1, 0): "/"}
    spec = parse_spec("map {\n  . .\n  . .\n}\nstart (1, 1)\ntask G true\n")
    lines = draw_map(spec, [path_overlay([(1, 1), (0, 1), (0, 0)], legend="learned path")]).plain().splitlines()
    assert "0  * <" in lines and "1  . ^" in lines
    assert any("learned path" in line for line in lines)


def test_wide_symbols_keep_columns_aligned() -> None:
    spec = parse_spec("map {\n  . dock .\n  # . 10\n}\nstart random\nlabels { d: dock 10 }\ntask G F d\n")
    lines = draw_map(spec).plain().splitlines()
    rows = [line for line in lines if re.match(r"^[01]  ", line)]
    assert rows == ["0  .    dock .", "1  #    .    10"]
    assert any("start: random" in line for line in lines)
