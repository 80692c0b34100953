"""The optimal policy of the fully observable product, as a rollout policy.

:class:`OptimalPolicy` reads the true cell, the LDGBA state and the frontier
from the env's info (the model-checking optimum, an upper bound for the
POMDP) and plays the choice of :func:`ethiplan.verify.analyse`'s solution; with
deterministic motion its run is the optimal lasso. It implements the
:class:`~ethiplan.envs.rollout.Policy` protocol.
"""

from __future__ import annotations

import numpy as np

from ethiplan.errors import EthiplanError
from ethiplan.verify.mdp import STOP


class OptimalPolicy:
    """Greedy in the exact optimum: one table lookup per copy and step.

    Where the optimum's choice is ``STOP`` (the absorbing trap of the value
    MDP), the first valid action is played.
    """

    def __init__(self, analysis) -> None:
        if analysis.optimal is None or analysis.solution is None:
            raise EthiplanError(f"no optimal policy: {analysis.reason or 'the spec is infeasible'}")
        mdp = analysis.value_mdp
        self.num_cells = mdp.num_cells
        self.frontier = bool(mdp.frontier)
        self.num_frontiers = mdp.product.num_frontiers
        # The action of every state number x of the value MDP (see ExplicitMDP.state).
        self.table = mdp.choice_action[np.asarray(analysis.solution.policy, dtype=np.int64)]
        self._copies = 0

    def reset(self, obs: dict, info: dict) -> None:
        self._copies = len(info["cell"])

    def state_key(self) -> np.ndarray:
        """Nothing beyond the env's state: the choice is a function of (cell, q, frontier)."""
        return np.zeros((self._copies, 0), dtype=np.int64)

    def choices(self, q: np.ndarray, frontier: np.ndarray, cell: np.ndarray) -> np.ndarray:
        """The optimum's action in each product state (``STOP`` where it plays none: the trap)."""
        block = q * self.num_frontiers + frontier if self.frontier else q
        return self.table[block * self.num_cells + cell]

    def act(self, obs: dict, info: dict) -> np.ndarray:
        a = self.choices(info["q"], info["frontier"], info["cell"])
        stop = a == STOP
        if stop.any():
            a = np.where(stop, np.argmax(info["action_mask"], axis=1), a)
        return a.astype(np.int64, copy=False)

    def observe(self, actions, obs, info, terminated, truncated) -> None:
        pass
