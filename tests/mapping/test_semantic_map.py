import logging

import numpy as np
import pytest
import torch

from dsg_env.geometry import Frame
from dsg_env.mapping import MapConfig, SemanticGaussianMap
from dsg_env.mapping.io import export_ply, load_map, read_ply, save_map

from .conftest import H, W, detections, feature, poses


def _cfg(**kw):
    return MapConfig(width=W, height=H, **kw)


def build(scene, n=4, cfg=None):
    m = SemanticGaussianMap(cfg or _cfg())
    for i, T in enumerate(poses(n)):
        f = scene.render(T, i)
        m.update(f, detections(f))
    return m


def test_objects_created_then_associated(box_scene):
    m = build(box_scene, 4)
    objs = m.objects()
    assert sorted(o.label for o in objs) == ["Bin", "Box"]
    for o in objs:
        assert o.n_obs == 4 and o.first_seen == 0 and o.last_seen == 3
        assert o.n_gaussians > 10
        truth = {"Box": ([1.8, -0.5, 0.0], [2.2, -0.1, 0.4]), "Bin": ([1.8, 0.35, 0.0], [2.1, 0.65, 0.5])}[o.label]
        c = (np.array(truth[0]) + truth[1]) / 2
        assert np.linalg.norm(o.box.center[:2] - c[:2]) < 0.15  # seen surfaces only: the xy centre is close
    # each object owns one id and its source ids are those of one GT object
    for o in m.objects_by_id.values():
        assert len(o.source_ids) == 1


def test_feature_running_mean_eq4(box_scene):
    m = SemanticGaussianMap(_cfg())
    T = poses(2)
    f0 = box_scene.render(T[0], 0)
    m.update(f0, detections(f0, {1: "Box"}))
    oid = next(iter(m.objects_by_id))
    f1 = box_scene.render(T[1], 1)
    dets = detections(f1, {1: "Box"})
    g = feature("Box") * 0.8 + feature("Crate") * 0.6
    dets[0].feature = (g / np.linalg.norm(g)).astype(np.float32)
    rep = m.update(f1, dets)
    assert rep.matched == {0: oid}
    expect = (1 * feature("Box") + dets[0].feature) / 2  # Eq. 4 with n = 1
    np.testing.assert_allclose(m.objects_by_id[oid].feature, expect / np.linalg.norm(expect), atol=1e-6)
    assert m.objects_by_id[oid].n_obs == 2


def test_optimisation_lowers_the_loss(box_scene):
    m = SemanticGaussianMap(_cfg())
    f = box_scene.render(poses(1)[0], 0)
    m.integrate(f, detections(f))
    losses = m.optimize(iterations=25)
    assert len(losses) == 25 and losses[-1] < losses[0]


def test_bad_frames_are_skipped_with_a_warning(box_scene, caplog):
    m = build(box_scene, 1)
    n = len(m.store)
    f = box_scene.render(poses(2)[1], 5)
    bad = Frame(f.rgb, np.full_like(f.depth, np.nan), f.K, f.T_wc, 5)
    with caplog.at_level(logging.WARNING):
        rep = m.update(bad, [])
    assert rep.skipped and "frame 5" in rep.skipped and "NaN" in rep.skipped
    zero = Frame(f.rgb, np.zeros_like(f.depth), f.K, f.T_wc, 6)
    assert "no valid depth" in m.update(zero, []).skipped
    jump = f.T_wc.copy()
    jump[0, 3] += 10
    assert "moved" in m.update(Frame(f.rgb, f.depth, f.K, jump, 7), []).skipped
    dets = detections(f)
    dets[0].mask = dets[0].mask[:10]
    assert "does not match the frame" in m.update(f, dets).skipped
    assert len(m.store) == n and len(m.keyframes) == 1  # nothing corrupted
    assert m.update(f, []).skipped is None  # an empty detection list is fine


def test_save_load_round_trip(box_scene, tmp_path):
    m = build(box_scene, 2)
    save_map(m, tmp_path / "map")
    m2 = load_map(tmp_path / "map")
    T = poses(3)[2]
    r1, r2 = m.render(m.keyframes[0].K, T), m2.render(m2.keyframes[0].K, T)
    torch.testing.assert_close(r1.rgb, r2.rgb)
    assert [o.label for o in m.objects()] == [o.label for o in m2.objects()]
    assert m2.objects_by_id[1].best_view is not None
    # stage 2 continues on the loaded map
    m2.begin_stage()
    f = box_scene.render(T, 10)
    rep = m2.update(f, detections(f))
    assert len(rep.matched) == 2
    (tmp_path / "map" / "map.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt JSON"):
        load_map(tmp_path / "map")


