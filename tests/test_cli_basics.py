"""The CLI's shell: version, help, and a start-up (and every --help) that imports neither torch, gymnasium, ray nor matplotlib."""

from __future__ import annotations

import subprocess
import sys

import pytest
from typer.testing import CliRunner

from ethiplan import __version__
from ethiplan.cli import app


def test_version() -> None:
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"ethiplan {__version__}"


@pytest.mark.parametrize("command", ["", "check", "ltl", "train", "eval", "render", "plot"])
def test_help_does_not_import_heavy_dependencies(command: str) -> None:
    args = [a for a in (command, "--help") if a]
    code = (
        "import sys\n"
        "from ethiplan.cli import app\n"
        f"try:\n    app({args!r})\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in ('torch', 'gymnasium', 'ray', 'matplotlib') if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "HEAVY []" in out.stdout, out.stdout
