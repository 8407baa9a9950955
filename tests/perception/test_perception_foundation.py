"""GroundingDINO -> SAM -> CLIP on tiny randomly initialised checkpoints (no weights downloaded)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from _perception_frames import make_frame

pytest.importorskip("transformers")
import torch  # noqa: E402

from dsg_env.perception import make_detector  # noqa: E402
from dsg_env.perception.detection import box_iou, mask_to_box, validate_detections  # noqa: E402
from dsg_env.perception.foundation import FoundationConfig, FoundationDetector  # noqa: E402
from dsg_env.perception.postprocess import (  # noqa: E402
    batched_nms,
    build_prompts,
    crop_with_mask,
    grounded_postprocess,
    nms,
    refine_mask,
)

CLASSES = ("CoffeeTable", "Mug", "Sofa", "Apple", "Book", "coffee table")


@pytest.fixture(scope="module")
def tiny_paths(tmp_path_factory):
    from dsg_env.perception.tiny import build_tiny_models

    return build_tiny_models(tmp_path_factory.mktemp("tiny_foundation"), CLASSES)


@pytest.fixture(scope="module")
def detector(tiny_paths):
    cfg = FoundationConfig(
        classes=CLASSES, device="cpu", min_mask_area=4, min_mask_box_iou=0.05, **tiny_paths
    )
    return FoundationDetector(cfg).load()


# ---------------------------------------------------------------------------------------------
# pure pre/post-processing
# ---------------------------------------------------------------------------------------------
def test_build_prompts_maps_tokens_to_classes(detector):
    tok = detector.det_processor.tokenizer
    (chunk,) = build_prompts(CLASSES, tok, 64)
    assert chunk.text == "coffee table. mug. sofa. apple. book."
    assert chunk.class_indices == [0, 1, 2, 3, 4]  # the duplicate "coffee table" is dropped
    ids = tok(chunk.text)["input_ids"]
    words = tok.convert_ids_to_tokens(ids)
    assert words == [
        "[CLS]",
        "coffee",
        "table",
        ".",
        "mug",
        ".",
        "sofa",
        ".",
        "apple",
        ".",
        "book",
        ".",
        "[SEP]",
    ]
    assert chunk.token_class.tolist() == [-1, 0, 0, -1, 1, -1, 2, -1, 3, -1, 4, -1, -1]

    chunks = build_prompts(CLASSES, tok, 8)
    assert len(chunks) > 1
    assert sorted(i for c in chunks for i in c.class_indices) == [0, 1, 2, 3, 4]
    assert all(len(c.token_class) <= 8 for c in chunks)
    with pytest.raises(ValueError, match="alone exceeds"):
        build_prompts(["CoffeeTable"], tok, 3)


def test_grounded_postprocess_thresholds_and_labels():
    token_class = np.array([-1, 0, 0, -1, 1, -1, -1])  # [CLS] coffee table . mug . [SEP]
    L = 10
    logits = torch.full((4, L), -10.0)
    logits[0, 2] = 3.0  # table token, p=0.95 -> class 0
    logits[1, 4] = 0.0  # mug, p=0.5 -> class 1 at box 0.35 / text 0.25
    logits[1, 1] = -0.5  # coffee, p=0.38, below mug
    logits[2, 3] = 5.0  # only the "." separator is confident: score passes, no class token -> dropped
    logits[3, 1] = -1.0  # p=0.27 below box threshold
    boxes = torch.tensor(
        [[0.5, 0.5, 0.2, 0.4], [0.1, 0.1, 0.4, 0.4], [0.5, 0.5, 0.1, 0.1], [0.5, 0.5, 0.1, 0.1]]
    )
    b, s, c = grounded_postprocess(logits, boxes, token_class, (100, 200), 0.35, 0.25)
    assert b.dtype == torch.float32 and c.dtype == torch.int64
    assert c.tolist() == [0, 1]
    np.testing.assert_allclose(s.numpy(), torch.sigmoid(torch.tensor([3.0, 0.0])).numpy(), rtol=1e-6)
    # cxcywh -> xyxy in pixels, the second box clipped at the image's top-left corner
    np.testing.assert_allclose(b.numpy(), [[80, 30, 120, 70], [0, 0, 60, 30]], atol=1e-4)
    # a higher text threshold leaves the mug box without a label
    _, _, c2 = grounded_postprocess(logits, boxes, token_class, (100, 200), 0.35, 0.6)
    assert c2.tolist() == [0]
    # a box fully outside the image is degenerate after clipping
    out = torch.tensor([[1.5, 0.5, 0.2, 0.2]])
    assert len(grounded_postprocess(logits[:1], out, token_class, (100, 200), 0.35, 0.25)[0]) == 0


def test_postprocess_agrees_with_transformers(detector):
    from PIL import Image

    frame = make_frame()
    chunk = detector.prompts[0]
    inputs = detector.det_processor(images=Image.fromarray(frame.rgb), text=chunk.text, return_tensors="pt")
    with torch.inference_mode():
        out = detector.det_model(**inputs)
    thr = 0.3
    ref = detector.det_processor.post_process_grounded_object_detection(
        out, inputs["input_ids"], threshold=thr, text_threshold=0.0, target_sizes=[(120, 160)]
    )[0]
    b, s, _ = grounded_postprocess(out.logits[0], out.pred_boxes[0], chunk.token_class, (120, 160), thr, 0.0)
    rb = ref["boxes"].clone()
    rb[:, 0::2] = rb[:, 0::2].clamp(0, 160)
    rb[:, 1::2] = rb[:, 1::2].clamp(0, 120)
    ok = (rb[:, 2] > rb[:, 0]) & (rb[:, 3] > rb[:, 1])
    assert len(b) == int(ok.sum()) > 0
    np.testing.assert_allclose(b.numpy(), rb[ok].numpy(), atol=1e-3)
    np.testing.assert_allclose(s.numpy(), ref["scores"][ok].numpy(), atol=1e-6)


def _nms_reference(boxes, scores, thr):
    order = np.argsort(-scores, kind="stable")
    keep = []
    for i in order:
        if all(box_iou(boxes[i : i + 1], boxes[j : j + 1])[0, 0] <= thr for j in keep):
            keep.append(int(i))
    return keep


def test_nms_matches_reference():
    rng = np.random.default_rng(0)
    for _ in range(5):
        xy = rng.uniform(0, 50, (40, 2))
        wh = rng.uniform(5, 30, (40, 2))
        boxes = np.concatenate([xy, xy + wh], 1)
        scores = rng.random(40)
        for thr in (0.3, 0.5, 0.7):
            got = nms(torch.tensor(boxes), torch.tensor(scores), thr).tolist()
            assert got == _nms_reference(boxes, scores, thr)
    assert nms(torch.zeros((0, 4)), torch.zeros(0), 0.5).numel() == 0


def test_batched_nms_is_class_aware():
    boxes = torch.tensor([[0.0, 0, 10, 10], [1, 1, 10, 10], [0, 0, 10, 10]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert nms(boxes, scores, 0.5).tolist() == [0]
    assert batched_nms(boxes, scores, torch.tensor([0, 0, 1]), 0.5).tolist() == [0, 2]


def test_refine_mask_box_consistency():
    H, W = 60, 80
    det = (20.0, 10.0, 40.0, 30.0)
    m = np.zeros((H, W), bool)
    m[10:30, 20:40] = True
    m[10:30, 40:70] = True  # SAM leaked into the neighbour on the right
    r = refine_mask(m, det, min_area=10, margin=0.1, min_box_iou=0.5)
    assert r is not None and mask_to_box(r) == (20.0, 10.0, 42.0, 30.0)  # clipped at x1 + 0.1 * w
    assert not r[:, 42:].any()
    far = np.zeros((H, W), bool)
    far[50:60, 0:10] = True
    assert refine_mask(far, det, 10, 0.1, 0.3) is None  # nothing inside the box
    thin = np.zeros((H, W), bool)
    thin[10:30, 20:22] = True  # 40 px, tight box IoU 0.1 with the detector box
    assert refine_mask(thin, det, 10, 0.1, 0.3) is None
    assert refine_mask(thin, det, 10, 0.1, 0.05) is not None
    assert refine_mask(thin, det, 41, 0.1, 0.0) is None  # below min area
    two = np.zeros((H, W), bool)
    two[10:30, 20:35] = True
    two[12:14, 37:39] = True
    r = refine_mask(two, det, 1, 0.1, 0.0, keep_largest_component=True)
    assert r.sum() == 300


def test_crop_with_mask_pads_and_blanks():
    rgb = np.full((50, 60, 3), 200, np.uint8)
    mask = np.zeros((50, 60), bool)
    mask[10:20, 10:30] = True
    crop = crop_with_mask(rgb, mask, mask_to_box(mask), padding=0.1, padding_px=2, background=(1, 2, 3))
    assert crop.shape == (10 + 2 * 3, 20 + 2 * 4, 3) and crop.dtype == np.uint8
    assert (crop[3:13, 4:24] == 200).all() and (crop[0, 0] == [1, 2, 3]).all()
    edge = np.zeros((50, 60), bool)
    edge[0:5, 55:60] = True
    # pad 0.5 * 5 + 4 = 6.5 px: columns 48..60 and rows 0..12, clipped at the image border
    assert crop_with_mask(rgb, edge, mask_to_box(edge), 0.5, 4).shape == (12, 12, 3)


# ---------------------------------------------------------------------------------------------
# the full path
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("size", [(120, 160), (90, 120)])
def test_full_path_on_a_frame(detector, size):
    frame = make_frame(*size)
    cfg = detector.config
    dets = detector.detect(frame)
    assert len(dets) > 0
    validate_detections(dets, frame)
    scores = [d.score for d in dets]
    assert scores == sorted(scores, reverse=True) and min(scores) > cfg.box_threshold
    for d in dets:
        assert d.mask.shape == size and d.mask.dtype == bool
        assert d.feature.shape == (16,) and d.feature.dtype == np.float32
        assert d.label in CLASSES[:5] and d.source_id is None
        assert d.box == mask_to_box(d.mask)  # the box follows the refined mask
        assert d.area >= cfg.min_mask_area
        x0, y0, x1, y1 = d.meta["det_box"]
        mx, my = cfg.mask_box_margin * (x1 - x0), cfg.mask_box_margin * (y1 - y0)
        rows, cols = np.nonzero(d.mask)
        assert cols.min() >= np.floor(x0 - mx) and cols.max() < np.ceil(x1 + mx)
        assert rows.min() >= np.floor(y0 - my) and rows.max() < np.ceil(y1 + my)
        assert box_iou([d.box], [d.meta["det_box"]])[0, 0] >= cfg.min_mask_box_iou
        assert np.isfinite(d.meta["sam_iou"])
    # features are CLIP's of the masked crop: recomputing one gives the same vector
    d = dets[0]
    again = detector.embed_crops(frame.rgb, d.mask[None], [d.box])[0]
    np.testing.assert_allclose(again, d.feature, atol=1e-5)
    assert set(detector.timings) == {"detect", "segment", "embed"}


def test_segment_picks_best_candidate_and_batches(detector):
    from PIL import Image

    rgb = make_frame().rgb
    boxes = np.array([[30, 60, 130, 100], [40, 45, 52, 60], [110, 30, 158, 75]], dtype=np.float32)
    masks, ious = detector.segment(rgb, boxes)
    assert masks.shape == (3, 120, 160) and masks.dtype == bool and ious.dtype == np.float32
    proc, sam = detector.sam_processor, detector.sam_model
    inputs = proc(images=Image.fromarray(rgb), input_boxes=[boxes.tolist()], return_tensors="pt")
    with torch.inference_mode():
        out = sam(
            pixel_values=inputs["pixel_values"],
            input_boxes=inputs["input_boxes"].float(),
            multimask_output=True,
        )
    cand = proc.image_processor.post_process_masks(
        out.pred_masks, inputs["original_sizes"], inputs["reshaped_input_sizes"]
    )[0]
    assert cand.shape == (3, 3, 120, 160)  # three candidates per box
    best = out.iou_scores[0].argmax(-1)
    for i in range(3):
        np.testing.assert_array_equal(masks[i], cand[i, best[i]].numpy())
        assert ious[i] == pytest.approx(float(out.iou_scores[0, i].max()), abs=1e-5)
    old = detector.config
    detector.config = dataclasses.replace(old, sam_batch=1)
    try:
        m1, i1 = detector.segment(rgb, boxes)
    finally:
        detector.config = old
    np.testing.assert_array_equal(m1, masks)
    np.testing.assert_allclose(i1, ious, atol=1e-5)


def test_thresholds_filter_boxes(detector):
    rgb = make_frame().rgb
    original = detector.config
    base = dataclasses.replace(original, max_detections=1000, nms_iou=1.0)
    counts = []
    for thr in (0.0, 0.05, 0.5, 0.98):  # the tiny model's scores spread over (0, 1)
        detector.config = dataclasses.replace(base, box_threshold=thr)
        _, s, _ = detector.detect_boxes(rgb)
        assert (s > thr).all()
        counts.append(len(s))
    detector.config = dataclasses.replace(base, box_threshold=0.35, max_detections=2)
    assert len(detector.detect_boxes(rgb)[0]) <= 2
    detector.config = dataclasses.replace(base, box_threshold=1.0)
    assert detector.detect(make_frame()) == [] and detector.timings["segment"] == 0.0
    detector.config = dataclasses.replace(base, box_threshold=0.35, min_mask_area=10**6)
    assert detector.detect(make_frame()) == []  # every mask below the minimum area
    detector.config = original
    assert counts == sorted(counts, reverse=True) and counts[0] > counts[-1]


def test_make_detector_and_load_errors(tiny_paths, tmp_path):
    det = make_detector("foundation", FoundationConfig(classes=("Mug",), device="cpu", **tiny_paths))
    assert det.detect(make_frame()) is not None
    bad = FoundationDetector(FoundationConfig(detector_model=str(tmp_path / "nope"), device="cpu"))
    with pytest.raises(OSError, match="could not load the GroundingDINO processor from .*nope"):
        bad.load()
    with pytest.raises(ValueError, match="classes is empty"):
        FoundationConfig(classes=())
    with pytest.raises(ValueError, match="rgb must be"):
        det.detect(dataclasses.replace(make_frame(), rgb=np.zeros((120, 160), np.uint8)))


def test_importing_perception_is_lazy():
    code = (
        "import sys, dsg_env.perception as p; p.make_detector('foundation'); "
        "assert 'transformers' not in sys.modules and 'sentence_transformers' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_full_path_on_a_rendered_frame(detector, rendered_frames):
    frame = rendered_frames[0]
    dets = detector.detect(frame)
    validate_detections(dets, frame)
    assert len(dets) > 0
    for d in dets:
        assert d.box == mask_to_box(d.mask) and d.feature.shape == (16,)


def test_many_classes_are_split_over_prompts(tiny_paths):
    from dsg_env.perception.foundation import DEFAULT_CLASSES

    classes = DEFAULT_CLASSES[
        :16
    ]  # words outside the tiny vocabulary tokenize to [UNK]: still one token each
    det = FoundationDetector(
        FoundationConfig(classes=classes, device="cpu", box_threshold=0.05, **tiny_paths)
    )
    det.load()
    assert len(det.prompts) > 1  # the tiny text encoder takes 32 tokens
    assert sorted(i for p in det.prompts for i in p.class_indices) == list(range(16))
    boxes, scores, cls = det.detect_boxes(make_frame().rgb)
    assert len(boxes) > 0 and set(cls.tolist()) <= set(range(16))
    chunk_of = {i: k for k, p in enumerate(det.prompts) for i in p.class_indices}
    assert len({chunk_of[c] for c in cls.tolist()}) > 1  # detections come from several prompts
