from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _perception_frames import SCENE_160, make_frame

from dsg_env.perception import make_detector
from dsg_env.perception.detection import mask_to_box, validate_detections
from dsg_env.perception.oracle import (
    CONFUSION_GROUPS,
    OracleConfig,
    OracleDetector,
    OracleNoiseConfig,
    confusion_table,
    object_type,
)


@pytest.fixture
def oracle(embedder):
    return OracleDetector(OracleConfig(), embedder=embedder)


def _noisy(embedder, **noise):
    return OracleDetector(OracleConfig(noise=OracleNoiseConfig(**noise)), embedder=embedder)


def test_object_type():
    assert object_type("CoffeeTable|+01.00|+00.40|+00.50") == "CoffeeTable"
    assert object_type("Mug") == "Mug"


def test_clean_oracle_matches_ground_truth(oracle, frame, embedder):
    dets = oracle.detect(frame)
    validate_detections(dets, frame)
    # floor and wall are structural, the 9-pixel pen is below min_mask_area=25
    assert [d.label for d in dets] == ["CoffeeTable", "Mug", "Sofa", "Apple", "Book"]
    for d in dets:
        iid = next(k for k, v in frame.instance_ids.items() if v == d.source_id)
        np.testing.assert_array_equal(d.mask, frame.instance == iid)
        assert d.box == mask_to_box(d.mask)
        assert d.score == 1.0 and d.meta["noise"] == []
        np.testing.assert_array_equal(d.feature, embedder.embed_one(d.label))
    # the sofa (drawn later) covers rows 60-75, cols 110-130 of the table: its mask is what is visible
    table = dets[0]
    assert table.area == 40 * 100 - 15 * 20
    assert oracle.name == "oracle"


def test_ignore_list_and_min_area(embedder, frame):
    det = OracleDetector(OracleConfig(ignore_types=("sofa",), min_mask_area=5), embedder=embedder)
    labels = [d.label for d in det.detect(frame)]
    assert "Sofa" not in labels and "Pen" in labels
    det = OracleDetector(OracleConfig(structural_types=()), embedder=embedder)
    assert {"Floor", "Wall"} <= {d.label for d in det.detect(frame)}


def test_bad_input(oracle, frame, embedder):
    empty = dataclasses.replace(frame, instance=np.zeros_like(frame.instance))
    assert oracle.detect(empty) == []
    with pytest.raises(ValueError, match="no instance image"):
        oracle.detect(dataclasses.replace(frame, instance=None))
    with pytest.raises(ValueError, match=r"instance image shape \(60, 80\) does not match rgb \(120, 160\)"):
        oracle.detect(dataclasses.replace(frame, instance=frame.instance[::2, ::2]))
    with pytest.raises(ValueError, match="integer ids"):
        oracle.detect(dataclasses.replace(frame, instance=frame.instance.astype(np.float32)))
    ids = dict(frame.instance_ids)
    del ids[4]
    with pytest.raises(ValueError, match=r"instance ids \[4\] are not in frame.instance_ids"):
        oracle.detect(dataclasses.replace(frame, instance_ids=ids))
    skip = OracleDetector(OracleConfig(on_unknown_id="skip"), embedder=embedder)
    labels = [d.label for d in skip.detect(dataclasses.replace(frame, instance_ids=ids))]
    assert "Mug" not in labels and "Sofa" in labels
    with pytest.raises(ValueError, match="on_unknown_id"):
        OracleConfig(on_unknown_id="ignore")
    with pytest.raises(ValueError, match="miss_prob"):
        OracleNoiseConfig(miss_prob=1.5)


def test_confusion_table_is_symmetric():
    t = confusion_table()
    assert set(t["Cup"]) == {"Mug"} and set(t["Mug"]) == {"Cup"}
    assert set(t["ButterKnife"]) == {"Fork", "Spoon", "Knife"}
    for a, others in t.items():
        for b in others:
            assert a in t[b]
    assert all(len(g) >= 2 for g in CONFUSION_GROUPS)


def test_noise_is_seeded_per_frame_not_call_order(embedder):
    det = OracleDetector(OracleConfig(noise=OracleNoiseConfig.noisy(seed=3)), embedder=embedder)
    frames = [make_frame(index=i) for i in range(6)]
    fwd = [det.detect(f) for f in frames]
    bwd = [det.detect(f) for f in reversed(frames)][::-1]
    again = OracleDetector(OracleConfig(noise=OracleNoiseConfig.noisy(seed=3)), embedder=embedder)
    for a, b, c in zip(fwd, bwd, [again.detect(f) for f in frames]):
        assert len(a) == len(b) == len(c)
        for x, y, z in zip(a, b, c):
            assert x.label == y.label == z.label and x.score == y.score == z.score
            np.testing.assert_array_equal(x.mask, y.mask)
            np.testing.assert_array_equal(x.feature, z.feature)
    other = OracleDetector(OracleConfig(noise=OracleNoiseConfig.noisy(seed=4)), embedder=embedder)
    sig = lambda runs: [(d.label, d.area, round(d.score, 6)) for r in runs for d in r]  # noqa: E731
    assert sig(fwd) != sig([other.detect(f) for f in frames])
    assert det.name == "oracle-noisy"


