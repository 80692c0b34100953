"""The CLI's shell: version, help, and a start-up that does not import torch."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

from ethiplan import __version__
from ethiplan.cli import app


def test_version() -> None:
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"ethiplan {__version__}"


def test_help_does_not_import_heavy_dependencies() -> None:
    code = (
        "import sys\n"
        "from ethiplan.cli import app\n"
        "try:\n    app(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in ('torch', 'gymnasium', 'matplotlib') if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "HEAVY []" in out.stdout, out.stdout
