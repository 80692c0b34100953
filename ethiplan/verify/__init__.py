"""Exact model checking of the fully observable product MDP (``ethiplan check``).

* :mod:`ethiplan.verify.mdp`: the product as an explicit MDP;
* :mod:`ethiplan.verify.solve`: end components, maximal reachability, value iteration;
* :mod:`ethiplan.verify.cycle`: the steady-state cycle of an optimal policy;
* :mod:`ethiplan.verify.diagnose`: why an infeasible spec is infeasible;
* :mod:`ethiplan.verify.analysis`: :func:`analyse`, the entry point that ties them together;
* :mod:`ethiplan.verify.storm`: the MDP in Storm's DRN format (test oracle).
"""

from ethiplan.verify.analysis import Analysis, Optimal, analyse, satisfaction, satisfiable_cells

__all__ = ["Analysis", "Optimal", "analyse", "satisfaction", "satisfiable_cells"]
