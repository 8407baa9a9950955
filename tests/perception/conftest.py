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


@pytest.fixture(scope="session")
def rendered_frames():
    """Three 160x120 frames of the built-in kitchen (FloorPlan1), turning in place."""
    sim_mod = pytest.importorskip("dsg_env.sim.builtin.simulator")
    sim = sim_mod.BuiltinSimulator(sim_mod.BuiltinConfig(width=160, height=120))
    frames = [sim.reset("FloorPlan1", seed=0)]
    for action in ("RotateRight", "LookDown"):
        frames.append(sim.step(action=action).frame)
    return frames
