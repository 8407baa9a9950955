import logging

import numpy as np
import pytest
import torch

from dsg_env.geometry import Frame
from dsg_env.mapping import MapConfig, SemanticGaussianMap, optimization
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
    for a, b in zip(m.objects(), m2.objects()):  # node points (the supports) survive the round trip
        np.testing.assert_array_equal(a.points, b.points)
    assert m2.objects_by_id[1].best_view is not None
    # stage 2 continues on the loaded map
    m2.begin_stage()
    f = box_scene.render(T, 10)
    rep = m2.update(f, detections(f))
    assert len(rep.matched) == 2
    (tmp_path / "map" / "map.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt JSON"):
        load_map(tmp_path / "map")


def test_pose_jump_guard_spares_teleported_frames(box_scene):
    """A tracked pose that jumps is rejected; a frame placed at a known pose (a teleport) is not."""
    from dsg_env.geometry import TELEPORTED

    for teleported, skipped in ((False, True), (True, False)):
        m = SemanticGaussianMap(_cfg(max_pose_jump=0.05))
        reps = []
        for i, T in enumerate(poses(2)):  # 0.1 m apart
            f = box_scene.render(T, i)
            f.meta[TELEPORTED] = teleported
            reps.append(m.integrate(f, detections(f)))
        assert reps[0].skipped is None
        assert (reps[1].skipped is not None and "pose rejected" in reps[1].skipped) == skipped


def test_fitting_only_drawn_gaussians_changes_nothing(box_scene, monkeypatch):
    """optimize() fits only the Gaussians a window keyframe draws: the map is the one fitting all gives."""
    from dsg_env.geometry import yaw_pitch_pose

    frames = [box_scene.render(yaw_pitch_pose([0.0, -0.3 + 0.15 * i, 1.0], yaw_deg=-45 + 18 * i, pitch_deg=25), i)
              for i in range(6)]
    maps, undrawn = [], []
    real = optimization.drawn_in
    for cull in (False, True):
        cfg = _cfg()
        cfg.optim.cull_undrawn = cull
        m = SemanticGaussianMap(cfg)
        if cull:
            monkeypatch.setattr(optimization, "drawn_in",
                                lambda m_, w: undrawn.append(int((~(d := real(m_, w)).any(0)).sum())) or d)
        for i, f in enumerate(frames):
            if i == 4:
                m.begin_stage()  # a revisit: absent-object supervision and the stage's window
            m.integrate(f, detections(f))
            m.optimize()
            m.prune()
        maps.append(m)
    assert max(undrawn) > 0  # the culled fit did skip Gaussians
    # the same map up to float32 rounding (vectorised kernels round an element by its position in the
    # tensor, so a shorter tensor may differ in the last bit, and a few Adam steps grow that: 6e-5 in one colour
    # logit of 1644 on an AMD EPYC, 1e-5 on the machine it was written on); objects, ids and states exactly
    a, b = (map_state(m) for m in maps)
    assert a.pop("config")["optim"]["cull_undrawn"] is False and b.pop("config")["optim"]["cull_undrawn"] is True
    assert_same_state(a, b, rtol=2e-4)


def map_state(m) -> dict:
    """Everything a map carries into its next update (the walkthrough map cache reloads it)."""
    objs = {}
    for oid, o in m.objects_by_id.items():
        bv = o.best_view
        objs[oid] = (o.to_dict(), None if bv is None else (bv.keyframe, bv.area, bv.rgb, bv.mask, bv.labels_image),
                     None if o.support is None else (o.support.points, o.support.vote_keys, o.support.vote_counts),
                     o.cloud)
    kfs = [(k.index, k.rgb, k.depth, k.K, k.T_wc, k.labels, k.stage) for k in m.keyframes]
    return {"store": m.store.to_numpy(), "objects": objs, "keyframes": kfs, "stage": m.stage,
            "stage_start": m._stage_start, "next_id": m._next_id, "removed": m.removed, "merged": m.merged,
            "rng": m._rng.bit_generator.state, "config": m.config.to_dict()}


