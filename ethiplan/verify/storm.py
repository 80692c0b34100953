"""The product MDP in Storm's explicit DRN format, for cross-checking with Storm.

``dumps_drn`` writes an :class:`~ethiplan.verify.mdp.ExplicitMDP` as Storm's
direct-encoding format (``@type: MDP``, one ``state`` block per state, one
``action`` block per choice, successors ``id : probability`` with the
probabilities as exact fractions). The reward model ``r`` carries each
choice's expected one-step reward ``sum_s' T(s, a, s') R(s, a, s')``, which
gives the same expected discounted total as the per-transition rewards.
State labels mark the initial state (``init``) and any masks given (e.g.
``accept``: the states of accepting end components, so that
``Pmax=? [F "accept"]`` is the maximal satisfaction probability and
``R{"r"}max=? [ Cdiscount=0.95 ]`` the optimal discounted value).

Nothing here imports stormpy; the tests do (``tests/test_storm.py``).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from ethiplan.verify.mdp import STOP, ExplicitMDP


def _number(x: Fraction | float) -> str:
    if isinstance(x, Fraction):
        return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"
    return repr(float(x))


def dumps_drn(
    mdp: ExplicitMDP,
    initial: int,
    labels: dict[str, np.ndarray] | None = None,
    rewards: bool = True,
    comment: str = "",
) -> str:
    """The DRN text of ``mdp`` with ``initial`` as the initial state."""
    labels = labels or {}
    for name in labels:
        if not name.isidentifier() or name == "init":
            raise ValueError(f"bad DRN label name {name!r}")
    out = []
    if comment:
        out += [f"// {line}" for line in comment.splitlines()]
    out += ["@type: MDP", "@parameters", ""]
    if rewards:
        out += ["@reward_models", "r"]
    out += ["@nr_states", str(mdp.num_states), "@nr_choices", str(mdp.num_choices), "@model"]
    for x in range(mdp.num_states):
        names = (["init"] if x == initial else []) + [k for k, m in labels.items() if m[x]]
        head = f"state {x}" + (" [0]" if rewards else "") + "".join(f" {k}" for k in names)
        out.append(head)
        for c in mdp.choices(x):
            a = int(mdp.choice_action[c])
            name = "stop" if a == STOP else str(a)
            ts = list(mdp.transitions(c))
            if rewards:
                exp = sum((mdp.exact_prob(t) * Fraction(float(mdp.reward[t])) for t in ts),
                          Fraction(0))
                out.append(f"\taction {name} [{repr(float(exp))}]")
            else:
                out.append(f"\taction {name}")
            for t in ts:
                out.append(f"\t\t{int(mdp.succ[t])} : {_number(mdp.exact_prob(t))}")
    return "\n".join(out) + "\n"
