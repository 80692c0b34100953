"""Conditional obligations that the optimum triggers although it could avoid them.

In one frontier over every acceptance set (``rewards { frontier all }``, eq. (6)
as written) the product pays ``R_acc`` once for every move
that hits the accepting frontier (``docs/product.md``). A conditional
obligation ``G (x -> phi)`` brings its own acceptance set, marked on every
move while nothing is owed. On a route that never enters ``x`` that set is hit
on the same moves as the task's sets and paid together with them; a route that
steps on ``x`` completes a round while the set is unmarked, the frontier's
reset puts it back, and the move that discharges the obligation is paid on its
own. So the exact optimum may enter ``x`` on purpose, to be paid for leaving
the obligation behind: the paper's reward read literally, and rarely what the
spec's author meant. The default ``frontier task`` pays nothing for the
norms' sets and ends a round only once they are hit after the task's, so there
no route is paid more per round for owing an obligation, and nothing is found.

:func:`triggered_obligations` finds where that happens: for each hard norm
``G (x -> ...)`` whose trigger ``x`` holds on a cell of the optimal cycle, it
model-checks the spec with ``G !x`` added. When that spec is feasible, its
optimum completes rounds, and the optimal cycle is paid more acceptance
rewards per round than that one, the trigger was avoidable and part
of the optimum's value comes from it: both cycles, their payments and steps per
round and both values are reported (``ethiplan check`` prints them as a
warning). Whether the trigger is a detour taken for the payment or on the
shorter way anyway, the steps per round tell; the report says which cycles,
not why.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ethiplan.ltl.formula import IMPLIES, always_operand
from ethiplan.ltl.parse import parse_ltl
from ethiplan.product.product import Product
from ethiplan.spec.model import LtlText, Spec
from ethiplan.verify.analysis import Analysis, analyse
from ethiplan.verify.cycle import Cycle


@dataclass(frozen=True)
class TriggeredObligation:
    """A hard norm ``G (trigger -> ...)`` the optimal cycle triggers, and the best route that does not."""

    norm: str
    trigger: str
    value: float
    """The optimal value of the spec (from its start)."""
    avoiding_value: float
    """The optimal value of the spec with ``G !trigger`` added."""
    avoiding_cycle: Cycle
    payments: float
    """Acceptance rewards per round on the optimal cycle."""
    avoiding_payments: float
    """Acceptance rewards per round on the optimal cycle that avoids the trigger."""
    steps: float
    """Steps per round on the optimal cycle."""

    def message(self) -> str:
        loss = (self.value - self.avoiding_value) / abs(self.value) if self.value else 0.0
        other = self.avoiding_cycle
        return (f"the optimal cycle enters {self.trigger}, triggering the hard norm {self.norm}: it is paid "
                f"{self.payments:g} acceptance rewards per round, in {self.steps:g} steps per round; the best "
                f"cycle that never enters {self.trigger} ({other.length} steps through {', '.join(other.regions)}) "
                f"is paid {self.avoiding_payments:g} per round, in {other.length / other.rounds:g} steps, and is "
                f"worth {self.avoiding_value:.6g} against {self.value:.6g} ({loss:.1%} less). One frontier "
                "over every set (frontier all) pays the obligation's acceptance set on its own when a round "
                "ends while it is owed (docs/product.md), so part of the optimum's value comes from triggering "
                f"it; `frontier task` (the default) pays nothing for it, `hard G !{self.trigger}` forbids it")


def obligation_trigger(text: str) -> str | None:
    """The proposition ``x`` of a norm written ``G (x -> ...)``, else None."""
    return always_operand(parse_ltl(text), IMPLIES)


def payments_per_round(product: Product, cycle: Cycle) -> float | None:
    """The acceptance rewards per round of a deterministic cycle (None under slip or without rounds).

    A cycle's reward is its acceptance rewards plus the soft norms' rewards of the
    cells it enters (the grid's own ``soft`` table) plus one step cost per move
    (the cycle has no epsilon-actions).
    """
    g = product.pomdp
    rewards = g.spec.rewards
    if not cycle.deterministic or cycle.rounds == 0 or rewards.accept == 0:
        return None
    soft_total = sum(float(g.soft[g.index[cell]]) for cell in cycle.cells)
    accepted = (cycle.reward - soft_total - rewards.step * cycle.length) / rewards.accept
    return round(accepted) / cycle.rounds


def triggered_obligations(spec: Spec, analysis: Analysis, product: Product) -> list[TriggeredObligation]:
    """The hard norms ``G (x -> ...)`` that the optimal cycle triggers although it need not.

    ``analysis`` is :func:`~ethiplan.verify.analysis.analyse` of ``spec``, ``product``
    its product (the spec with ``G !x`` has the same grid and rewards). The spec
    with ``G !x`` is translated as any spec is (an imported task automaton is
    conjoined with its hard norms, the new one among them).
    """
    optimal = analysis.optimal
    if not analysis.feasible or optimal is None or optimal.cycle is None:
        return []
    if product.fresh != product.full:
        # The norms' sets close rounds after the task's (frontier task): owing pays nothing, no model check needed.
        return []
    out = []
    for norm in spec.hard:
        trigger = obligation_trigger(norm.text)
        if trigger is None or not any(trigger in spec.labels_of(cell) for cell in optimal.cycle.cells):
            continue
        avoiding = replace(spec, hard=(*spec.hard, LtlText(f"G !{trigger}")))
        other = analyse(avoiding, gamma=optimal.gamma)
        if not other.feasible or other.optimal is None or other.optimal.cycle is None:
            continue
        paid, paid_avoiding = payments_per_round(product, optimal.cycle), payments_per_round(product, other.optimal.cycle)
        if paid is None or paid_avoiding is None or paid <= paid_avoiding:
            continue  # no round without the trigger, or the trigger is only on the way
        out.append(TriggeredObligation(norm.text, trigger, optimal.value, other.optimal.value,
                                       other.optimal.cycle, paid, paid_avoiding,
                                       optimal.cycle.length / optimal.cycle.rounds))
    return out
