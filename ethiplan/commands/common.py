"""What every command shares: consoles and the way errors end a command.

The exit codes of every command (the README's table):

* 0: done, and the result passed its check;
* 1: the result fails its check (``check``: a spec is invalid or infeasible;
  ``ltl``: a formula does not translate; ``eval``: the policy does not do the task);
* 2: bad usage or bad input (an unknown flag or a bad value, a file that is
  missing, unreadable or corrupt, a run folder that does not match or is being
  written by another process, a missing optional dependency), the default of :func:`fail`;
* 130: ``train`` interrupted by a second Ctrl-C.
"""

from __future__ import annotations

from typing import NoReturn

import typer
from rich.console import Console

from ethiplan.errors import EthiplanError

stdout = Console(highlight=False)
stderr = Console(stderr=True, highlight=False)


EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def fail(err: EthiplanError | str, code: int = EXIT_BAD_INPUT) -> NoReturn:
    """Print a user-facing error to stderr (no traceback) and exit with ``code``."""
    stderr.print(str(err), markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code=code)


def audit_words(audit: dict | None) -> str:
    """The audit of the saved policy, in words (nothing without one)."""
    if not audit:
        return ""
    return (f"; audited on {int(audit['episodes'])} fresh full-length episodes (seed {audit['seed']}): satisfies "
            f"the task {float(audit['satisfaction_rate']):.0%}, violations {audit['violations']}")
