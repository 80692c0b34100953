"""Shared test settings: a fixed terminal width so rich output is stable, fixed property-test examples, golden files.

Property tests draw the same examples on every run (Hypothesis's ``derandomize``), so a
run that passes here passes in CI with the same examples and the same time.
``HYPOTHESIS_PROFILE=explore`` draws fresh random examples for a local hunt.

Golden files (``tests/golden/``) never write themselves: a missing or changed
one fails the test. After an intended change, rewrite them with
``pytest --update-golden`` and review the diff before committing.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("fixed", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "fixed"))

os.environ.setdefault("COLUMNS", "100")
os.environ.setdefault("TERM", "dumb")

ROOT = Path(__file__).resolve().parent.parent
SPECS = ROOT / "specs"
GOLDEN = ROOT / "tests" / "golden"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--update-golden", action="store_true", help="rewrite the golden files in tests/golden/"
    )


@pytest.fixture
def update_golden(request: pytest.FixtureRequest) -> bool:
    return bool(request.config.getoption("--update-golden"))


@pytest.fixture
def check_golden(update_golden: bool):
    """``check_golden(name, text)``: assert ``text`` equals ``tests/golden/<name>``.

    With ``--update-golden`` the file is (re)written instead; without it a
    missing file is a failure, not a new golden.
    """

    def check(name: str, text: str) -> None:
        path = GOLDEN / name
        if update_golden:
            path.write_text(text)
            return
        assert path.exists(), f"missing golden file tests/golden/{name}: run pytest --update-golden, then review it"
        assert text == path.read_text(), f"{name} changed (rerun with --update-golden if intended)"

    return check
