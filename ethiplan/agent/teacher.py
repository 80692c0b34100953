"""A privileged teacher for training: the exact optimum's value (shaping) and actions (a margin loss).

With ``teacher`` on, each replayed reward adds the potential-based shaping term
``gamma * V(s') - V(s)`` (Ng, Harada and Russell, 1999), where ``V`` is the
exact optimal discounted value of the fully observable product state (cell,
automaton state and frontier) from :func:`ethiplan.verify.analyse`, the same
model check as ``ethiplan check``. A shaping term of this form changes every
return from a start by ``-V(s0)`` only, so it leaves the best policy of the
agent's histories unchanged; what it changes is how far a reward must travel:
under it the optimal actions are worth about 0 and every other action less, step
by step, so a long route around a penalty is learnt as a chain of one-step
choices. The potential of the automaton's trap is 0: with the absorbing trap's
target (``absorbing_trap``) the shaped return of an episode that breaks a hard
norm is its plain return less ``V(s0)``, as for every other episode.

With ``teacher_margin`` the teacher also names the exact optimum's action in
the state of every step collected (:meth:`Teacher.actions`): the learner's
update adds the large-margin loss of DQfD (Hester et al. 2018),
``max_a [Q(h, a) + m [a != a*]] - Q(h, a*)``, on the agent's own histories
``h``, so the greedy policy is pulled towards the optimum's action on the
states its own behaviour visits (the states DAgger labels, Ross et al. 2011).
Where a history fits several states the targets disagree, and the loss settles
on the action most of them share: what the best policy of histories can do.

The teacher reads the hidden state, which the agent never sees (its inputs stay
the observation and label histories), and it is not the paper's method: it is
an upper reference for the learner, and a diagnostic of whether a failure lies
in reaching the rewards (the shaping fixes that) or in representing the policy
from histories (the margin loss tells: it is told the optimum's actions). Only
training sees it (the replay and the update): ``metrics.csv`` and every
evaluation report the task's rewards alone.
"""

from __future__ import annotations

import numpy as np

from ethiplan.errors import EthiplanError


class Teacher:
    """The shaping potential ``phi[z, cell]`` of a spec's product, the shaping terms of steps, and the
    optimum's actions."""

    def __init__(self, spec, product, gamma: float) -> None:
        from ethiplan.compile import compiled_with

        # The evaluation's reference reads the same analysis: the model check runs once per run.
        analysis = compiled_with(spec, product).analysis_at(gamma)
        if analysis.solution is None:
            raise EthiplanError(f"teacher: the spec has no optimum to teach ({analysis.reason or 'infeasible'})")
        n = product.num_cells
        value = np.asarray(analysis.solution.value, dtype=np.float64)[:product.num_z * n]
        phi = np.where(np.isfinite(value), value, 0.0).reshape(product.num_z, n)
        phi[np.asarray(product.trap_z, dtype=bool)] = 0.0
        self.phi = phi
        self.gamma = float(gamma)
        from ethiplan.verify.policy import OptimalPolicy

        self.optimum = OptimalPolicy(analysis)
        self.num_frontiers = product.num_frontiers

    def shaping(self, z: np.ndarray, cell: np.ndarray, next_z: np.ndarray, next_cell: np.ndarray) -> np.ndarray:
        """``gamma * phi(next) - phi(now)`` of N steps ``(N,)``."""
        return self.gamma * self.phi[next_z, next_cell] - self.phi[z, cell]

    def actions(self, z: np.ndarray, cell: np.ndarray) -> np.ndarray:
        """The optimum's action in N product states ``(N,)`` (``z = q * num_frontiers + frontier``);
        -1 where it plays none (the trap)."""
        from ethiplan.verify.mdp import STOP

        z = np.asarray(z, dtype=np.int64)
        a = self.optimum.choices(z // self.num_frontiers, z % self.num_frontiers, np.asarray(cell, dtype=np.int64))
        return np.where(a == STOP, -1, a).astype(np.int64)
