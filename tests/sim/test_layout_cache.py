"""The built-in simulator's layout cache and partial casts never change what it shows: a layout
loaded again from the cache equals one generated afresh, and ``instance_in_view`` answers as a
full render does."""

import numpy as np

from dsg_env.geometry import yaw_pitch_pose
from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator


def _episode(sim, seed):
    f0 = sim.reset("FloorPlan2", seed=None)
    sim.relocate(n=2, seed=seed)  # mutates the loaded copy only: the cached room must stay as generated
    f1 = sim.step("RotateLeft").frame
    return [f0, f1], sim.reachable_positions(), [(o.object_id, o.aabb.min.tolist(), o.aabb.max.tolist())
                                                 for o in sim.objects()]


def test_a_cached_layout_is_the_generated_one():
    on = BuiltinSimulator(BuiltinConfig(width=48, height=32))
    off = BuiltinSimulator(BuiltinConfig(width=48, height=32, scene_cache=0))
    for seed in (1, 2, 1):
        a, b = _episode(on, seed), _episode(off, seed)
        for fa, fb in zip(a[0], b[0], strict=True):
            for k in ("rgb", "depth", "instance"):
                np.testing.assert_array_equal(getattr(fa, k), getattr(fb, k))
        np.testing.assert_array_equal(a[1], b[1])
        assert a[2] == b[2]
    assert len(on._scenes) == 1 and not off._scenes


def test_instance_in_view_is_the_full_render():
    sim = BuiltinSimulator(BuiltinConfig(width=48, height=32), scene="FloorPlan1")
    z = sim.config.camera_z
    n = 0
    for o in [o for o in sim.objects() if not o.structural][:12]:
        for xy in sim.reachable_positions()[::40, :2]:
            d = o.aabb.center[:2] - xy
            for pitch in (0.0, 30.0):
                T = yaw_pitch_pose([xy[0], xy[1], z], float(np.rad2deg(np.arctan2(d[1], d[0]))), pitch)
                full = bool(np.any(sim.render_pose(T, want_rgb=False).instance == o.instance_id))
                assert sim.instance_in_view(T, o.instance_id, o.aabb) == full
                assert sim.instance_in_view(T, o.instance_id) == full  # no box: every pixel
                n += full
    assert n > 0


def test_frames_without_rgb_have_the_same_depth_and_instances():
    a = BuiltinSimulator(BuiltinConfig(width=48, height=32))
    b = BuiltinSimulator(BuiltinConfig(width=48, height=32, frame_rgb=False))
    for sim in (a, b):
        sim.reset("FloorPlan3")
    for act in ("RotateLeft", "MoveAhead", "LookDown"):
        fa, fb = a.step(act).frame, b.step(act).frame
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(fa.instance, fb.instance)
        assert fa.rgb.any() and not fb.rgb.any()
    T = a.camera_pose()
    np.testing.assert_array_equal(a.render_pose(T).rgb, b.render_pose(T).rgb)  # asked for: still shaded
