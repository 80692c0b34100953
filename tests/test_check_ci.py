"""``check --format``: GitHub annotations on the error's line and column; extras that are missing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ethiplan.cli import app
from ethiplan.commands.annotations import annotation
from ethiplan.errors import EthiplanError, SourceLocation, SpecError
from tests.conftest import ROOT, SPECS


def _invoke(args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_github_format_points_at_the_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.eth"
    bad.write_text("map { . a }\nstart (0, 0)\nlabels { a: a }\n\ntask G F goal2\n")
    res = _invoke(["check", SPECS / "scenario1.eth", bad, "--format", "github"])
    assert res.exit_code == 1
    lines = res.stdout.splitlines()
    assert lines[0] == (f"::error file={bad},line=5,col=10,endColumn=15,title=ethiplan check::"
                        "unknown proposition 'goal2'%0Ahint: declared labels: a")
    assert lines[-1] == "ethiplan check: 1 of 2 specs ok"
    assert "unknown proposition 'goal2'" in res.stderr  # the human message stays on stderr


def test_github_format_for_an_infeasible_spec_and_all_ok(tmp_path: Path) -> None:
    text = (SPECS / "scenario1.eth").read_text().replace("hard G !c", "hard G !b")
    path = tmp_path / "inf.eth"
    path.write_text(text)
    res = _invoke(["check", path, "--format", "github"])
    assert res.exit_code == 1
    line = next(x for x in res.stdout.splitlines() if x.startswith("::error"))
    hard_line = next(i for i, x in enumerate(text.splitlines(), 1) if x.startswith("hard"))
    assert line.startswith(f"::error file={path},line={hard_line},col=6,") and "no run satisfies" in line
    res = _invoke(["check", *sorted(SPECS.glob("*.eth")), "--format", "github"])
    assert res.exit_code == 0 and res.stdout.strip() == "ethiplan check: 7 of 7 specs ok"


def test_github_format_points_into_the_hoa_file(tmp_path: Path) -> None:
    bad = tmp_path / "task.hoa"
    bad.write_text('HOA: v1\nStates: 1\nStart: 0\nAP: 1 "zz"\nAcceptance: 1 Inf(0)\n--BODY--\nState: 0\n[t] 0 {0}\n--END--\n')
    res = _invoke(["check", SPECS / "scenario1.eth", "--automaton", bad, "--format", "github"])
    assert res.exit_code == 1
    assert res.stdout.startswith(f"::error file={bad},line=4,col=7,endColumn=11,title=ethiplan check::"
                                 "unknown proposition 'zz' in the automaton's AP: line")


def test_json_alias_and_unknown_format() -> None:
    a = _invoke(["check", SPECS / "scenario2-weak.eth", "--json"])
    b = _invoke(["check", SPECS / "scenario2-weak.eth", "--format", "json"])
    assert a.exit_code == b.exit_code == 0 and json.loads(a.stdout) == json.loads(b.stdout)
    res = _invoke(["check", SPECS / "scenario2-weak.eth", "--format", "xml"])
    assert res.exit_code == 2 and "unknown format 'xml'" in res.stderr


def test_annotation_escapes_properties_and_data() -> None:
    err = SpecError("50% off\nnext", path="a,b:c.eth", location=SourceLocation(3, 4))
    assert annotation(err, "x.eth") == "::error file=a%2Cb%3Ac.eth,line=3,col=4,title=ethiplan check::50%25 off%0Anext"
    assert annotation(EthiplanError("boom"), "x.eth") == "::error file=x.eth,title=ethiplan check::boom"


@pytest.mark.parametrize("args,extra", [
    (["train", "specs/scenario1.eth"], "train"),
    (["eval", "specs/scenario1.eth", "--run", "runs/none"], "train"),
    (["export", "runs/none", "--onnx", "p.onnx"], "train"),
])
def test_commands_name_the_missing_extra(args, extra, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    monkeypatch.setitem(sys.modules, "torch", None)
    res = _invoke(args)
    assert res.exit_code == 2 and f"pip install 'ethiplan[{extra}]'" in res.stderr, res.output


def test_export_names_the_onnx_extra(monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    monkeypatch.setitem(sys.modules, "onnx", None)
    res = _invoke(["export", "runs/none", "--onnx", "p.onnx"])
    assert res.exit_code == 2 and "pip install 'ethiplan[onnx]'" in res.stderr


def test_pre_commit_hook_runs_check_on_specs() -> None:
    import yaml

    hooks = yaml.safe_load((ROOT / ".pre-commit-hooks.yaml").read_text())
    hook = next(h for h in hooks if h["id"] == "ethiplan-check")
    assert hook["entry"] == "ethiplan check" and hook["language"] == "python"
    assert hook["files"] == r"\.eth$"
