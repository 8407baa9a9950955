"""Shared fixtures: the project's shared/ folder (paper, fixtures) lives beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

REPO = Path(__file__).resolve().parents[1]


def _shared_dir() -> Path:
    env = os.environ.get("DSG_SHARED_DIR")
    if env:
        return Path(env)
    return REPO.parent / "shared"


@pytest.fixture(autouse=True)
def _map_cache_in_tmp(tmp_path_factory, monkeypatch):
    """Each test gets its own empty walkthrough map cache (dsg_env.envs.map_cache), never the user's."""
    monkeypatch.setenv("DSG_CACHE_DIR", str(tmp_path_factory.mktemp("dsg-cache")))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return _shared_dir()


@pytest.fixture(scope="session")
def ai2thor_fixture_dir(shared_dir) -> Path:
    d = shared_dir / "fixtures" / "ai2thor"
    if not d.exists():
        pytest.skip(f"AI2-THOR fixtures not found at {d} (set DSG_SHARED_DIR)")
    return d
