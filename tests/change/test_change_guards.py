"""Unchanged objects seen badly (half out of frame, grazing, occluded) are not removed."""

import numpy as np
import pytest
import torch

from dsg_env.change.config import ChangeConfig, CurrentViewConfig, OptimalViewConfig
from dsg_env.change.current_view import classify, masked_rgb_ssim
from dsg_env.change.states import UNCERTAIN, NodeState
from dsg_env.geometry import look_at
from dsg_env.mapping import MapConfig
from dsg_env.pipeline import DSGConfig

from ..mapping.conftest import H, W
from .conftest import BoxDetector, BoxScene, poses, run_stages


def _cfg(method="dsg", **cur):
    # trust_matched=False: the SSIM test decides even for objects the detector sees, so the guards are exercised
    return DSGConfig(method=method, map=MapConfig(width=W, height=H),
                     change=ChangeConfig(current=CurrentViewConfig(trust_matched=False, **cur)))


def test_classify_eq6_thresholds():
    c = CurrentViewConfig()
    assert classify(0.95, c) == NodeState.STABLE and classify(0.9, c) == NodeState.STABLE
    assert classify(0.5, c) == UNCERTAIN and classify(0.3, c) == NodeState.MISSING and classify(0.1, c) == NodeState.MISSING


def test_masked_ssim_is_one_on_identical_regions_and_ignores_outside():
    rng = np.random.default_rng(0)
    a = torch.as_tensor(rng.random((40, 40, 3)), dtype=torch.float32)
    b = a.clone()
    mask = np.zeros((40, 40), bool)
    mask[10:30, 10:30] = True
    b[:5] = 0.0  # changes outside the mask (and its 11x11 window reach) do not count
    assert masked_rgb_ssim(a, b, mask) == pytest.approx(1.0, abs=1e-4)
    assert masked_rgb_ssim(a, 1.0 - a, mask) < 0.1


def _labels_removed(d):
    return [r["label"] for r in d.map.removed]


def test_half_out_of_frame_object_is_skipped_not_removed():
    sc = BoxScene()
    s1 = [sc.render(T, i) for i, T in enumerate(poses(3))]
    # the box sits at the image's right border: part of its Gaussians are outside
    T = look_at([0.6, -0.3, 1.0], [2.0, 1.8, 0.2])
    s2 = [sc.render(T, 10)]
    assert (s2[0].instance == 1)[:, -1].any()  # cut by the right border
    d, reps = run_stages(_cfg(), s1, s2, BoxDetector())
    box = next(o for o, lab in ((o, d.map.objects_by_id[o].label) for o in d.map.objects_by_id) if lab == "Box")
    check = reps[0].change.checks[box]
    # either the frustum guard skips it, or it is judged and the optimal view clears it
    assert check.state in (None, NodeState.STABLE, UNCERTAIN)
    if check.state is None:
        assert "frustum" in check.reason
    if check.state == UNCERTAIN:
        assert reps[0].change.optimal[box] > CurrentViewConfig().tau_low
    assert "Box" not in _labels_removed(d)


def test_grazing_view_of_unchanged_objects_removes_nothing():
    sc = BoxScene()
    s1 = [sc.render(T, i) for i, T in enumerate(poses(3))]
    s2 = [sc.render(look_at([1.0 + 0.1 * k, -1.6, 1.0], [2.0, -0.3, 0.2]), 10 + k) for k in range(2)]  # ~60 deg off
    d, reps = run_stages(_cfg(), s1, s2, BoxDetector())
    judged = [c for r in reps for c in r.change.checks.values() if c.score is not None]
    assert judged  # the view is judged (not only skipped by guards) ...
    assert _labels_removed(d) == []  # ... and nothing unchanged is culled


def test_object_occluded_by_an_unmapped_occluder_is_not_removed():
    sc = BoxScene()
    s1 = [sc.render(T, i) for i, T in enumerate(poses(3))]
    # a crate appears between the camera and the box in stage 2; the detector misses it
    sc.boxes[3] = ([1.2, -0.55, 0.0], [0.15, 0.5, 0.6], (60, 160, 70))
    sc.build()
    f = sc.render(poses(3)[1], 10)
    assert (f.instance == 3).sum() > 0.5 * (s1[1].instance == 1).sum()

    class Missing3(BoxDetector):
        def detect(self, frame):
            return [d for d in super().detect(frame) if d.label != "Crate"]

    d, reps = run_stages(_cfg(), s1, [f], Missing3())
    assert "Box" not in _labels_removed(d)
    box = next(o for o in d.map.objects_by_id if d.map.objects_by_id[o].label == "Box")
    c = reps[0].change.checks.get(box)
    assert c is None or c.state != NodeState.MISSING


