"""``ethiplan ltl FORMULA... [-F FILE|-] [--dot | --stats]``: LTL -> LDGBA, like ``ltl2tgba``."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from ethiplan.commands.common import fail, stderr


def _caret(text: str, line: int, column: int, length: int) -> str:
    rows = text.splitlines() or [""]
    row = rows[line - 1] if 1 <= line <= len(rows) else ""
    return f"    {row}\n    {' ' * (column - 1)}{'^' * max(1, length)}"


def _n(k: int, noun: str) -> str:
    return f"{k} {noun}{'' if k == 1 else 's'}"


def _formulas(formulas: list[str], file: Optional[str]) -> list[tuple[str, int, str]]:
    """(source, first line, text) triples: arguments first, then the file's non-empty lines."""
    out = [(f"<formula {i + 1}>", 1, f) for i, f in enumerate(formulas)]
    if file is not None:
        from ethiplan.errors import EthiplanError
        from ethiplan.textio import decode_text, read_text

        try:
            if file == "-":
                name = "<stdin>"
                text = decode_text(sys.stdin.buffer.read(), name)
            else:
                text, name = read_text(Path(file), what="formula file"), file
        except EthiplanError as err:
            fail(f"error: cannot read {err}")
        for n, line in enumerate(text.splitlines(), start=1):
            if line.strip() and not line.lstrip().startswith("#"):
                out.append((name, n, line))
    return out


def ltl(
    formulas: Annotated[
        Optional[list[str]],
        typer.Argument(help="LTL formulas in Spot's syntax, e.g. 'G F (a & F b) & G !c'.",
                       show_default=False, metavar="FORMULA..."),
    ] = None,
    file: Annotated[
        Optional[str],
        typer.Option("-F", "--file", help="Read formulas from FILE, one per line ('-' for stdin; "
                     "blank lines and lines starting with # are skipped).", metavar="FILE"),
    ] = None,
    dot: Annotated[bool, typer.Option("--dot", help="Write Graphviz dot, Q_N and Q_D apart.")] = False,
    stats: Annotated[
        bool,
        typer.Option("--stats", help="Print sizes: states, edges, acceptance sets, epsilon-jumps, "
                     "trap states, translation time."),
    ] = False,
) -> None:
    """Translate LTL formulas into LDGBAs (the paper's Definition 2), one automaton each.

    Writes HOA v1 unless --dot or --stats is given. HOA output folds each epsilon-jump into its source state, so the automaton
    is semi-deterministic; each one ends with --END--. Exits 1 if a formula
    does not parse or translate (the others are still translated), 2 for bad
    usage or an unreadable FILE.
    """
    from ethiplan.automata import automaton_summary
    from ethiplan.automata.dot import to_dot
    from ethiplan.automata.hoa import to_hoa
    from ethiplan.automata.translate import translate
    from ethiplan.errors import EthiplanError, LtlSyntaxError
    from ethiplan.ltl import parse_ltl

    if dot and stats:
        fail("error: choose one of --dot, --stats")
    items = _formulas(list(formulas or []), file)
    if not items:
        fail("error: no formula given (pass FORMULA arguments or -F FILE)")
    failed = 0
    for source, first_line, text in items:
        try:
            formula = parse_ltl(text)
            start = time.perf_counter()
            aut = translate(formula)
            elapsed = time.perf_counter() - start
        except LtlSyntaxError as err:
            failed += 1
            hint = f"\n    expected: {', '.join(err.expected)}" if err.expected else ""
            stderr.print(f"{source}:{first_line + err.line - 1}:{err.column}: error: {err.message}\n"
                         f"{_caret(text, err.line, err.column, err.length)}{hint}",
                         markup=False, highlight=False, soft_wrap=True)
            continue
        except EthiplanError as err:
            failed += 1
            stderr.print(f"{source}:{first_line}: error: {err}", markup=False, highlight=False, soft_wrap=True)
            continue
        if dot:
            typer.echo(to_dot(aut), nl=False)
        elif stats:
            s = automaton_summary(aut)
            typer.echo(
                f"{text.strip()}: {_n(s['states'], 'state')} ({s['initial_part']} in Q_N, "
                f"{s['deterministic_part']} in Q_D), {_n(s['edges'], 'edge')}, "
                f"{_n(s['acceptance_sets'], 'acceptance set')}, {_n(s['epsilon_jumps'], 'epsilon-jump')}, "
                f"{_n(s['trap_states'], 'trap state')}, {elapsed * 1000:.1f} ms")
        else:
            typer.echo(to_hoa(aut), nl=False)
    if failed:
        fail(f"error: {failed} of {len(items)} formula{'s' if len(items) != 1 else ''} failed", 1)
