"""ethiplan: motion planning under ethical constraints.

The data flows one way: spec text -> ``Spec`` -> LTL formula -> LDGBA ->
product POMDP -> environment -> learner -> run folder -> eval / render.
Heavy dependencies (torch, gymnasium) are imported only where they are used,
so ``ethiplan --help`` and ``ethiplan check`` start quickly.
"""

__version__ = "0.1.0"


def make_env(spec, **kwargs):
    """The product POMDP of ``spec`` as a ``gymnasium.Env`` (``ethiplan/Product-v0``).

    Keyword arguments go to :class:`ethiplan.envs.gym_env.ProductEnv` (``ldgba``,
    ``render_mode``, ``random_start``, ``end_on_violation``, ``steps``, ``product``).
    gymnasium is imported here, not when ``ethiplan`` is.
    """
    from ethiplan.envs.gym_env import ProductEnv  # noqa: PLC0415 (keeps gymnasium lazy)

    return ProductEnv(spec, **kwargs)