def _flat_render(depth_value: float, size: int = 40):
    """A render of one object (id 7) on a 16x16 square: flat brown, at ``depth_value`` metres."""
    from dsg_env.mapping.render import MapRender

    rgb = torch.full((size, size, 3), 0.5)
    rgb[..., 2] = 0.3
    obj = torch.zeros((size, size, 1))
    obj[12:28, 12:28, 0] = 1.0
    alpha = torch.ones((size, size))
    return MapRender(rgb=rgb, depth=alpha * depth_value, alpha=alpha, objects=obj, object_ids=[7], backend="torch")


def _own_render(depth_value: float, size: int = 40):
    """The object's own render (only its Gaussians): opaque on the 16x16 square at ``depth_value``, a faint
    rim of its blurred Gaussians (opacity 0.3) around it, nothing elsewhere."""
    from dsg_env.mapping.render import MapRender

    alpha = torch.zeros((size, size))
    alpha[10:30, 10:30] = 0.3
    alpha[12:28, 12:28] = 1.0
    return MapRender(rgb=torch.zeros((size, size, 3)), depth=alpha * depth_value, alpha=alpha,
                     objects=alpha[..., None], object_ids=[7], backend="torch")


def test_depth_evidence_tells_a_vacated_place_from_an_occluder_and_an_object_in_place():
    from dsg_env.change.current_view import depth_evidence

    cfg = CurrentViewConfig()
    own = _own_render(1.0)
    footprint = np.zeros((40, 40), bool)
    footprint[10:30, 10:30] = True
    wall = np.full((40, 40), 1.12, np.float32)  # the shelf's back wall, 12 cm behind the box's front
    assert depth_evidence(own, footprint, wall, cfg) == pytest.approx(1.0)  # vacated
    occluder = np.full((40, 40), 0.6, np.float32)
    assert depth_evidence(own, footprint, occluder, cfg) == 0.0  # something in front: not evidence of absence
    in_place = np.full((40, 40), 1.0, np.float32) + np.random.default_rng(0).normal(0, 0.01, (40, 40))
    assert depth_evidence(own, footprint, in_place.astype(np.float32), cfg) == 0.0  # depth noise is no motion
    # only the body counts: the rim (own opacity 0.3) sees the wall behind even while the box is there
    rim = in_place.astype(np.float32).copy()
    rim[10:12] = 1.12
    assert depth_evidence(own, footprint, rim, cfg) == 0.0
    # a half-occluded vacated place: half the body shows the wall
    half = wall.copy()
    half[:, :20] = 0.6
    assert depth_evidence(own, footprint, half, cfg) == pytest.approx(0.5)
    # too few judged pixels (invalid depth): no evidence either way
    holes = wall.copy()
    holes[12:28, 12:28] = 0.0
    holes[12, 12:20] = 1.12  # 8 body pixels left
    assert depth_evidence(own, footprint, holes, cfg) is None


def test_vacated_depth_settles_an_uncertain_verdict_only():
    # the object's flat colour matches what is now seen at its place but for a faint texture (lambda in the
    # Uncertain band); the observed surface lies 30 cm behind the object's own surface: it has left
    from dsg_env.change.current_view import current_view_check, depth_evidence

    r = _flat_render(1.0)
    flat = (r.rgb.numpy() * 255).round().astype(np.uint8)
    checker = ((np.indices((40, 40)).sum(0) % 2) * 2 - 1)[..., None] * 6
    textured = np.clip(flat.astype(int) + checker, 0, 255).astype(np.uint8)
    far, same = np.full((40, 40), 1.3, np.float32), np.full((40, 40), 1.0, np.float32)
    cfg = CurrentViewConfig(vacated_fraction=0.5)
    fp = r.object_masks(cfg.mask_threshold)[0]

    def check(depth, matched=(), rgb=textured, c=cfg):
        ev = lambda o: depth_evidence(_own_render(1.0), fp, depth, c)  # noqa: E731
        return current_view_check(r, rgb, depth, {7: 1.0}, set(matched), c, evidence=ev)[7]

    c = check(far)
    assert CurrentViewConfig().tau_low < c.score < CurrentViewConfig().tau_high
    assert c.state == NodeState.MISSING and c.reason.startswith("vacated") and c.vacated == pytest.approx(1.0)
    assert check(same).state == UNCERTAIN  # still in place: the optimal view decides
    assert check(far, matched={7}).state == NodeState.STABLE  # detected there
    assert check(far, rgb=flat).state == NodeState.STABLE  # lambda >= tau_high: Eq. 6 decides
    paper = CurrentViewConfig(vacated_fraction=None)  # Eq. 5-6 alone: the optimal view decides
    assert check(far, c=paper).state == UNCERTAIN


