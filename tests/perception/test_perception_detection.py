from __future__ import annotations

import numpy as np
import pytest

from dsg_env.perception.detection import Detection, box_iou, mask_iou, mask_to_box, validate_detections


def _det(mask, feature=None, **kw):
    f = np.zeros(8, np.float32)
    f[0] = 1.0
    return Detection(box=mask_to_box(mask), mask=mask, label=kw.pop("label", "Mug"), score=kw.pop("score", 0.9),
                     feature=f if feature is None else feature, **kw)  # fmt: skip


def test_mask_to_box_is_pixel_edge_box():
    m = np.zeros((10, 12), bool)
    m[2:5, 3:9] = True
    assert mask_to_box(m) == (3.0, 2.0, 9.0, 5.0)
    b = mask_to_box(m)
    assert (b[2] - b[0]) * (b[3] - b[1]) == m.sum()
    with pytest.raises(ValueError, match="empty"):
        mask_to_box(np.zeros((4, 4), bool))


def test_box_and_mask_iou():
    a = np.array([[0, 0, 10, 10], [0, 0, 0, 0]])
    b = np.array([[5, 0, 15, 10]])
    iou = box_iou(a, b)
    assert iou.shape == (2, 1)
    assert iou[0, 0] == pytest.approx(50 / 150)
    assert iou[1, 0] == 0.0
    m1, m2 = np.zeros((4, 4), bool), np.zeros((4, 4), bool)
    m1[:2], m2[1:3] = True, True
    assert mask_iou(m1, m2) == pytest.approx(4 / 12)
    assert mask_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 0.0
    with pytest.raises(ValueError, match="shapes differ"):
        mask_iou(m1, np.zeros((3, 3), bool))


def test_detection_normalises_types_and_validates():
    m = np.zeros((6, 8), np.uint8)
    m[1:3, 2:4] = 1
    d = _det(m)
    assert d.mask.dtype == bool and d.feature.dtype == np.float32 and isinstance(d.box, tuple)
    assert d.area == 4
    d.validate((6, 8))
    with pytest.raises(ValueError, match="does not match the frame"):
        d.validate((5, 8), name="det")
    with pytest.raises(ValueError, match="unit vector"):
        _det(m.astype(bool), feature=np.full(8, 1.0, np.float32)).validate()
    with pytest.raises(ValueError, match="score"):
        _det(m.astype(bool), score=1.5).validate()
    with pytest.raises(ValueError, match="4 values"):
        Detection(box=(0, 0, 1), mask=m, label="x", score=1.0, feature=np.ones(1))
    with pytest.raises(ValueError, match="x1 >= x0"):
        Detection(box=(3, 0, 1, 2), mask=m, label="x", score=1.0, feature=np.ones(1)).validate()


def test_validate_detections_names_frame(frame):
    good = np.zeros((frame.height, frame.width), bool)
    good[:3, :3] = True
    validate_detections([_det(good)], frame)
    bad = np.zeros((10, 10), bool)
    bad[:3, :3] = True
    with pytest.raises(ValueError, match=r"frame 0: detection 1 \('Mug'\): mask shape"):
        validate_detections([_det(good), _det(bad)], frame)
    f16 = np.zeros(16, np.float32)
    f16[0] = 1
    with pytest.raises(ValueError, match="mix feature dimensions"):
        validate_detections([_det(good), _det(good, feature=f16)], frame)
