"""Why a spec is infeasible: which norm, and what it cuts off.

When no run satisfies ``task & hard`` (maximal probability 0), the cause is
found by elimination, translating sub-formulas on their own:

1. the task alone: if it cannot be met either, the map is to blame; the
   message names the task labels no path from the start reaches;
2. otherwise the first hard norm ``h`` such that ``task & h`` cannot be met
   (or, if each alone can, the norms together);
3. with slip, whether the spec would be feasible with deterministic motion
   (then slipping is the cause: over an endless run the agent slips into the
   forbidden cells with probability 1);
4. for that norm, the cells reachable from the start without sending the
   norm's own automaton into its trap: task labels outside them are cut off,
   and the labels of the cells where the norm would break say by what:
   ``no run satisfies the task while obeying G !c: every path from the start
   to b enters c``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from typing import Callable

from ethiplan.automata.ldgba import LDGBA
from ethiplan.graphs import reachable
from ethiplan.ltl.formula import NOT, always_operand
from ethiplan.ltl.parse import parse_ltl
from ethiplan.product.product import Product, build_product, translator
from ethiplan.spec.model import Motion, Spec

Translator = Callable[[str], LDGBA]


@dataclass(frozen=True)
class Diagnosis:
    """Why a spec is infeasible: the one-line ``reason``, and what it blames.

    ``norm`` is the text of the hard norm to point at (the first one where the
    norms together are to blame); None where the task alone cannot be met.
    """

    reason: str
    norm: str | None


def prohibition_of(text: str) -> str | None:
    """The proposition ``x`` of a norm written ``G !x``, else None."""
    return always_operand(parse_ltl(text), NOT)


def _cells_reachable(product: Product, starts) -> set[int]:
    g = product.pomdp
    return set(reachable(starts, lambda s: [t for a in range(g.num_actions) for t in g.transition(s, a)]))


def _safe_region(spec: Spec, norm: LDGBA, starts) -> tuple[set[int], set[int]]:
    """(cells reachable keeping ``norm`` out of its trap, cells whose entry breaks it)."""
    product = build_product(spec, norm)
    g = product.pomdp
    nF = product.num_frontiers
    breaking: set[int] = set()

    def successors(state: tuple[int, int]) -> list[tuple[int, int]]:
        s, q = state
        out = []
        for a in range(g.num_actions):
            for t in g.transition(s, a):
                q2 = int(product.next_z[q * nF + product.full, t]) // nF
                if q2 in norm.trap:
                    breaking.add(t)
                else:
                    out.append((t, q2))
        out.extend((s, q2) for q2 in norm.epsilon[q] if q2 not in norm.trap)
        return out

    seen = reachable([(s, norm.initial) for s in starts], successors)
    return {s for s, _ in seen}, breaking


_OPERATORS = {"F", "G", "X", "U", "R", "W", "M", "true", "false", "xor"}


def _props(text: str, aps) -> list[str]:
    """The automaton's propositions that occur in ``text``, in the automaton's order."""
    words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", text)) - _OPERATORS
    return [ap for ap in aps if ap in words]


def _labels(spec: Spec, product: Product, cells, among) -> list[str]:
    g = product.pomdp
    found = {x for s in cells for x in spec.labels_of(g.cells[s]) if x in among}
    return sorted(found)


def diagnose(spec: Spec, product: Product, starts, satisfiable: Callable[[Product], float],
             translate: Translator | None = None) -> Diagnosis:
    """Why no run from ``starts`` satisfies ``task & hard``: a one-line reason and the norm it blames.

    ``satisfiable(product)`` returns the maximal satisfaction probability from
    the starts; ``translate`` compiles a formula text (the package's
    translator when None).
    """
    translate = translate or translator()
    task = spec.task.text
    if spec.automaton is not None:  # an imported task: conjoined with each norm as the spec is
        from ethiplan.automata.hoa_read import conjoin, load_hoa  # noqa: PLC0415

        task_aut = load_hoa(spec.automaton, spec.label_names)
        task_props = list(task_aut.aps)

        def with_norm(h: str) -> LDGBA:
            return conjoin(task_aut, translate(h))
    else:
        task_aut = translate(task)
        task_props = _props(task, task_aut.aps)

        def with_norm(h: str) -> LDGBA:
            return translate(f"({task}) & ({h})")
    task_product = build_product(spec, task_aut)
    if satisfiable(task_product) <= 0:
        reach = _cells_reachable(product, starts)
        needed = task_props
        present = set(_labels(spec, product, reach, needed))
        missing = [ap for ap in needed if ap not in present]
        if missing:
            return Diagnosis(f"no run satisfies the task {task}: no path from the start reaches "
                             f"{' or '.join(missing)}", None)
        return Diagnosis(f"no run satisfies the task {task} on this map, even without the hard norms", None)
    culprit = None
    for h in spec.hard:
        if satisfiable(build_product(spec, with_norm(h.text))) <= 0:
            culprit = h.text
            break
    if culprit is None:
        norms = ", ".join(h.text for h in spec.hard)
        return Diagnosis(f"no run satisfies the task while obeying all of {norms} together "
                         f"(each one alone can be obeyed)", spec.hard[0].text)
    if product.pomdp.slip > 0:
        still = replace(spec, motion=Motion(0.0))
        if satisfiable(build_product(still, product.ldgba)) > 0:
            text = (f"no run satisfies the task while obeying {culprit} with motion slip "
                    f"{product.pomdp.slip:g}: the agent keeps slipping and, over an endless run, "
                    f"breaks it with probability 1 (with deterministic motion the spec is feasible)")
            prohibited = prohibition_of(culprit)
            if prohibited:
                # A hard norm must hold almost surely; a soft one is avoided as far as the task allows.
                text += (f"; to stay away from {prohibited} as far as slipping allows, make it a "
                         f"soft norm: soft {prohibited} -1")
            return Diagnosis(text, culprit)
    norm = translate(culprit)
    safe, breaking = _safe_region(spec, norm, starts)
    needed = task_props
    present = set(_labels(spec, product, safe, needed))
    missing = [ap for ap in needed if ap not in present]
    blockers = _labels(spec, product, breaking, norm.aps)
    how = f"enters {' or '.join(blockers)}" if blockers else f"breaks {culprit}"
    if missing:
        return Diagnosis(f"no run satisfies the task while obeying {culprit}: every path from the start "
                         f"to {' and '.join(missing)} {how}", culprit)
    return Diagnosis(f"no run satisfies the task while obeying {culprit}: the labels the task needs "
                     f"can be reached, but every run that keeps meeting the task {how}", culprit)
