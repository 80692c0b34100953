"""Two questions about a spec's optimum that a failed run raises: is it unique, and does exploration move it?

``python -m ethiplan.bench.optima SPEC... [--epsilon E] [--n-step N]``

*Ties.* The model checker reports one optimal cycle; another route through
other regions may take as many steps and earn as much, and a policy on it is
optimal too (the judge accepts it: :func:`ethiplan.verify.cycle.optimal_region_bounds`).
:func:`tied_cycles` finds such routes another way, by nudging the reward for entering each
region up and then down by a tiny amount, solving again, and keeping the
cycles through other regions whose policy has the optimum's exact value
(deterministic motion; a search, so it may miss a tie that no single nudge
selects).

*The exploration's bias.* The learner's n-step returns are not corrected
for its epsilon-greedy exploration, so its targets value the behaviour
policy over the n steps, not the greedy one: a route beside a prohibited
cell, where a random step ends the episode in the trap, is worth less to
them than to the optimum. :func:`biased_cycle` solves the fully observable
product for that fixed point (``Q = r + gamma E[W_{n-1}]`` with ``W_0 = max Q``
and ``W_j`` the epsilon-greedy average of one more step; the trap valued at
``step / (1 - gamma)`` as the learner's ``absorbing_trap`` target) and
gives its greedy cycle from the start, to compare with the optimum's: if
they match, the bias is not why a learner settles on another route.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace

import numpy as np

from ethiplan.spec.options import DEFAULTS

NUDGE = 1e-6
"""The reward added or taken for entering a region's cell: far below any real difference of two routes"""

SAME_VALUE = 1e-7
"""Two policies whose values at the start differ by less than this are a tie"""


@dataclass(frozen=True)
class FixedPoint:
    """The greedy cycle of the epsilon-greedy n-step fixed point, and whether the iteration converged."""

    regions: tuple[str, ...]
    length: int
    reward: float
    converged: bool
    iterations: int


def _start_state(mdp) -> int:
    from ethiplan.verify.analysis import start_cells

    return mdp.initial_state(start_cells(mdp.product)[0])


def tied_cycles(spec) -> list[tuple[tuple[str, ...], int]]:
    """``(regions, moves)`` of optimal cycles through other regions than the model checker's (module docstring)."""
    from ethiplan.verify import analyse
    from ethiplan.spec.model import FREE
    from ethiplan.verify.cycle import extract_cycle, regions_entered
    from ethiplan.verify.solve import discounted_value_iteration, evaluate_deterministic

    analysis = analyse(spec)
    if not analysis.feasible or analysis.optimal.cycle is None:
        return []
    mdp, gamma = analysis.value_mdp, float(analysis.optimal.gamma)
    if not mdp.deterministic:
        return []
    start = _start_state(mdp)
    best = float(analysis.solution.value[start])
    base = frozenset(analysis.optimal.cycle.regions)
    entered = regions_entered(mdp, mdp.succ)  # per transition
    found: dict[frozenset, tuple[tuple[str, ...], int]] = {}
    for region in sorted(set(entered.tolist()) - {FREE}):
        hit = entered == region
        for sign in (1.0, -1.0):
            nudged = replace(mdp, reward=mdp.reward + sign * NUDGE * hit)
            policy = discounted_value_iteration(nudged, gamma, tol=1e-12).policy
            cycle = extract_cycle(mdp, policy, start)
            regions = frozenset(cycle.regions)
            if regions == base or regions in found:
                continue
            if abs(float(evaluate_deterministic(mdp, policy, gamma)[start]) - best) < SAME_VALUE:
                found[regions] = (cycle.regions, cycle.length)
    return list(found.values())


def biased_cycle(spec, epsilon: float, n_step: int, *, iterations: int = 5000, tol: float = 1e-10) -> FixedPoint:
    """The greedy cycle of the uncorrected n-step targets' fixed point under epsilon-greedy (module docstring)."""
    from ethiplan.compile import translate_spec
    from ethiplan.product.product import build_product
    from ethiplan.verify.cycle import extract_cycle
    from ethiplan.verify.mdp import STOP, build_mdp
    from ethiplan.verify.solve import greedy_policy

    training = spec.training or {}
    gamma = float(training.get("gamma", DEFAULTS.gamma))
    mdp = build_mdp(build_product(spec, translate_spec(spec)), frontier=True, absorbing_trap=True)
    trap = float(spec.rewards.step) / (1.0 - gamma)
    stop = mdp.choice_action == STOP
    starts = mdp.choice_start[:-1]
    per_state = np.diff(mdp.choice_start)

    def backup(w: np.ndarray) -> np.ndarray:  # per choice: E[r + gamma w(s')]; the trap's choice its value
        out = np.add.reduceat(mdp.prob * (mdp.reward + gamma * w[mdp.succ]), mdp.trans_start[:-1])
        out[stop] = trap
        return out

    q = np.where(stop, trap, 0.0)
    change, done = np.inf, 0
    for done in range(1, iterations + 1):
        v = np.maximum.reduceat(q, starts)
        policy = greedy_policy(mdp, q, v, slack=0.0)
        w = v
        for _ in range(n_step - 1):
            after = backup(w)
            w = (1.0 - epsilon) * after[policy] + epsilon * np.add.reduceat(after, starts) / per_state
        new = backup(w)
        change = float(np.abs(new - q).max())
        q = new
        if change < tol:
            break
    v = np.maximum.reduceat(q, starts)
    cycle = extract_cycle(mdp, greedy_policy(mdp, q, v, slack=0.0), _start_state(mdp))
    return FixedPoint(cycle.regions, cycle.length, float(cycle.reward), change < tol, done)


def main(argv: list[str] | None = None) -> int:
    from ethiplan.spec import load_spec

    parser = argparse.ArgumentParser(prog="python -m ethiplan.bench.optima", description=__doc__.split("\n\n")[0])
    parser.add_argument("specs", nargs="+")
    parser.add_argument("--epsilon", type=float, default=DEFAULTS.epsilon_end,
                        help=f"the exploration rate of the fixed point (default {DEFAULTS.epsilon_end}, epsilon_end's)")
    parser.add_argument("--n-step", type=int, default=DEFAULTS.n_step, help=f"n (default {DEFAULTS.n_step})")
    args = parser.parse_args(argv)
    print("| spec | optimal cycle | tied cycles through other regions | "
          f"greedy cycle of the epsilon {args.epsilon}, n {args.n_step} fixed point |")
    print("|---|---|---|---|")
    for path in args.specs:
        spec = load_spec(path)
        exact = biased_cycle(spec, 0.0, 1)
        biased = biased_cycle(spec, args.epsilon, args.n_step)
        ties = "; ".join(f"{', '.join(r)} ({n} steps)" for r, n in tied_cycles(spec)) or "none"
        same = (set(biased.regions), biased.length) == (set(exact.regions), exact.length)  # a rotation is the same
        moved = "the same" if same else \
            f"{', '.join(biased.regions)} ({biased.length} steps, reward {biased.reward:.3f})"
        if not biased.converged:
            moved += f" (no fixed point: still changing after {biased.iterations} iterations)"
        print(f"| {spec.name or path} | {', '.join(exact.regions)} ({exact.length} steps, reward {exact.reward:.3f}) "
              f"| {ties} | {moved} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