def test_noise_on_one_object_ignores_the_others(embedder):
    """Removing an object from the image does not change the noise the others get."""
    det = _noisy(embedder, seed=1, morph_prob=1.0, boundary_prob=0.5, score_jitter=0.2)
    full = {d.source_id: d for d in det.detect(make_frame())}
    scene = {k: v for k, v in SCENE_160.items() if k != 5}  # no sofa
    part = {d.source_id: d for d in det.detect(make_frame(scene=scene))}
    for oid in ("Mug|+01.10|+00.85|+00.52", "Apple|+00.90|+00.84|+00.40"):
        np.testing.assert_array_equal(full[oid].mask, part[oid].mask)
        assert full[oid].score == part[oid].score


def test_missed_detections(embedder, frame):
    assert _noisy(embedder, miss_prob=1.0).detect(frame) == []
    rates = [len(_noisy(embedder, seed=s, miss_prob=0.5).detect(make_frame(index=s))) for s in range(20)]
    assert 0.3 < np.mean(rates) / 5 < 0.7


def test_label_confusion_uses_the_table(embedder, frame):
    dets = _noisy(embedder, confusion_prob=1.0).detect(frame)
    by_src = {object_type(d.source_id): d for d in dets}
    assert by_src["Mug"].label == "Cup" and by_src["Apple"].label == "Tomato"
    assert by_src["Sofa"].label == "ArmChair" and by_src["Book"].label == "Laptop"
    assert by_src["CoffeeTable"].label in ("DiningTable", "SideTable")
    for d in dets:
        assert "confused" in d.meta["noise"]
        np.testing.assert_array_equal(d.feature, embedder.embed_one(d.label))  # feature follows the label


def test_mask_morphology_and_boundary(embedder, frame):
    clean_det = OracleDetector(OracleConfig(min_mask_area=1), embedder=embedder)
    clean = {d.source_id: d.area for d in clean_det.detect(frame)}  # the pen can grow past min area
    grown = shrunk = 0
    for seed in range(8):
        for d in _noisy(embedder, seed=seed, morph_prob=1.0, morph_max_radius=2).detect(frame):
            if "dilated" in d.meta["noise"]:
                assert d.area > clean[d.source_id]
                grown += 1
            else:
                assert "eroded" in d.meta["noise"] and d.area < clean[d.source_id]
                shrunk += 1
            assert d.box == mask_to_box(d.mask)
    assert grown > 0 and shrunk > 0
    det = _noisy(embedder, boundary_prob=0.5, boundary_width=1).detect(frame)
    mug = next(d for d in det if d.label == "Mug")
    gt = frame.instance == 4
    diff = mug.mask ^ gt
    assert 0 < diff.sum() < gt.sum()
    # flips stay within one pixel of the true boundary
    import cv2

    k = np.ones((3, 3), np.uint8)
    band = cv2.dilate(gt.astype(np.uint8), k).astype(bool) & ~cv2.erode(gt.astype(np.uint8), k).astype(bool)
    assert not (diff & ~band).any()


def test_spurious_and_jitter(embedder):
    det = _noisy(embedder, spurious_rate=3.0, score_jitter=0.1, spurious_max_area_frac=0.005)
    n_sp = 0
    for i in range(10):
        f = make_frame(index=i)
        for d in det.detect(f):
            if d.source_id is None:
                n_sp += 1
                assert d.meta["noise"] == ["spurious"] and 0.3 <= d.score <= 0.7
                assert 25 <= d.area <= 0.005 * 160 * 120 + 40
                assert d.label in det.config.noise.spurious_labels
            else:
                assert 0.05 <= d.score <= 1.0
            d.validate((120, 160))
    assert 15 <= n_sp <= 45  # Poisson(3) over 10 frames


def test_feature_noise_keeps_unit_norm_and_similarity(embedder, frame):
    for sigma in (0.05, 0.3, 1.0):
        dets = _noisy(embedder, feature_noise=sigma).detect(frame)
        cos = [float(d.feature @ embedder.embed_one(d.label)) for d in dets]
        for d in dets:
            assert abs(np.linalg.norm(d.feature) - 1) < 1e-5
        # expected cosine to the clean feature is 1 / sqrt(1 + sigma^2)
        assert np.mean(cos) == pytest.approx(1 / np.sqrt(1 + sigma**2), abs=0.05)
        assert max(cos) < 1.0


def test_make_detector_presets(frame):
    assert make_detector("oracle").name == "oracle"
    noisy = make_detector("oracle-noisy", OracleConfig(noise=OracleNoiseConfig(seed=7)))
    assert noisy.config.noise.seed == 7 and noisy.config.noise.miss_prob == 0.1
    assert make_detector("foundation").name == "foundation"  # lazy: nothing loaded yet
    with pytest.raises(ValueError, match="unknown detector"):
        make_detector("yolo")
    with pytest.raises(ValueError, match="needs an OracleConfig"):
        make_detector("oracle", {"min_mask_area": 3})


def test_oracle_on_rendered_simulator_frames(rendered_frames, embedder):
    det = OracleDetector(OracleConfig(), embedder=embedder)
    noisy = OracleDetector(OracleConfig(noise=OracleNoiseConfig.noisy(seed=0)), embedder=embedder)
    n_objects = 0
    for f in rendered_frames:
        dets = validate_detections(det.detect(f), f)
        expected = {
            oid
            for iid, oid in f.instance_ids.items()
            if object_type(oid) not in ("Floor", "Wall", "Ceiling") and (f.instance == iid).sum() >= 25
        }
        assert {d.source_id for d in dets} == expected
        inv = {v: k for k, v in f.instance_ids.items()}
        for d in dets:
            np.testing.assert_array_equal(d.mask, f.instance == inv[d.source_id])
            assert d.label == object_type(d.source_id)
        n_objects += len(dets)
        validate_detections(noisy.detect(f), f)
    assert n_objects >= 5