def test_ply_export_layout(box_scene, tmp_path):
    m = build(box_scene, 1)
    p = export_ply(m.store, tmp_path / "g.ply")
    head = p.read_bytes()[:600].decode("ascii", errors="ignore")
    for k in ["property float x", "property float f_dc_0", "property float opacity", "property float scale_2",
              "property float rot_3", "property int object_id"]:
        assert k in head
    d = read_ply(p)
    np.testing.assert_allclose(d["x"], m.store.means[:, 0].numpy())
    np.testing.assert_array_equal(d["object_id"], m.store.obj_ids.numpy())
    rgb = 0.5 + 0.28209479177387814 * np.stack([d["f_dc_0"], d["f_dc_1"], d["f_dc_2"]], 1)
    np.testing.assert_allclose(rgb, m.store.colors.numpy(), atol=1e-5)


def test_relocated_object_appears_as_new_object_in_stage_two(box_scene):
    m = build(box_scene, 3)
    m.begin_stage()
    box_scene.move(1, [1.6, 0.9, 0.0])
    for i, T in enumerate(poses(3)):
        f = box_scene.render(T, 10 + i)
        m.update(f, detections(f))
    boxes = [o for o in m.objects_by_id.values() if o.label == "Box"]
    assert len(boxes) == 2  # the old instance stays until change detection removes it
    assert sorted(o.state for o in boxes) == ["appeared", "stable"]


def test_optimize_only_moves_the_named_objects(box_scene):
    m = build(box_scene, 2)
    box = next(o for o, ob in m.objects_by_id.items() if ob.label == "Box")
    before = {k: getattr(m.store, k).clone() for k in ("means", "opacity_logits", "color_logits")}
    sel = m.store.obj_ids == box
    m.optimize(iterations=5, keyframes=[m.keyframes[-1]], only=[box], lr_scale={"opacity_logits": 5.0})
    for k, t in before.items():
        now = getattr(m.store, k)
        assert torch.equal(now[~sel], t[~sel]), k  # every other Gaussian is bit-identical
        assert not torch.equal(now[sel], t[sel]), k


def _mask_px(m, oid, T):
    kf = m.keyframes[-1]
    r = m.render(kf.K, T, object_ids=[oid])
    return int(r.object_masks(0.5)[0].sum())


def _revisit_without_the_box(absent: bool) -> tuple[int, int, int, int]:
    from dsg_env.mapping.config import OptimConfig

    from .conftest import BoxScene

    scene = BoxScene()
    m = build(scene, 3, _cfg(optim=OptimConfig(absent_objects=absent)))
    box = next(o for o, ob in m.objects_by_id.items() if ob.label == "Box")
    bin_ = next(o for o, ob in m.objects_by_id.items() if ob.label == "Bin")
    T = poses(3)[1]
    start = (_mask_px(m, box, T), _mask_px(m, bin_, T))
    m.begin_stage()
    scene.boxes.pop(1)  # the box is taken away
    scene.build()
    for i in range(4):
        f = scene.render(T, 20 + i)
        m.update(f, detections(f))
    return (*start, _mask_px(m, box, T), _mask_px(m, bin_, T))


def test_absent_object_evidence_on_a_revisit():
    """A stage-1 object the revisit's keyframes do not detect is pushed out of the render (negative evidence):
    its mask shrinks more than with the switch off, while the detected bin is treated alike either way."""
    box0, bin0, box_off, bin_off = _revisit_without_the_box(False)
    box0_, bin0_, box_on, bin_on = _revisit_without_the_box(True)
    assert (box0, bin0) == (box0_, bin0_)  # stage 1 is identical: the switch acts on revisits only
    assert box_on < 0.9 * box_off, (box_off, box_on)
    assert abs(bin_on - bin_off) <= 0.1 * bin_off, (bin_off, bin_on)


def test_seeded_gaussians_are_discs_facing_the_camera(box_scene):
    from dsg_env.splat._torch_ref import quat_to_rotmat

    m = SemanticGaussianMap(_cfg())
    f = box_scene.render(poses(1)[0], 0)
    m.integrate(f, detections(f))
    R = quat_to_rotmat(m.store.quats.detach().double()).numpy()
    s = m.store.scales.detach().double().numpy()
    ray = m.store.means.detach().double().numpy() - f.T_wc[:3, 3]
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    thin = np.argmin(s, axis=1)
    axis = R[np.arange(len(R)), :, thin]  # the thin axis of each Gaussian, in world coordinates
    assert np.abs((axis * ray).sum(1)).min() > 0.999  # it lies along the viewing ray
    np.testing.assert_allclose(s.min(1) / s.max(1), m.config.seeding.thickness, rtol=1e-4)
    assert m.config.seeding.thickness == 0.2


@pytest.mark.parametrize("current_only", [False, True])
def test_window_of_a_revisit(box_scene, current_only):
    from dsg_env.mapping.config import OptimConfig

    m = build(box_scene, 4, _cfg(optim=OptimConfig(window=3, window_current_stage=current_only, iterations=0)))
    m.begin_stage()
    stages = set()
    for i, T in enumerate(poses(2)):
        f = box_scene.render(T, 10 + i)
        m.update(f, detections(f))
        for _ in range(8):  # the earlier picks are random: draw a few windows
            stages |= {k.stage for k in m._window()}
    assert stages == ({1} if current_only else {0, 1})
