"""Fixtures shared by the test modules; shared plain functions and paths live in tests/helpers.py."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty build cache of this test's own, built at one level in the foreground.

    The tiered default would start background builds that outlive the test; ``quick`` is the
    level every first use builds, so the test sees what a first run sees.
    """
    cache = tmp_path / "cache"
    monkeypatch.setenv("CABLESUS_CACHE_DIR", str(cache))
    monkeypatch.setenv("CABLESUS_BUILD", "quick")
    return cache
