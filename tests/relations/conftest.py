"""Fixtures of the relation tests (the helpers live in ``relations_helpers.py``)."""

from __future__ import annotations

import pytest
from relations_helpers import FakeChatServer, tabletop_objects


@pytest.fixture
def tabletop():
    return tabletop_objects()


@pytest.fixture
def chat_server():
    srv = FakeChatServer()
    yield srv
    srv.close()
