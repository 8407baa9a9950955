"""Shared simulator fixtures (small images keep the suite fast)."""

from __future__ import annotations

import pytest

from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator


@pytest.fixture(scope="module")
def kitchen_sim():
    return BuiltinSimulator(BuiltinConfig(width=96, height=96), scene="FloorPlan1")


@pytest.fixture
def fresh_sim():
    def make(scene="FloorPlan1", **cfg):
        cfg.setdefault("width", 80)
        cfg.setdefault("height", 80)
        return BuiltinSimulator(BuiltinConfig(**cfg), scene=scene)

    return make
