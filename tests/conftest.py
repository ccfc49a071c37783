"""Shared test fixtures. Real logs are read from ../shared/logs (never copied into the repo)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_LOGS = REPO_ROOT.parent / "shared" / "logs"


@pytest.fixture
def shared_logs() -> Path:
    if not SHARED_LOGS.is_dir():
        pytest.skip(f"real logs not found at {SHARED_LOGS}")
    return SHARED_LOGS
