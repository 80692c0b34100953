"""The product POMDP of a spec: tables (grid, product), a batched numpy env, a Gymnasium env.

* :mod:`ethiplan.envs.grid`: the grid POMDP (Definition 1) as numpy tables.
* :mod:`ethiplan.envs.product`: the product with the LDGBA (Definition 3).
* :mod:`ethiplan.envs.batched`: N copies stepped as arrays (the learner's env).
* :mod:`ethiplan.envs.gym_env`: ``ethiplan/Product-v0`` (imports gymnasium).
"""
