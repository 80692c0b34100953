"""``ethiplan check SPEC...``: parse, validate and model-check specs, summarise each one.

:func:`summarize` builds the spec part of the summary as a plain dict and
:func:`verify` adds the automaton and the exact analysis of the fully
observable product (feasibility, maximal satisfaction probability, the
optimal value and cycle); the rich table and ``--json`` both render that dict.
A spec that parses but cannot meet its task and hard norms is infeasible:
``check`` reports why and exits 1.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ethiplan.commands.common import stderr, stdout
from ethiplan.errors import EthiplanError, SpecError
from ethiplan.spec import load_spec
from ethiplan.spec.model import Spec


def summarize(spec: Spec) -> dict[str, Any]:
    """What ``check`` reports about a valid spec, as JSON-ready data."""
    grid = spec.grid
    return {
        "path": spec.path,
        "valid": True,
        "name": spec.name,
        "grid": {
            "height": grid.height,
            "width": grid.width,
            "free_cells": len(grid.free_cells),
            "obstacles": grid.height * grid.width - len(grid.free_cells),
        },
        "regions": {region: len(grid.region_cells(region)) for region in grid.regions},
        "labels": {
            label.name: {
                "regions": list(label.regions),
                "cells": sum(len(grid.region_cells(r)) for r in label.regions),
            }
            for label in spec.labels
        },
        "start": "random" if spec.start == "random" else [list(cell) for cell in spec.start],
        "actions": spec.actions,
        "motion": {"slip": spec.motion.slip},
        "observation": {"accuracy": spec.observation.accuracy, "neighbours": spec.observation.neighbours},
        "task": spec.task.text,
        "hard": [h.text for h in spec.hard],
        "soft": [{"label": s.label, "reward": s.reward} for s in spec.soft],
        "formula": spec.formula_text(),
        "rewards": {"accept": spec.rewards.accept, "step": spec.rewards.step, "frontier": spec.rewards.frontier},
        "training": dict(spec.training),
    }


def verify(spec: Spec, summary: dict[str, Any]):
    """Translate the spec's formula and model-check it; add the results to ``summary``.

    Hard norms ``G (x -> ...)`` that the optimum triggers and is paid more for, though it
    could avoid them, add warnings (:mod:`ethiplan.verify.obligations`).

    Returns the LDGBA (for ``--hoa``) and the :class:`~ethiplan.verify.Analysis`.
    """
    from ethiplan.automata import automaton_summary
    from ethiplan.compile import compile_spec

    compiled = compile_spec(spec)
    ldgba, analysis = compiled.ldgba, compiled.analysis
    summary["automaton"] = automaton_summary(ldgba)
    result = analysis.to_dict()
    # The spec's own ``start`` (possibly "random") stays; the cells the
    # probability and value are averaged over are reported beside it.
    summary["checked_starts"] = result.pop("start")
    result.pop("automaton")
    summary.update(result)
    summary["analysis"] = analysis.summary()
    from ethiplan.verify.obligations import triggered_obligations

    detours = [t.message() for t in triggered_obligations(compiled.spec, analysis, compiled.product)]
    if detours:
        summary["warnings"] = [*summary.get("warnings", []), *detours]
        summary["analysis"] += [f"warning: {w}" for w in detours]
    return ldgba, analysis


def error_summary(path: str, err: SpecError) -> dict[str, Any]:
    """The ``--json`` entry of a spec that failed to check."""
    return {
        "path": path,
        "valid": False,
        "error": {
            "message": err.message,
            "line": err.line,
            "column": err.column,
            "hint": err.hint,
            "text": str(err),
        },
    }


def _cells(n: int) -> str:
    return f"{n} cell{'s' if n != 1 else ''}"


def _rows(summary: dict[str, Any]) -> list[tuple[str, str]]:
    """The rich table's rows: known keys in a readable form, any others as JSON."""
    g = summary["grid"]
    rows = [
        ("grid", f"{g['height']} x {g['width']}, {g['free_cells']} free cells, {g['obstacles']} obstacles"),
        ("regions", ", ".join(f"{r} ({_cells(n)})" for r, n in summary["regions"].items()) or "none"),
        (
            "labels",
            "\n".join(f"{name}: {' '.join(d['regions'])} ({_cells(d['cells'])})" for name, d in summary["labels"].items())
            or "none",
        ),
        (
            "start",
            "random (uniform over the free cells)"
            if summary["start"] == "random"
            else ", ".join(f"({r}, {c})" for r, c in summary["start"]),
        ),
    ]
    slip = summary["motion"]["slip"]
    obs = summary["observation"]
    rows.append(
        (
            "dynamics",
            f"{summary['actions']} actions, "
            + ("deterministic" if slip == 0 else f"slip {slip:g}")
            + f", observation {obs['accuracy']:g} ({obs['neighbours']}-neighbours)",
        )
    )
    rows.append(("task", summary["task"]))
    rows.append(("hard norms", "\n".join(summary["hard"]) or "none"))
    rows.append(("soft norms", "\n".join(f"{s['label']}: {s['reward']:+g}" for s in summary["soft"]) or "none"))
    rows.append(("formula", summary["formula"]))
    rw = summary["rewards"]
    rows.append(("rewards", f"accept {rw['accept']:g}, step {rw['step']:g}, frontier {rw['frontier']}"))
    from ethiplan.spec.options import defaults

    base = defaults()
    changed = {k: v for k, v in summary["training"].items() if base.get(k, object()) != v}
    rows.append(
        (
            "training",
            ", ".join(f"{k} {json.dumps(v)}" for k, v in changed.items()) + "; others at their defaults"
            if changed
            else "every option at its default",
        )
    )
    shown = {"path", "valid", "name", "grid", "regions", "labels", "start", "actions", "motion", "observation"}
    shown |= {"task", "hard", "soft", "formula", "rewards", "training"}
    aut = summary.get("automaton")
    if aut is not None:
        rows.append(
            (
                "automaton",
                f"LDGBA, {aut['states']} states ({aut['initial_part']} in Q_N, {aut['deterministic_part']} in Q_D), "
                f"{aut['acceptance_sets']} acceptance set{'s' if aut['acceptance_sets'] != 1 else ''}, "
                f"{aut['epsilon_jumps']} epsilon-jump{'s' if aut['epsilon_jumps'] != 1 else ''}, "
                f"{aut['trap_states']} trap state{'s' if aut['trap_states'] != 1 else ''}",
            )
        )
    if "analysis" in summary:
        rows.append(("model check", "\n".join(summary["analysis"])))
    shown |= {"automaton", "analysis", "feasible", "max_satisfaction_probability", "product_states", "optimal"}
    shown |= {"reason", "warnings", "checked_starts"}
    for key, value in summary.items():
        if key not in shown:
            rows.append((key, value if isinstance(value, str) else json.dumps(value)))
    return rows


