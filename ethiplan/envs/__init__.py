"""Environments over the product POMDP (:mod:`ethiplan.product`).

* :mod:`ethiplan.envs.batched`: N copies stepped as arrays (the learner's env).
* :mod:`ethiplan.envs.gym_env`: ``ethiplan/Product-v0`` (imports gymnasium).
* :mod:`ethiplan.envs.rng`: the counter-based random numbers both share.
"""
