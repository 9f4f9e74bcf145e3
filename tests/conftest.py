"""Shared test fixtures.  Test files are grouped by package: test_sim_*, test_ident_*, test_app_*."""
from __future__ import annotations

from pathlib import Path

import pytest

ARTIFACTS = Path(__file__).parent / "artifacts"


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """Where tests save screenshots and other artifacts (git-ignored)."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


def publish_screenshot(shot: Path, name: str) -> None:
    """Copy a test screenshot to docs/img/ for the README, only when ACV_UPDATE_SCREENSHOTS=1
    (a plain test run must not modify tracked files)."""
    import os
    import shutil
    if os.environ.get("ACV_UPDATE_SCREENSHOTS") == "1":
        dest = Path(__file__).resolve().parent.parent / "docs" / "img"
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, dest / name)