def _behind_a_newcomer(max_new_occluded):
    """Stage 1 maps the box; in stage 2 a crate, detected and mapped as a new object, stands right in front of it
    (the relocated house plant before the kettle in Dyn-THOR). The box itself is unchanged. One revisit frame."""
    sc = BoxScene()
    s1 = [sc.render(T, i) for i, T in enumerate(poses(3))]
    sc.boxes[3] = ([1.35, -0.6, 0.0], [0.1, 0.5, 0.55], (60, 160, 70))
    sc.build()
    s2 = [sc.render(poses(3)[0], 10)]
    assert (s2[0].instance == 3).sum() > 0.5 * (s1[0].instance == 1).sum()
    cfg = _cfg()
    cfg.change.optimal.max_new_occluded = max_new_occluded
    d, reps = run_stages(cfg, s1, s2, BoxDetector())
    box = next(o for o in d.map.objects_by_id.keys() | {r["obj_id"] for r in d.map.removed}
               if (d.map.objects_by_id[o].label if o in d.map.objects_by_id else
                   next(r["label"] for r in d.map.removed if r["obj_id"] == o)) == "Box")
    return d, reps[0].change, box


def test_eq14_does_not_judge_an_object_behind_a_newcomer():
    # at (R*, t*) the current map renders the crate over most of the box's historical mask: a low lambda* there
    # would measure the crate, so Eq. 14 gives no verdict
    d, ch, box = _behind_a_newcomer(0.5)
    assert ch.checks[box].state == UNCERTAIN and ch.occluded[box] > 0.5
    assert not np.isfinite(ch.optimal[box]) and "Box" not in _labels_removed(d)
    # without the guard the same comparison is made over the crate (the comparison the guard removes)
    _, ch0, box0 = _behind_a_newcomer(None)
    assert np.isfinite(ch0.optimal[box0]) and not ch0.occluded


def _vacated_box(vanished_fraction, vanished_checks=1):
    """The box leaves the scene; three revisit frames see its empty place. Eq. 14 never reaches tau_low here
    (tau_low 0.01, the depth evidence off): only the refined map's own render of the box can tell."""
    sc = BoxScene()
    s1 = [sc.render(T, i) for i, T in enumerate(poses(3))]
    sc.move(1, [4.5, 2.5, 0.0])  # out of every view
    s2 = [sc.render(T, 10 + i) for i, T in enumerate(poses(3))]
    cfg = DSGConfig(method="dsg", map=MapConfig(width=W, height=H),
                    change=ChangeConfig(current=CurrentViewConfig(vacated_fraction=None, tau_low=0.01),
                                        optimal=OptimalViewConfig(vanished_fraction=vanished_fraction,
                                                                  vanished_checks=vanished_checks)))
    return run_stages(cfg, s1, s2, BoxDetector())


def test_an_object_the_refined_map_no_longer_renders_is_missing():
    d, reps = _vacated_box(None)  # the paper's Eq. 14 alone: lambda* stays above tau_low, the box stays
    assert "Box" not in _labels_removed(d) and all(not r.change.retained for r in reps)
    assert all(lam >= 0.01 for r in reps for lam in r.change.optimal.values())
    d, reps = _vacated_box(0.8)
    kept = [v for r in reps for v in r.change.retained.values()]
    assert kept and kept[0] > 0.8 and min(kept) < 0.8  # the refinement erases the box frame by frame
    gone = [r for r in d.map.removed if r["label"] == "Box"]
    assert gone and gone[0]["reason"] == "missing (dual-view: vanished from the refined map)"
    # the verdict waits for vanished_checks such keyframes of the revisit (each is recorded as (stage, keyframe))
    d, reps = _vacated_box(0.8, vanished_checks=10)
    assert "Box" not in _labels_removed(d)
    box = next(o for o in d.map.objects_by_id.values() if o.label == "Box")
    assert box.vanished_in and all(stage == 1 for stage, _ in box.vanished_in)
