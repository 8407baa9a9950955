import numpy as np
import pytest

from dsg_env.geometry import backproject, yaw_pitch_pose
from dsg_env.sim.builtin.renderer import CompiledScene, RenderConfig, Renderer
from dsg_env.sim.builtin.rooms import generate


@pytest.fixture(scope="module")
def scene():
    return generate("kitchen", 2)


@pytest.fixture(scope="module")
def compiled(scene):
    return CompiledScene(scene)


def test_depth_is_planar_against_a_wall(scene, compiled):
    # look level at a wall without the door from the middle of the room: planar depth is constant
    r = Renderer(RenderConfig(width=64, height=48, fov=60))
    p = np.array([scene.width / 2, scene.depth / 2, 1.4])
    wall = next(w for w in (1, 3, 0, 2) if w != scene.door[0])
    yaw = {1: 0.0, 3: 180.0, 0: 270.0, 2: 90.0}[wall]
    dist = scene.width / 2 if wall in (1, 3) else scene.depth / 2
    _, depth, inst = r.render(compiled, yaw_pitch_pose(p, yaw, 0.0))
    wall_ids = {o.instance_id for o in scene.objects if o.object_type == "Wall"}
    on_wall = np.isin(inst, list(wall_ids))
    assert on_wall.sum() > 50
    np.testing.assert_allclose(depth[on_wall], dist, atol=2e-3)


def test_backprojected_pixels_lie_on_their_objects(scene, compiled):
    r = Renderer(RenderConfig(width=96, height=96, fov=90))
    p = np.array([scene.width / 2, scene.depth / 2, 1.575])
    for yaw in (0, 90, 180, 270):
        T = yaw_pitch_pose(p, yaw, 30.0)
        rgb, depth, inst = r.render(compiled, T)
        pts, pix = backproject(depth, r.K, T, return_pixels=True)
        ids = inst[pix[:, 0], pix[:, 1]]
        for o in scene.objects:
            sel = ids == o.instance_id
            if sel.sum() == 0:
                continue
            assert np.all(o.aabb().contains(pts[sel], tol=5e-3)), o.object_id
        assert np.all(depth[inst > 0] > 0) and np.all(np.isfinite(depth))


def test_render_is_deterministic_textured_and_shaded(scene, compiled):
    r = Renderer(RenderConfig(width=80, height=80))
    T = yaw_pitch_pose([scene.width / 2, scene.depth / 2, 1.575], 45.0, 30.0)
    a = r.render(compiled, T)
    b = Renderer(RenderConfig(width=80, height=80)).render(CompiledScene(scene), T)
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    rgb, depth, inst = a
    assert rgb.dtype == np.uint8 and rgb.shape == (80, 80, 3)
    # texture: pixels of one flat-coloured object still vary (no flat colours)
    floor = next(o.instance_id for o in scene.objects if o.object_type == "Floor")
    vals = rgb[inst == floor].astype(float)
    assert len(vals) > 100 and vals.std(axis=0).mean() > 3.0


def test_shadows_and_sensor_noise_options(scene, compiled):
    T = yaw_pitch_pose([scene.width / 2, scene.depth / 2, 1.575], 0.0, 40.0)
    plain = Renderer(RenderConfig(width=64, height=64)).render(compiled, T)
    shad = Renderer(RenderConfig(width=64, height=64, shadows=True)).render(compiled, T)
    assert (shad[0].astype(int) <= plain[0].astype(int) + 1).all() and (shad[0] != plain[0]).any()
    noisy = Renderer(RenderConfig(width=64, height=64, depth_noise_std=0.01, depth_dropout=0.1))
    _, d, inst = noisy.render(compiled, T, rng=np.random.default_rng(0))
    hit = plain[1] > 0
    holes = hit & (d == 0)
    assert 0.05 < holes.sum() / hit.sum() < 0.15
    ok = hit & (d > 0)
    rel = np.abs(d[ok] / plain[1][ok] - 1)
    assert 0.002 < rel.mean() < 0.02


@pytest.mark.parametrize("kw, msg", [(dict(width=0), "positive"), (dict(height=-3), "positive"),
                                     (dict(fov=0.0), r"\(0, 180\)"), (dict(fov=180.0), r"\(0, 180\)"),
                                     (dict(depth_dropout=1.5), "dropout")])
def test_bad_render_config(kw, msg):
    with pytest.raises(ValueError, match=msg):
        Renderer(RenderConfig(**kw))
