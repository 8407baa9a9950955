"""Shared fixtures: the project's shared/ folder (paper, fixtures) lives beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
# Under pytest-xdist (``make test`` runs one worker per core) each worker gets its share of the cores for
# torch / numba / BLAS, so workers x threads never exceed the machine (set before those libraries load).
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    _threads = str(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_var, _threads)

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


@pytest.fixture
def fake_thor(ai2thor_fixture_dir, tmp_path, monkeypatch):
    """``ai2thor.controller.Controller`` replaced by :class:`tests.fake_thor.FakeController` (real
    ``ai2thor.server.Event`` objects from the recorded fixture) and a stand-in local build in a temporary
    ``~/.ai2thor/releases``, so the backend's offline preflight passes; yields the fake class."""
    pytest.importorskip("ai2thor.server")
    import ai2thor.controller

    from tests.fake_thor import FakeController, fixture_path

    monkeypatch.setattr(FakeController, "metadata_path", fixture_path(ai2thor_fixture_dir.parents[1]))
    monkeypatch.setattr(ai2thor.controller, "Controller", FakeController)
    (tmp_path / ".ai2thor" / "releases" / "thor-fake").mkdir(parents=True)
    monkeypatch.setenv("HOME", str(tmp_path))
    return FakeController
