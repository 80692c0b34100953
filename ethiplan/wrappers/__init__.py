"""LTL tasks and norms on any Gymnasium env: the :class:`NormProduct` wrapper and labelers.

Importing this package imports gymnasium and registers ``ethiplan/NormProduct-v0``
(``gymnasium.make("ethiplan.wrappers:ethiplan/NormProduct-v0", env_id=..., labeler=...,
task=...)`` imports and registers in one go). It never imports MiniGrid or
Stable-Baselines3: the labelers read envs through their attributes.
"""

from ethiplan.wrappers.labelers import (
    MapLabeler,
    MiniGridLabeler,
    TableLabeler,
    TaxiLabeler,
    frozen_lake_labeler,
    minigrid_labeler,
    taxi_decode,
    taxi_labeler,
)
from ethiplan.wrappers.norm_product import (
    ENV_ID,
    NormProduct,
    NormSpecError,
    compile_norms,
    make_norm_product,
    norm_formula,
    register,
)

register()

__all__ = [
    "ENV_ID",
    "MapLabeler",
    "MiniGridLabeler",
    "NormProduct",
    "NormSpecError",
    "TableLabeler",
    "TaxiLabeler",
    "compile_norms",
    "frozen_lake_labeler",
    "make_norm_product",
    "minigrid_labeler",
    "norm_formula",
    "register",
    "taxi_decode",
    "taxi_labeler",
]
