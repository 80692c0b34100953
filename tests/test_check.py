"""``ethiplan check``: every shipped spec is valid, summaries, JSON, errors, start-up cost."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from ethiplan.cli import app
from ethiplan.commands.check import summarize
from ethiplan.spec import load_spec

ROOT = Path(__file__).resolve().parent.parent
SPEC_FILES = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "specs").glob("*.eth"))


def _invoke(args: list[str], monkeypatch) -> object:
    monkeypatch.chdir(ROOT)
    return CliRunner().invoke(app, args)


def test_check_all_shipped_specs(monkeypatch) -> None:
    """`ethiplan check specs/*.eth`: every spec valid, exit 0."""
    assert len(SPEC_FILES) >= 7
    result = _invoke(["check", *SPEC_FILES], monkeypatch)
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    for path in SPEC_FILES:
        spec = load_spec(ROOT / path)
        assert path in result.stdout
        assert spec.formula_text() in result.stdout


def test_check_json_is_one_document_matching_the_specs(monkeypatch) -> None:
    result = _invoke(["check", "--json", *SPEC_FILES], monkeypatch)
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert [entry["path"] for entry in data] == SPEC_FILES
    for entry, path in zip(data, SPEC_FILES):
        spec = load_spec(ROOT / path)
        assert entry["valid"] is True
        assert entry["formula"] == spec.formula_text()
        assert entry["grid"]["free_cells"] == len(spec.grid.free_cells)
        assert entry["grid"]["free_cells"] + entry["grid"]["obstacles"] == spec.grid.height * spec.grid.width
        for name, label in entry["labels"].items():
            cells = [c for c in spec.grid.free_cells if name in spec.labels_of(c)]
            assert label["cells"] == len(cells)
        assert entry["training"] == spec.training


def test_summarize_is_plain_json_data() -> None:
    summary = summarize(load_spec(ROOT / "specs" / "scenario1.eth"))
    assert json.loads(json.dumps(summary)) == summary
    assert summary["start"] == [[5, 9]]
    assert summary["hard"] == ["G !c"] and summary["labels"]["c"] == {"regions": ["1", "2"], "cells": 4}


def test_check_invalid_spec_prints_only_the_error(monkeypatch, tmp_path) -> None:
    bad = tmp_path / "bad.eth"
    bad.write_text("map {\n  . g\n}\nstart (0, 0)\nlabels { goal: g }\ntask G F gaol\n")
    result = _invoke(["check", str(bad)], monkeypatch)
    assert result.exit_code == 1
    assert result.stdout == ""
    assert result.stderr.startswith(f"{bad}:6:10: error: unknown proposition 'gaol'\n")
    assert "hint: did you mean 'goal'? declared labels: goal" in result.stderr


def test_check_mixed_valid_and_invalid(monkeypatch, tmp_path) -> None:
    bad = tmp_path / "bad.eth"
    bad.write_text("actions 4\n")
    good = "specs/scenario1.eth"
    result = _invoke(["check", good, str(bad)], monkeypatch)
    assert result.exit_code == 1
    assert good in result.stdout and "missing 'map' section" in result.stderr
    result = _invoke(["check", "--json", str(bad), good, str(tmp_path / "none.eth")], monkeypatch)
    assert result.exit_code == 1
    data = json.loads(result.stdout)
    assert [e["valid"] for e in data] == [False, True, False]
    assert data[0]["error"]["message"] == "missing 'map' section" and data[0]["error"]["line"] == 1
    assert data[2]["error"]["line"] is None and "cannot read" in data[2]["error"]["message"]


def test_check_does_not_import_torch_or_gymnasium() -> None:
    code = (
        "import sys\n"
        "from ethiplan.cli import app\n"
        "try:\n    app(['check', 'specs/scenario1.eth', 'specs/diagonal-slip.eth'])\n"
        "except SystemExit as e:\n    assert e.code in (0, None), e.code\n"
        "heavy = [m for m in ('torch', 'gymnasium', 'matplotlib') if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert "HEAVY []" in out.stdout, out.stdout + out.stderr