def _print_summary(summary: dict[str, Any]) -> None:
    from rich.table import Table
    from rich.text import Text

    table = Table(show_header=False, box=None, padding=(0, 1), pad_edge=False)
    table.add_column(style="bold cyan", no_wrap=True)
    table.add_column(overflow="fold")
    for key, value in _rows(summary):
        table.add_row(key, Text(value))
    ok = summary.get("feasible", True)
    title = Text.assemble(("ok " if ok else "infeasible ", "bold green" if ok else "bold red"), (summary["path"], "bold"), "  ", (summary["name"], "italic"))
    stdout.print(title)
    stdout.print(table)
    stdout.print()


def check(
    specs: Annotated[list[Path], typer.Argument(help="Spec files (.eth) to check.", show_default=False, metavar="SPEC")],
    as_json: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print one JSON list with an object per spec (in argument order): the summary, "
            'or {"valid": false, "error": {...}} for a spec that fails (the same as --format json).',
        ),
    ] = False,
    fmt: Annotated[
        str,
        typer.Option(
            "--format", metavar="text|json|github", case_sensitive=False,
            help="text: a table per spec; json: as --json; github: one GitHub Actions annotation "
            "(::error file=F,line=L,col=C::message) per error, for CI.",
        ),
    ] = "text",
    hoa: Annotated[
        Optional[Path],
        typer.Option("--hoa", metavar="FILE", help="Write each spec's automaton (HOA v1, one after another) to FILE."),
    ] = None,
    automaton: Annotated[
        Optional[Path],
        typer.Option("--automaton", metavar="FILE.hoa",
                     help="Take the task from this HOA automaton instead of the spec's task (docs/hoa.md)."),
    ] = None,
) -> None:
    """Parse, validate and model-check specs: grid, labels, norms, automaton, feasibility, optimum.

    Exits 0 only if every spec is valid and feasible; each error goes to stderr.
    """
    fmt = fmt.lower()
    if fmt not in ("text", "json", "github"):
        stderr.print(f"--format: unknown format '{fmt}'; use text, json or github", markup=False)
        raise typer.Exit(code=2)
    as_json = as_json or fmt == "json"
    github = fmt == "github" and not as_json
    annotations: list[str] = []
    results: list[dict[str, Any]] = []
    automata = []
    ok = True
    for path in specs:
        try:
            spec = load_spec(path)
            if automaton is not None:
                from ethiplan.automata.imported import with_automaton

                spec = with_automaton(spec, automaton)
            summary = summarize(spec)
            ldgba, analysis = verify(spec, summary)
        except EthiplanError as err:
            ok = False
            stderr.print(str(err), markup=False, highlight=False, emoji=False, soft_wrap=True)
            if github:
                from ethiplan.commands.annotations import annotation

                annotations.append(annotation(err, str(path)))
            if isinstance(err, SpecError):
                results.append(error_summary(str(path), err))
            else:
                results.append({"path": str(path), "valid": False, "error": {"message": str(err), "text": str(err)}})
            continue
        automata.append(ldgba)
        if not analysis.feasible:
            ok = False
            err = analysis.infeasibility(spec)
            stderr.print(str(err), markup=False, highlight=False, emoji=False, soft_wrap=True)
            if github:
                from ethiplan.commands.annotations import annotation

                annotations.append(annotation(err, str(path)))
        results.append(summary)
        if github:
            continue
        if not as_json:
            _print_summary(summary)
    if hoa is not None and automata:
        from ethiplan.automata.hoa import to_hoa

        try:
            hoa.write_text("".join(to_hoa(a) for a in automata))
        except OSError as err:
            stderr.print(f"{hoa}: error: cannot write the automaton: {err.strerror}", markup=False)
            ok = False
    if as_json:
        typer.echo(json.dumps(results, indent=2))
    if github:
        for line in annotations:
            typer.echo(line)
        bad = sum(1 for r in results if not r.get("valid", True) or r.get("feasible") is False)
        typer.echo(f"ethiplan check: {len(results) - bad} of {len(results)} specs ok")
    if not ok:
        raise typer.Exit(code=1)
