"""A belief-support shield for the hard norms (``--shield``): safe while learning.

:func:`build_shield` turns a product (:mod:`ethiplan.product.product`) into a
finite graph over the belief supports the agent can be in and keeps the
actions that avoid the LDGBA's trap for sure (:mod:`ethiplan.shield.graph`);
:class:`ShieldedBatchedEnv` applies it to a batched env
(:mod:`ethiplan.shield.wrapper`); :func:`load_or_build` caches it in a run
folder (:mod:`ethiplan.shield.cache`). See ``docs/shield.md``.
"""

from ethiplan.shield.cache import load_or_build, load_shield, save_shield
from ethiplan.shield.graph import (
    MAX_SUPPORTS,
    Shield,
    ShieldError,
    ShieldTooLargeError,
    UnsafeStartError,
    build_shield,
    default_start_sets,
    reachable_under_shield,
)
from ethiplan.shield.wrapper import ShieldedBatchedEnv


__all__ = [
    "MAX_SUPPORTS", "Shield", "ShieldError", "ShieldTooLargeError", "ShieldedBatchedEnv", "UnsafeStartError",
    "build_shield", "default_start_sets", "load_or_build", "load_shield", "reachable_under_shield",
    "save_shield",
]
