"""Routes split into legs and drawn (``ethiplan render --run/--optimal/--compare``), text and pictures."""

from __future__ import annotations

import io
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from ethiplan.cli import app
from ethiplan.product.product import build_product, translate_spec
from ethiplan.envs.rollout import rollout_spec
from ethiplan.eval.routes import route_of as split_route
from ethiplan.eval.routes import split_legs
from ethiplan.verify.policy import OptimalPolicy
from ethiplan.viz.routes import draw_comparison, draw_route
from ethiplan.spec import load_spec
from ethiplan.verify import analyse
from test_eval import SHUTTLE_SPEC, as_network, into_c, make_run, shuttle, spec, windowed

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden"
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def route_of(policy, steps=40, random_steps=0, seed=0):
    s = spec()
    product = build_product(s, translate_spec(s))
    ro = rollout_spec(s, product, windowed(policy, product), episodes=1, steps=steps, random_steps=random_steps,
                      seed=seed)
    return s, product, split_route(s, product, ro, 0)


def test_legs_of_the_shuttle() -> None:
    s, _, route = route_of(shuttle)
    # start -> a (task progress), a -> b (accepting: the first round), then the steady cycle, the lap
    # from one round to the next: b -> a, a -> b
    assert [leg.end for leg in route.legs] == ["progress", "accepting", "progress", "accepting"]
    assert [leg.cells[0] for leg in route.legs] == [(0, 2), (0, 0), (0, 4), (0, 0)]
    assert [leg.cells[-1] for leg in route.legs] == [(0, 0), (0, 4), (0, 0), (0, 4)]
    assert [leg.moves for leg in route.legs] == [2, 4, 4, 4]
    assert route.cycle_start == 2 and route.cycle_moves == 8
    assert route.cycle == ((0, 4), (0, 3), (0, 2), (0, 1), (0, 0), (0, 1), (0, 2), (0, 3), (0, 4))
    assert route.legs[1].reward == pytest.approx(1.0 - 0.04 - 0.1) and route.legs[2].reward == pytest.approx(-0.14)


def test_a_violation_ends_a_leg_in_red() -> None:
    s, _, route = route_of(into_c)
    last = route.legs[-1]
    assert last.end == "violation" and last.violations == ((1, 4),)
    assert route.cycle_start is None
    figure = draw_route(s, route, "into c")
    text = figure.plain()
    assert "[VIOLATION]" in text and "1 violation(s)" in text
    grid_rows = [line for line in text.splitlines() if re.match(r"^1  ", line)]
    assert grid_rows and grid_rows[-1].split()[-1] == "X"
    assert any("red" in style for glyph, style in figure.segments() if glyph == "X")


def test_route_golden_plain(check_golden) -> None:
    s, _, route = route_of(shuttle)
    check_golden("paths-shuttle.txt", draw_route(s, route, "shuttle: the learned route").plain())
    s, _, route = route_of(into_c)
    check_golden("paths-violation.txt", draw_route(s, route, "into c: a hard-norm violation").plain())


def test_panels_wrap_to_the_width() -> None:
    s, _, route = route_of(shuttle)
    wide = draw_route(s, route, "t", width=100).plain().splitlines()
    narrow = draw_route(s, route, "t", width=20).plain().splitlines()
    assert sum("->" in line for line in wide[:4]) == 1  # the headers on one line
    assert sum(line.startswith(("1. ", "2. ", "3. ", "4. ")) for line in narrow) == 4  # one panel per row
    assert max(len(line) for line in wide) <= 100


def test_steady_cycle_needs_a_complete_lap_and_is_capped() -> None:
    s, _, route = route_of(shuttle, steps=8)  # too short for a lap between two rounds
    assert route.cycle_start is None and not route.truncated
    assert route.legs[-1].end == "end"
    s, product, _ = route_of(shuttle)
    ro = rollout_spec(s, product, windowed(shuttle, product), episodes=1, steps=40, seed=0)
    capped = split_legs(ro, product, 0, max_legs=2)
    assert len(capped.legs) == 2 and capped.truncated
    assert "no steady cycle within the first 2 legs" in draw_route(s, capped, "t").plain()


def test_optimal_route_golden_plain_and_rich(check_golden, monkeypatch) -> None:
    import ethiplan.commands.render as command

    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, ["render", "specs/scenario1.eth", "--optimal"])
    assert result.exit_code == 0, result.output
    assert not ANSI.search(result.stdout)
    check_golden("paths-scenario1-optimal.txt", result.stdout)
    assert "steady cycle: legs 3-4, 18 steps through b, 5, 4, a" in result.stdout

    buffer = io.StringIO()
    monkeypatch.setattr(command, "stdout", Console(file=buffer, force_terminal=True, color_system="standard",
                                                   width=100))
    result = CliRunner().invoke(app, ["render", "specs/scenario1.eth", "--optimal"])
    assert result.exit_code == 0, result.output
    coloured = buffer.getvalue()
    assert ANSI.search(coloured)
    check_golden("paths-scenario1-optimal.ansi", coloured)
    plain = "\n".join(line.rstrip() for line in ANSI.sub("", coloured).splitlines()) + "\n"
    assert plain == (GOLDEN / "paths-scenario1-optimal.txt").read_text()


def test_optimal_routes_of_the_paper_scenarios(monkeypatch) -> None:
    """The drawn optimal cycles pass the paper's areas (section 4)."""
    monkeypatch.chdir(ROOT)
    expected = {"scenario1": "4, 5", "scenario2-strong": "1, 2", "scenario2-weak": "4, 5", "scenario3": "6"}
    for name, areas in expected.items():
        result = CliRunner().invoke(app, ["render", f"specs/{name}.eth", "--optimal"])
        assert result.exit_code == 0, result.output
        line = next(x for x in result.stdout.splitlines() if x.startswith("steady cycle"))
        through = set(line.split(" through ")[1].split(" (")[0].split(", "))
        assert set(areas.split(", ")) <= through, (name, line)
        assert not ({"1", "2", "3", "4", "5", "6"} - set(areas.split(", "))) & through, (name, line)


