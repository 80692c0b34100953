"""Benchmark: LTL -> LDGBA translation times and sizes (``python -m ethiplan.bench ltl``)."""

from __future__ import annotations

import time

import numpy as np

from ethiplan.bench.ltl_formulas import CLASSICS, DAC, EH, PAPER

#: the time budgets: per benchmark formula, and for 1,000 random formulas in all
PER_FORMULA_GOAL_MS = 50.0
RANDOM_GOAL_S = 60.0


def _time(formula, repeats: int) -> tuple[float, object]:
    from ethiplan.automata.translate import translate

    best, aut = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        aut = translate(formula)
        best = min(best, time.perf_counter() - start)
    return best, aut


def run(quick: bool) -> str:
    from ethiplan.automata import automaton_summary
    from ethiplan.automata.translate import translate
    from ethiplan.ltl import parse_ltl
    from ethiplan.ltl.randltl import random_formula

    translate("a")  # load the parser once
    repeats = 1 if quick else 3
    rows = []
    slow = []
    groups = [("paper", PAPER), ("classic", CLASSICS), ("Dwyer", DAC), ("EH", EH)]
    for group, formulas in groups:
        for i, text in enumerate(formulas, start=1):
            f = parse_ltl(text)
            seconds, aut = _time(f, repeats)
            s = automaton_summary(aut)
            ms = seconds * 1000
            if ms >= PER_FORMULA_GOAL_MS:
                slow.append(f"{group} {i}")
            cell = text.replace("|", "\\|")  # a bar inside a table cell must be escaped
            rows.append(f"| {group} {i} | `{cell}` | {s['states']} | {s['initial_part']} | "
                        f"{s['acceptance_sets']} | {s['epsilon_jumps']} | {s['trap_states']} | {ms:.1f} |")
    n_random = 100 if quick else 1000
    rng = np.random.default_rng(2026)
    aps = ["p0", "p1", "p2", "p3"]
    formulas = [random_formula(rng, aps, 15) for _ in range(n_random)]
    from ethiplan.automata.translate import TranslationError

    times, sizes, refused = [], [], 0
    for f in formulas:
        start = time.perf_counter()
        try:
            aut = translate(f)
        except TranslationError:  # too many guesses: counted, not hidden
            refused += 1
            aut = None
        times.append(time.perf_counter() - start)
        if aut is not None:
            sizes.append(aut.num_states)
    total = sum(times)
    times_ms = np.array(times) * 1000
    lines = [
        "## LTL -> LDGBA translation",
        "",
        "States include the explicit trap; Q_N is the initial (non-deterministic-by-jumps) part; "
        "time is the best of "
        f"{repeats} run{'s' if repeats != 1 else ''} of `translate` (simplification, construction, "
        "post-processing, checks), after the parser is loaded.",
        "",
        "| # | formula | states | Q_N | sets | jumps | trap | ms |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
        *rows,
        "",
        f"Benchmark formulas at or over {PER_FORMULA_GOAL_MS:.0f} ms: "
        + (", ".join(slow) if slow else "none") + ".",
        "",
        f"{n_random} random formulas of size 15 over 4 propositions (seed 2026, "
        "`ethiplan.ltl.randltl.random_formula`): "
        f"total {total:.2f} s (goal for 1,000: < {RANDOM_GOAL_S:.0f} s), "
        f"median {np.median(times_ms):.1f} ms, 99th percentile {np.percentile(times_ms, 99):.1f} ms, "
        f"max {times_ms.max():.1f} ms; states median {int(np.median(sizes))}, max {max(sizes)}; "
        f"refused (TranslationError): {refused}.",
        "",
        "Reproduce: `python -m ethiplan.bench ltl` (`--quick`: one run each, 100 random formulas).",
    ]
    return "\n".join(lines)
