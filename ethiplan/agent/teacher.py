"""A privileged teacher for training: reward shaping by the exact optimum's value.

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

The teacher reads the hidden state, which the agent never sees (its inputs stay
the observation and label histories), and it is not the paper's method: it is
an upper reference for the learner, and a diagnostic of whether a failure lies
in reaching the rewards (the teacher fixes that) or in representing the policy
from histories (it does not). Only the replay sees it: ``metrics.csv`` and
every evaluation report the task's rewards alone.
"""

from __future__ import annotations

import numpy as np

from ethiplan.errors import EthiplanError


class Teacher:
    """The shaping potential ``phi[z, cell]`` of a spec's product, and the shaping terms of steps."""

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

    def shaping(self, z: np.ndarray, cell: np.ndarray, next_z: np.ndarray, next_cell: np.ndarray) -> np.ndarray:
        """``gamma * phi(next) - phi(now)`` of N steps ``(N,)``."""
        return self.gamma * self.phi[next_z, next_cell] - self.phi[z, cell]