def assert_same_state(a, b, path="map", rtol=0.0):
    """Equal field by field; float arrays within ``rtol`` (0: bit-identical)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), path
        for k in a:
            assert_same_state(a[k], b[k], f"{path}.{k}", rtol)
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{path}[{i}]", rtol)
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype, path
        if rtol and a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol, err_msg=path)
        else:
            np.testing.assert_array_equal(a, b, err_msg=path)
    else:
        assert a == b, path


@pytest.mark.parametrize("mode", ["mask", "points"])
def test_save_load_keeps_everything_the_next_update_needs(box_scene, tmp_path, mode):
    """The loaded map is the saved one field by field (best-view masks, clouds, the window's random
    state included: the default window draws from it once there are 3 keyframes), and the next stage
    continues on both identically."""
    cfg = _cfg()
    cfg.association.mode = mode
    m = build(box_scene, 4, cfg)
    m2 = load_map(save_map(m, tmp_path / "map"))
    assert_same_state(map_state(m), map_state(m2))
    assert mode != "points" or all(o.cloud is not None for o in m2.objects_by_id.values())
    for x in (m, m2):
        x.begin_stage()
        for i, T in enumerate(poses(6)[4:]):
            f = box_scene.render(T, 10 + i)
            x.update(f, detections(f))
    assert_same_state(map_state(m), map_state(m2))


def test_saved_map_is_transactional_and_validated(box_scene, tmp_path, monkeypatch):
    """A save is one unit (a failure midway keeps the old map); load_map raises only MapFileError, naming file and field."""
    import json
    import shutil

    import dsg_env.mapping.io as mio

    a, b = build(box_scene, 2), build(box_scene, 3)
    folder = save_map(a, tmp_path / "map")
    save_map(b, tmp_path / "b")
    assert sorted(p.name for p in folder.iterdir()) == ["gaussians.npz", "keyframes.npz", "map.json"]
    # a save killed after the new gaussians.npz was written: the old map is still what loads
    real, calls = np.savez_compressed, []

    def dies_on_the_second_archive(*args, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed during save_map")
        return real(*args, **kw)

    monkeypatch.setattr(np, "savez_compressed", dies_on_the_second_archive)
    with pytest.raises(KeyboardInterrupt):
        save_map(b, folder)
    monkeypatch.setattr(np, "savez_compressed", real)
    back = load_map(folder)
    assert len(back.keyframes) == 2 and len(back.store) == len(a.store)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b", "map"]  # no temporary folder left
    save_map(b, folder)  # replacing a saved map
    assert len(load_map(folder).keyframes) == 3 and sorted(p.name for p in tmp_path.iterdir()) == ["b", "map"]
    monkeypatch.setattr(mio, "_exchange", lambda x, y: False)  # no atomic exchange here: rename aside, then in
    save_map(a, folder)
    assert len(load_map(folder).keyframes) == 2 and sorted(p.name for p in tmp_path.iterdir()) == ["b", "map"]

    # a new gaussians.npz beside the old keyframes.npz and map.json (what a kill used to leave): refused
    shutil.copy(tmp_path / "b" / "gaussians.npz", folder / "gaussians.npz")
    with pytest.raises(mio.MapFileError, match=r"gaussians\.npz: does not match .*map\.json"):
        load_map(folder)

    def fresh():
        shutil.rmtree(folder)
        save_map(a, folder)
        meta = json.loads((folder / "map.json").read_text())
        del meta["files"]  # as an older save wrote it: the arrays themselves are checked
        (folder / "map.json").write_text(json.dumps(meta))
        return meta

    def npz(name):
        with np.load(folder / name) as z:
            return dict(z)

    def expect(match):
        with pytest.raises(mio.MapFileError, match=match):
            load_map(folder)

    fresh()
    assert len(load_map(folder).keyframes) == 2
    g = npz("gaussians.npz")
    for key, bad, match in [("means", g["means"][:, :2], r"gaussians\.npz: means has shape \[\d+, 2\], expected \[Nx3\]"),
                            ("quats", g["quats"][1:], r"gaussians\.npz: quats has shape"),
                            ("opacity_logits", np.full_like(g["opacity_logits"], np.nan), "opacity_logits has .* non-finite"),
                            ("obj_ids", np.full_like(g["obj_ids"], 99), r"gaussians\.npz: obj_ids \[99\] are not objects"),
                            ("color_logits", None, r"gaussians\.npz: color_logits is missing")]:
        fresh()
        arrays = {k: v for k, v in g.items() if k != key}
        if bad is not None:
            arrays[key] = bad
        np.savez(folder / "gaussians.npz", **arrays)
        expect(match)
    fresh()
    kf = npz("keyframes.npz")
    np.savez(folder / "keyframes.npz", **{k: v for k, v in kf.items() if not k.startswith("1_")})
    expect(r"keyframes\.npz: holds 1 keyframes, map\.json n_keyframes says 2")
    fresh()
    np.savez(folder / "keyframes.npz", **{**kf, "0_depth": kf["0_depth"][:5]})
    expect(r"keyframes\.npz: 0_depth has shape")
    fresh()
    (folder / "gaussians.npz").write_bytes((folder / "gaussians.npz").read_bytes()[:200])
    expect(r"gaussians\.npz: not a readable \.npz")
    for edit, match in [(lambda m: m["objects"][0].pop("n_obs"), r"map\.json: objects\[0\]: KeyError"),
                        (lambda m: m.update(stage="x"), r"map\.json: stage must be an integer"),
                        (lambda m: m.update(n_keyframes=3), r"keyframes\.npz: holds 2 keyframes, map\.json n_keyframes says 3"),
                        (lambda m: m.update(objects=None), r"map\.json: objects must be a list"),
                        (lambda m: m["objects"][0].update(obj_id=m["objects"][1]["obj_id"]), "duplicate obj_id"),
                        (lambda m: m["objects"][0].update(feature=[float("nan")] * 4), r"objects\[0\]\.feature"),
                        (lambda m: m.update(config=[]), r"map\.json: config must be an object")]:
        meta = fresh()
        edit(meta)
        (folder / "map.json").write_text(json.dumps(meta))
        expect(match)
    fresh()
    (folder / "map.json").write_text("[]")
    expect(r"map\.json: must be a JSON object")
    (folder / "keyframes.npz").unlink()
    expect(r"keyframes\.npz: missing")
    expect_missing = tmp_path / "nowhere"
    with pytest.raises(mio.MapFileError, match="no saved map"):
        load_map(expect_missing)
    # a folder that is not a map is never replaced
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(mio.MapFileError, match="is not a saved map"):
        save_map(a, other)
    assert [p.name for p in other.iterdir()] == ["notes.txt"]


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
            stages |= {k.stage for k in optimization.window(m)}
    assert stages == ({1} if current_only else {0, 1})


def _revisit_behind_a_crate(**optim) -> float:
    """The box's own rendered opacity (summed alpha at a stage-1 pose) after two revisit keyframes in which a
    new crate stands between the camera and the box, each followed by the optimal view's refinement of the box
    (20 iterations, opacity and colour learning rates x5, as ``change.optimal.refine_*``)."""
    from dsg_env.mapping.config import OptimConfig
    from dsg_env.mapping.render import render_gaussians

    from .conftest import BoxScene

    scene = BoxScene()
    m = build(scene, 3, _cfg(optim=OptimConfig(**optim)))
    box = next(o for o, ob in m.objects_by_id.items() if ob.label == "Box")
    T = poses(3)[1]
    m.begin_stage()
    scene.boxes[3] = ([1.2, -0.8, 0.0], [0.2, 1.0, 0.75], (60, 200, 80))  # in front of the box, hiding all of it
    scene.build()
    for i in range(2):
        f = scene.render(T, 20 + i)
        assert not (f.instance == 1).any()  # the box is hidden: no detection of it
        m.update(f, detections(f, {1: "Box", 2: "Bin", 3: "Crate"}))
        m.optimize(20, keyframes=[m.keyframes[-1]], only=[box], lr_scale={"opacity_logits": 5.0, "color_logits": 5.0})
    with torch.no_grad():
        r = render_gaussians(m.store, m.keyframes[-1].K, W, H, T_wc=T, subset=m.store.obj_ids == box)
    return float(r.alpha.sum())


def test_absent_evidence_spares_an_occluded_object():
    """An undetected earlier object hidden behind a new one is not pushed out of the map by the absent-object
    channel: with the occlusion margin it keeps what the colour and depth losses alone leave it (no absent
    channel at all), without it the channel erases a quarter of it."""
    ref = _revisit_behind_a_crate(absent_objects=False)
    aware = _revisit_behind_a_crate(absent_occlusion_margin=0.1)
    blind = _revisit_behind_a_crate(absent_occlusion_margin=None)
    assert aware >= 0.95 * ref, (ref, aware)
    assert blind < 0.85 * ref, (ref, blind)


def test_occluded_pixels_are_those_observed_in_front_of_the_object(box_scene):
    m = build(box_scene, 2)
    box = next(o for o, ob in m.objects_by_id.items() if ob.label == "Box")
    kf = m.keyframes[-1]
    own = m.render(kf.K, kf.T_wc, object_ids=[box]).object_masks(0.5)[0] & (kf.depth > 0)
    assert optimization.occluded_pixels(m, kf, box, 0.1).numpy()[own].mean() < 0.1  # nothing in front of it
    kf.depth = kf.depth * np.float32(0.5)  # every observed surface at half its distance: all of it in front
    assert optimization.occluded_pixels(m, kf, box, 0.1).numpy()[own].mean() > 0.95
