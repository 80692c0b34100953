"""Environments over the product POMDP (:mod:`ethiplan.product`).

* :mod:`ethiplan.envs.batched`: N copies stepped as arrays, a ``gymnasium.vector.VectorEnv`` (the learner's env).
* :mod:`ethiplan.envs.gym_env`: ``ethiplan/Product-v0`` (imports gymnasium).
* :mod:`ethiplan.envs.rng`: the counter-based random numbers both share.
* :mod:`ethiplan.envs.rollout`: the one rollout loop for any policy.
"""
