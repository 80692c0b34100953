"""A fresh venv with only ``pip install .`` (no extras) checks specs without torch or gymnasium."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT


@pytest.mark.slow
def test_plain_install_checks_specs_without_torch(tmp_path: Path) -> None:
    # A copy of the tracked files, so the build leaves nothing in the work tree.
    src = tmp_path / "src"
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(src)], check=True, capture_output=True)
    listed = subprocess.run([str(py), "-m", "pip", "list"], capture_output=True, text=True, check=True).stdout.lower()
    assert "torch" not in listed and "gymnasium" not in listed
    specs = sorted(str(p) for p in (src / "specs").glob("*.eth"))
    probe = ("import sys\nfrom ethiplan.cli import app\n"
             "try:\n    app(['check', '--format', 'github', *sys.argv[1:]])\nexcept SystemExit as e:\n    code = e.code\n"
             "bad = [m for m in ('torch', 'gymnasium') if m in sys.modules]\n"
             "print('imported:', bad)\nsys.exit(code or (3 if bad else 0))\n")
    res = subprocess.run([str(py), "-c", probe, *specs], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"ethiplan check: {len(specs)} of {len(specs)} specs ok" in res.stdout and "imported: []" in res.stdout
    res = subprocess.run([str(venv / "bin" / "ethiplan"), "train", specs[0]], capture_output=True, text=True)
    assert res.returncode == 2 and "pip install 'ethiplan[train]'" in res.stderr
