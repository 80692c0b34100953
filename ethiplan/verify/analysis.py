"""Exact model checking of the fully observable product MDP (``ethiplan check``).

The paper says its policy meets the task and the hard norms "through model
checking"; this makes that concrete on the product MDP in which the agent
sees its cell (an upper bound for the POMDP):

* the maximal probability of satisfying ``task & hard``: the accepting
  maximal end components of the product (generalized Büchi with transition
  marks), then maximal reachability (:mod:`ethiplan.verify.solve`);
* an infeasible spec (probability 0) gets a reason naming the cause
  (:mod:`ethiplan.verify.diagnose`);
* the optimal discounted value (eq. 9) from the start and an optimal
  memoryful policy (memory = the LDGBA state and the accepting frontier) by
  value iteration to 1e-9, and the steady-state cycle it drives
  (:mod:`ethiplan.verify.cycle`);
* the product MDP in Storm's explicit DRN format (:mod:`ethiplan.verify.storm`).

Entry point: :func:`analyse`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ethiplan.automata.ldgba import LDGBA
from ethiplan.product.product import Product, build_product, translate_spec
from ethiplan.spec.model import Cell, Spec
from ethiplan.verify.cycle import Cycle, extract_cycle
from ethiplan.verify.mdp import ExplicitMDP, build_mdp, restrict
from ethiplan.verify.solve import (
    DiscountedSolution,
    accepting_states,
    discounted_value_iteration,
    max_reachability,
)

__all__ = ["Analysis", "Optimal", "analyse", "satisfaction", "satisfiable_cells"]


@dataclass(frozen=True, eq=False)
class Satisfaction:
    """Pmax(task & hard) in every state of the plain product MDP."""

    mdp: ExplicitMDP
    accepting: np.ndarray
    probability: np.ndarray

    def at_start(self, cell: int) -> float:
        return float(self.probability[self.mdp.initial_state(cell)])


def satisfaction(product: Product) -> Satisfaction:
    """The maximal satisfaction probability of every (cell, q) state."""
    mdp = build_mdp(product, frontier=False)
    target = accepting_states(mdp)
    return Satisfaction(mdp, target, max_reachability(mdp, target))


def preserving_choices(value_mdp: ExplicitMDP, sat: Satisfaction, slack: float = 1e-9) -> np.ndarray:
    """The choices of the frontier MDP that keep the maximal satisfaction probability.

    A choice keeps it if the expected Pmax of its successors is the state's
    Pmax (the frontier does not change Pmax, so the plain model's values are
    read through the cell and q). Restricting to these choices is the first
    half of the lexicographic objective: first satisfy ``task & hard`` with
    maximal probability, then maximise the reward. Without it, a step cost
    can make entering the trap (which ends the episode) the reward-optimal move.
    """
    n = value_mdp.num_cells
    plain = sat.mdp
    pm = sat.probability[value_mdp.q_of_states() * n + np.arange(value_mdp.num_states) % n]
    succ_pm = pm[value_mdp.succ]
    expected = np.add.reduceat(value_mdp.prob * succ_pm, value_mdp.trans_start[:-1])
    keep = expected >= pm[value_mdp.choice_state] - slack
    best = np.maximum.reduceat(expected, value_mdp.choice_start[:-1])
    keep |= expected >= best[value_mdp.choice_state] - 1e-15
    assert plain.num_cells == n
    return keep


def satisfiable_cells(product: Product, sat: Satisfaction | None = None) -> tuple[int, ...]:
    """The cells from which ``task & hard`` can be met with positive probability.

    An episode starting in cell s starts in product state (s, q0) (the start
    cell's label is not read, Definition 3).
    """
    sat = sat or satisfaction(product)
    n = product.num_cells
    p0 = sat.probability[product.ldgba.initial * n + np.arange(n)]
    return tuple(np.flatnonzero(p0 > 0).tolist())


def start_cells(product: Product, sat: Satisfaction | None = None) -> tuple[int, ...]:
    """The cells an analysis starts from: the spec's start cells, else those it can be met from, else every cell."""
    return product.start_cells or satisfiable_cells(product, sat) or tuple(range(product.num_cells))


@dataclass(frozen=True)
class Optimal:
    """The optimum of the fully observable product: its value and its cycle."""

    value: float
    cycle: Cycle | None
    gamma: float
    iterations: int
    unconstrained_value: float | None = None

    def to_dict(self) -> dict:
        return {
            "value": round(self.value, 12),
            "unconstrained_value": None if self.unconstrained_value is None
            else round(self.unconstrained_value, 12),
            "gamma": self.gamma,
            "cycle": self.cycle.to_dict() if self.cycle else None,
        }


@dataclass(frozen=True)
class Analysis:
    """What :func:`analyse` found (``to_dict`` is ``ethiplan check --json``'s part).

    ``value_mdp`` is the product MDP with the frontier restricted to the
    satisfaction-preserving choices (the one solved: ``solution.policy[x]``
    is a choice index into it, ``value_mdp.choice_action`` maps it to an env
    action, :data:`~ethiplan.verify.mdp.STOP` in an absorbing trap);
    ``sat`` holds the satisfaction probabilities of the plain product.
    """

    feasible: bool
    max_satisfaction_probability: float
    product_states: int
    start: tuple[Cell, ...]
    automaton: dict
    optimal: Optimal | None
    reason: str | None = None
    warnings: tuple[str, ...] = ()
    solution: DiscountedSolution | None = field(default=None, repr=False)
    value_mdp: ExplicitMDP | None = field(default=None, repr=False)
    sat: Satisfaction | None = field(default=None, repr=False)
    blames: str | None = None
    """The hard norm an infeasible spec's ``reason`` blames (its text); None where the task alone cannot be met."""

    def summary(self) -> list[str]:
        """Plain-text lines for a human-readable report (the CLI styles them)."""
        if not self.feasible:
            return [f"infeasible: {self.reason}"]
        p = self.max_satisfaction_probability
        lines = [f"feasible: task and hard norms hold with probability {p:.6g} at best "
                 f"({self.product_states} product states)"]
        opt = self.optimal
        if opt is not None:
            lines.append(f"optimal discounted value {opt.value:.6g} (gamma {opt.gamma:g})")
            c = opt.cycle
            if c is not None and c.ends == "cycle":
                through = ", ".join(c.regions) if c.regions else "no region"
                text = (f"optimal cycle: {c.length} step{'' if c.length == 1 else 's'} through {through}, "
                        f"reward {c.reward:.4g} per cycle")
                if not c.deterministic and c.expected_length is not None:
                    text += (f"; with slip {c.expected_length:.4g} steps and "
                             f"{c.expected_reward:.4g} reward per round on average")
                elif c.rounds > 1:
                    # ``ethiplan eval`` measures per round: say how the two units meet.
                    steps = f"{c.expected_length:.4g} step" + ("" if c.expected_length == 1 else "s")
                    text += (f"; {c.rounds} rounds of the task, {steps} and "
                             f"{c.expected_reward:.4g} reward per round")
                lines.append(text)
            elif c is not None:
                lines.append("the optimal run ends in the automaton's trap")
        lines += [f"warning: {w}" for w in self.warnings]
        return lines

    def infeasibility(self, spec: Spec):
        """The located :class:`~ethiplan.errors.SpecError` to report for an infeasible spec.

        It points at the hard norm the reason names (the first one when it
        names none of them), or at the task where the task alone cannot be met,
        and is what ``check`` prints and what ``train`` and ``eval`` refuse with.
        """
        reason = self.reason or "no run satisfies the task and the hard norms"
        if self.reason is None or self.blames is not None:
            named = [h for h in spec.hard if h.text == self.blames] or spec.hard[:1]
            if named:
                return spec.error(reason, named[0].span,
                                  "the task cannot be met while obeying the hard norms; the spec is not trained")
        return spec.error(reason, spec.task.span, "the task cannot be met on this map whatever the norms say; "
                                                  "the spec is not trained")

    def to_dict(self) -> dict:
        out = {
            "feasible": self.feasible,
            "max_satisfaction_probability": round(self.max_satisfaction_probability, 12),
            "automaton": self.automaton,
            "product_states": self.product_states,
            "start": [list(c) for c in self.start],
            "optimal": self.optimal.to_dict() if self.optimal else None,
        }
        if self.reason:
            out["reason"] = self.reason
        if self.warnings:
            out["warnings"] = list(self.warnings)
        return out


def analyse(
    spec: Spec,
    ldgba: LDGBA | None = None,
    *,
    gamma: float | None = None,
    end_on_violation: bool | None = None,
    tol: float = 1e-9,
    translate=None,
    product: Product | None = None,
) -> Analysis:
    """Model-check ``spec`` (see the module docstring).

    Args:
        spec: the spec.
        ldgba: the automaton of ``spec.formula_text()`` (translated when None).
        gamma: the discount (default ``spec.training["gamma"]``, else 0.95).
        end_on_violation: whether a trap state ends the run with value 0
            (default the spec's training option, else True), as in the env.
        tol: the value-iteration tolerance (sup-norm error of the value).
        translate: the LTL translator for the infeasibility diagnosis.
        product: ``build_product(spec, ldgba)`` when the caller has it (built when None).
    """
    training = spec.training or {}
    gamma = float(training.get("gamma", 0.95) if gamma is None else gamma)
    if end_on_violation is None:
        end_on_violation = bool(training.get("end_on_violation", True))
    ldgba = ldgba if ldgba is not None else translate_spec(spec)
    product = product if product is not None else build_product(spec, ldgba)
    sat = satisfaction(product)
    starts = start_cells(product, sat)
    probability = float(np.mean([sat.at_start(s) for s in starts]))
    automaton = {
        "states": ldgba.num_states,
        "acceptance_sets": ldgba.num_sets,
        "epsilon_jumps": ldgba.num_epsilon,
        "trap_states": len(ldgba.trap),
    }
    cells = tuple(product.pomdp.cells[s] for s in starts)
    value_mdp = build_mdp(product, frontier=True, absorbing_trap=end_on_violation)
    init = [value_mdp.initial_state(s) for s in starts]
    product_states = int(value_mdp.reachable(init).sum())
    if probability <= 0:
        from ethiplan.verify.diagnose import diagnose  # noqa: PLC0415

        def sat_of(p: Product) -> float:
            s = satisfaction(p)
            return max(s.at_start(x) for x in starts)

        diagnosis = diagnose(spec, product, starts, sat_of, translate)
        return Analysis(False, 0.0, product_states, cells, automaton, None, diagnosis.reason,
                        sat=sat, value_mdp=value_mdp, blames=diagnosis.norm)
    warnings = []
    if probability < 1 - 1e-9:
        warnings.append(
            f"the task and the hard norms can be met with probability {probability:.6g} at best "
            "(the motion's slip can force a violation)")
    free = discounted_value_iteration(value_mdp, gamma, tol=tol)
    free_value = float(np.mean([free.value[x] for x in init]))
    del free
    # the unrestricted model is not kept: on large maps the two are most of the memory
    lawful = restrict(value_mdp, preserving_choices(value_mdp, sat), consume=True)
    del value_mdp
    solution = discounted_value_iteration(lawful, gamma, tol=tol)
    value = float(np.mean([solution.value[x] for x in init]))
    cycle = extract_cycle(lawful, solution.policy, init[0])
    if free_value > value + 1e-9:
        warnings.append(
            f"breaking the task or the hard norms pays more (value {free_value:.6g} against "
            f"{value:.6g}): with these rewards the reward-optimal policy enters the automaton's "
            "trap; the optimum reported keeps the satisfaction probability maximal")
    if cycle.rounds == 0 and ldgba.num_sets > 0:
        warnings.append(_no_round_warning(spec, cycle))
    optimal = Optimal(value=value, cycle=cycle, gamma=gamma, iterations=solution.iterations,
                      unconstrained_value=free_value)
    return Analysis(True, probability, product_states, cells, automaton, optimal, None,
                    tuple(warnings), solution, lawful, sat)


def _no_round_warning(spec: Spec, cycle) -> str:
    """Why the optimal cycle completes no round: the soft rewards it collects instead, where it does."""
    text = "the optimal policy never completes a round of the accepting frontier: "
    farmed = [n for n in spec.soft if n.reward > 0 and any(n.label in spec.labels_of(c) for c in cycle.cells)]
    if not farmed:
        return text + "the acceptance reward does not outweigh the costs of reaching it"
    names = ", ".join(f"{n.label} ({n.reward:+g} a step into it)" for n in farmed)
    return (text + f"it collects the soft reward of {names} forever instead; a smaller soft reward or a "
            "larger acceptance reward (rewards { accept R }) makes completing rounds pay")
