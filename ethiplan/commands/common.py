"""What every command shares: consoles and the way errors end a command."""

from __future__ import annotations

from typing import NoReturn

import typer
from rich.console import Console

from ethiplan.errors import EthiplanError

stdout = Console(highlight=False)
stderr = Console(stderr=True, highlight=False)


def fail(err: EthiplanError | str, code: int = 1) -> NoReturn:
    """Print a user-facing error to stderr (no traceback) and exit with ``code``."""
    stderr.print(str(err), markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code=code)
