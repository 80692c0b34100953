"""ethiplan: motion planning under ethical constraints.

The data flows one way: spec text -> ``Spec`` -> LTL formula -> LDGBA ->
product POMDP -> environment -> learner -> run folder -> eval / render.
Heavy dependencies (torch, gymnasium) are imported only where they are used,
so ``ethiplan --help`` and ``ethiplan check`` start quickly.
"""

from ethiplan.version import __version__  # noqa: F401 (the package's version)


def make_env(spec, **kwargs):
    """The product POMDP of ``spec`` as a ``gymnasium.Env`` (``ethiplan/Product-v0``).

    Keyword arguments go to :class:`ethiplan.envs.gym_env.ProductEnv` (``ldgba``,
    ``render_mode``, ``random_start``, ``end_on_violation``, ``steps``, ``product``).
    gymnasium is imported here, not when ``ethiplan`` is.
    """
    from ethiplan.envs.gym_env import ProductEnv  # noqa: PLC0415 (keeps gymnasium lazy)

    return ProductEnv(spec, **kwargs)


def train_env(make_env, options=None, **kwargs):
    """Train ethiplan's recurrent Q-learner on a wrapped Gymnasium env (``make_env()``: a ``NormProduct``).

    Returns a :class:`~ethiplan.gymtrain.EnvTrainResult`. Keyword arguments
    (``out``, ``satisfaction``, ``consecutive``, ``progress``, ``stop``) and the
    contract: :func:`ethiplan.gymtrain.train_env` and ``docs/wrappers.md``.
    torch and gymnasium are imported here, not when ``ethiplan`` is.
    """
    from ethiplan.gymtrain import train_env as run  # noqa: PLC0415 (keeps torch lazy)

    return run(make_env, options, **kwargs)


def load_env_policy(folder):
    """The saved policy of a :func:`train_env` run folder (:func:`ethiplan.gymtrain.load_env_policy`)."""
    from ethiplan.gymtrain import load_env_policy as load  # noqa: PLC0415 (keeps torch lazy)

    return load(folder)
