"""Fixtures of the perception tests: a synthetic labelled frame and the shared text embedder."""

from __future__ import annotations

import pytest
from _perception_frames import make_frame

from dsg_env.geometry import Frame


@pytest.fixture
def frame() -> Frame:
    return make_frame()


@pytest.fixture(scope="session")
def embedder():
    from dsg_env.perception.text import get_text_embedder

    return get_text_embedder()
