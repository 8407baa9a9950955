"""The pose-keyed render cache never changes a frame: cache on and off give identical frames, also after a relocation."""

import numpy as np

from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

ACTIONS = ["RotateLeft", "RotateRight", "MoveAhead", "RotateLeft", "RotateRight", "LookDown", "LookUp"]


def _frames(cache: int):
    sim = BuiltinSimulator(BuiltinConfig(width=64, height=48, render_cache=cache))
    sim.reset("FloorPlan1", seed=0)
    out = []
    for k, a in enumerate(ACTIONS * 2):
        if k == len(ACTIONS):
            sim.relocate(n=2, seed=3)  # the scene changes: cached renders of the old layout must not come back
        out.append(sim.step(a).frame)
        out[-1].rgb[0, 0] = 255  # a caller writing into a returned frame must not poison the cache
    return sim, out


def test_cache_on_and_off_give_identical_frames():
    s_off, off = _frames(0)
    s_on, on = _frames(16)
    assert s_on.render_cache_hits > 0 and s_off.render_cache_hits == 0
    for a, b in zip(off, on, strict=True):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.instance, b.instance)
