"""``ethiplan ltl``: HOA by default, --dot, --stats, -F FILE / stdin, errors with a caret."""

from __future__ import annotations

from typer.testing import CliRunner

from ethiplan.automata.hoa import parse_hoa
from ethiplan.cli import app


def _run(args, stdin=None):
    return CliRunner().invoke(app, ["ltl", *args], input=stdin)


def test_done_when_formula() -> None:
    # the paper's task and hard norm: a valid HOA automaton with at most 3 states
    result = _run(["G F (a & F b) & G !c"])
    assert result.exit_code == 0, result.output
    h = parse_hoa(result.stdout)
    assert len(h.edges) <= 3
    a, b, c, e = frozenset("a"), frozenset("b"), frozenset("c"), frozenset()
    assert h.accepts_lasso([], [a, e, b]) and not h.accepts_lasso([c], [a, b])


def test_several_formulas_each_end_with_end() -> None:
    result = _run(["F a", "G b", "a U b"])
    assert result.exit_code == 0
    assert result.stdout.count("HOA: v1") == 3 and result.stdout.count("--END--") == 3


def test_formulas_from_file_and_stdin(tmp_path) -> None:
    path = tmp_path / "f.ltl"
    path.write_text("# a comment\nG F a\n\nF G b\n")
    result = _run(["-F", str(path), "--stats"])
    assert result.exit_code == 0, result.output
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith("G F a: 1 state")
    assert "acceptance set" in lines[0] and "epsilon-jump" in lines[1] and " ms" in lines[1]
    result = _run(["-F", "-", "--stats"], stdin="G F a & G F b\n")
    assert result.exit_code == 0 and "2 acceptance sets" in result.stdout


def test_dot() -> None:
    result = _run(["F G a | G F b", "--dot"])
    assert result.exit_code == 0 and result.stdout.startswith("digraph") and "cluster_qd" in result.stdout


def test_syntax_error_has_a_caret_and_exit_1() -> None:
    result = _run(["G F (a & F b", "F a"])
    assert result.exit_code == 1
    assert "<formula 1>:1:13: error: unexpected end of formula" in result.stderr
    assert "    G F (a & F b\n                ^" in result.stderr
    assert "expected: ')'" in result.stderr
    assert "Traceback" not in result.output
    assert result.stdout.count("--END--") == 1  # the good formula is still translated


def test_error_position_in_a_file(tmp_path) -> None:
    path = tmp_path / "f.ltl"
    path.write_text("G F a\r\n\r\nF (b U\r\n")
    result = _run(["-F", str(path), "--stats"])
    assert result.exit_code == 1
    assert f"{path}:3:7: error: unexpected end of formula" in result.stderr
    assert result.stdout.startswith("G F a: ")


def test_option_errors(tmp_path) -> None:
    assert _run(["F a", "--dot", "--stats"]).exit_code == 2
    assert _run([]).exit_code == 2
    result = _run(["-F", str(tmp_path / "missing.ltl")])
    assert result.exit_code == 2 and "cannot read" in result.stderr