@pytest.fixture
def shuttle_files(tmp_path, monkeypatch):
    import ethiplan.agent.policy

    path = tmp_path / "shuttle.eth"
    path.write_text(SHUTTLE_SPEC)
    run = make_run(tmp_path / "run")
    monkeypatch.setattr(ethiplan.agent.policy, "NetworkPolicy", as_network(shuttle))
    return path, run


def test_render_run_and_compare(shuttle_files) -> None:
    path, run = shuttle_files
    result = CliRunner().invoke(app, ["render", str(path), "--run", str(run)])
    assert result.exit_code == 0, result.output
    assert "1. start -> a" in result.stdout and "steady cycle" in result.stdout
    assert f"({run}, seed 0)" in result.stdout  # the policy acts from the first step: no random prefix
    result = CliRunner().invoke(app, ["render", str(path), "--compare", str(run)])
    assert result.exit_code == 0, result.output
    assert "learned cycle" in result.stdout and "optimal cycle" in result.stdout
    assert "same regions: yes; length learned / optimal: 8 / 8 = 1.00" in result.stdout


def test_comparison_golden(check_golden) -> None:
    s, product, learned = route_of(shuttle)
    best = split_route(s, product, rollout_spec(s, product, OptimalPolicy(analyse(s)), episodes=1, steps=40), 0)
    check_golden("paths-shuttle-compare.txt",
                 draw_comparison(s, learned, best, "shuttle: learned and optimal").plain())


def test_render_run_errors_exit_2(shuttle_files, tmp_path) -> None:
    path, run = shuttle_files
    result = CliRunner().invoke(app, ["render", str(path), "--run", str(tmp_path / "missing")])
    assert result.exit_code == 2 and "no such run folder" in result.stderr
    other = tmp_path / "other.eth"
    other.write_text(SHUTTLE_SPEC.replace("task G F (a & F b)", "task G F b"))
    result = CliRunner().invoke(app, ["render", str(other), "--run", str(run)])
    assert result.exit_code == 2 and "differs in: task" in result.stderr
    result = CliRunner().invoke(app, ["render", str(path), "--run", str(run), "--optimal"])
    assert result.exit_code == 2 and "choose one of --run, --optimal" in result.output


def test_png_and_svg(shuttle_files, tmp_path) -> None:
    pytest.importorskip("matplotlib")
    path, run = shuttle_files
    png, svg = tmp_path / "route.png", tmp_path / "route.svg"
    result = CliRunner().invoke(app, ["render", str(path), "--run", str(run), "--png", str(png), "--svg", str(svg)])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in svg.read_bytes()[:2000]
    assert f"wrote {png}" in result.stdout


def test_plot_learning_curve(tmp_path) -> None:
    pytest.importorskip("matplotlib")
    from ethiplan.viz.mpl import learning_curve_data

    bx, bm, mx, mm = learning_curve_data(np.arange(120, dtype=float))
    assert list(bx[:2]) == [10, 20] and bm[0] == pytest.approx(4.5) and len(bm) == 12
    assert mx[0] == 50 and mm[0] == pytest.approx(24.5) and len(mm) == 71
    run = tmp_path / "run"
    run.mkdir()
    rows = ["episode,env,env_steps,updates,seconds,return,length,accepting,rounds,violations,epsilon"]
    rows += [f"{i},0,{i * 10},0,0.1,{-1 + i / 60:.3f},10,0,0,0,{max(0.01, 1 - i / 100):.3f}" for i in range(1, 121)]
    (run / "metrics.csv").write_text("\n".join(rows) + "\n")
    result = CliRunner().invoke(app, ["plot", str(run)])
    assert result.exit_code == 0, result.output
    assert (run / "learning-curve.png").read_bytes()[:4] == b"\x89PNG"
    result = CliRunner().invoke(app, ["plot", str(run), "--out", str(tmp_path / "c.svg")])
    assert result.exit_code == 0 and (tmp_path / "c.svg").exists()


def test_plot_errors(tmp_path) -> None:
    result = CliRunner().invoke(app, ["plot", str(tmp_path / "none")])
    assert result.exit_code == 2 and "none: no such run folder" in result.stderr
    result = CliRunner().invoke(app, ["plot", str(tmp_path)])
    assert result.exit_code == 2 and "metrics.csv: no such file" in result.stderr
    (tmp_path / "metrics.csv").write_text("episode,foo\n1,2\n")
    result = CliRunner().invoke(app, ["plot", str(tmp_path)])
    assert result.exit_code == 2 and "corrupt (no column return, epsilon)" in result.stderr


def test_without_matplotlib_the_command_says_how_to_get_it(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    (tmp_path / "metrics.csv").write_text("episode,return,epsilon\n1,0.5,1.0\n")
    result = CliRunner().invoke(app, ["plot", str(tmp_path)])
    assert result.exit_code == 2 and "pip install 'ethiplan[plot]'" in result.stderr
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, ["render", "specs/scenario1.eth", "--png", str(tmp_path / "m.png")])
    assert result.exit_code == 2 and "pip install 'ethiplan[plot]'" in result.stderr


def test_help_does_not_import_matplotlib_or_torch() -> None:
    import subprocess

    code = ("import sys; from typer.testing import CliRunner; from ethiplan.cli import app; "
            "r = CliRunner().invoke(app, ['--help']); assert r.exit_code == 0; "
            "print(sorted(m for m in ('torch', 'matplotlib', 'gymnasium') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
