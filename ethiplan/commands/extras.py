"""The optional extras a command needs: a missing one ends the command with the pip line.

``pip install ethiplan`` gives ``check``, ``ltl`` and ``render`` (without
``--run``); training and policies need ``ethiplan[train]`` (torch, gymnasium),
pictures ``ethiplan[plot]``, ONNX export ``ethiplan[onnx]``.
"""

from __future__ import annotations

import importlib.util

from ethiplan.commands.common import fail
from ethiplan.errors import MissingExtraError

EXIT_MISSING = 2


def require(command: str, extra: str, *modules: str) -> None:
    """Exit with code 2 and ``pip install 'ethiplan[extra]'`` unless every module can be imported.

    Looks the modules up without importing them (``importlib.util.find_spec``),
    so the check costs nothing when they are there.
    """
    for module in modules:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            fail(MissingExtraError(command, extra, module), EXIT_MISSING)
