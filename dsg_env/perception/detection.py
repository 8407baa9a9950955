"""The detection record every detector returns, its validation, and small 2D box / mask helpers.

Box convention: ``(x0, y0, x1, y1)`` floats in continuous pixel coordinates, x along columns and y
along rows, row 0 at the top. Pixel ``(row r, col c)`` covers ``[c, c + 1) x [r, r + 1)``, so the
tight box of a mask is ``(min col, min row, max col + 1, max row + 1)`` and ``x1 - x0`` is its width
in pixels. Detector boxes (GroundingDINO) live in the same continuous frame, ``0 <= x <= W``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from dsg_env.geometry import Frame

__all__ = [
    "Detection",
    "Detector",
    "box_area",
    "box_iou",
    "mask_iou",
    "mask_to_box",
    "validate_detections",
]

FEATURE_NORM_ATOL = 1e-3


@dataclass(eq=False)
class Detection:
    """One detected object instance in one frame.

    Attributes:
        box: ``(x0, y0, x1, y1)`` float pixel box, continuous coordinates (see the module docstring).
        mask: ``[H, W]`` bool instance mask of the frame it came from.
        label: class name; AI2-THOR object types (``"CoffeeTable"``) for the oracle and for the
            foundation path's default class list. Compare labels with
            :func:`dsg_env.perception.text.label_similarity`, not ``==``.
        score: detector confidence in ``[0, 1]``.
        feature: ``[F]`` float32 unit vector (text embedding of the label for the oracle, CLIP
            image embedding of the masked crop for the foundation path); dims differ by detector.
        source_id: ground-truth object id (``Type|+x.xx|+y.yy|+z.zz``) for oracle detections,
            ``None`` otherwise (spurious or model detections). For debugging and evaluation only:
            the map must never associate by it.
        meta: free-form extras (e.g. ``"noise"`` tags of the oracle, ``"raw_label"`` of the model).
    """

    box: tuple[float, float, float, float]
    mask: np.ndarray
    label: str
    score: float
    feature: np.ndarray
    source_id: str | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        b = tuple(float(v) for v in np.asarray(self.box, dtype=np.float64).reshape(-1))
        if len(b) != 4:
            raise ValueError(f"Detection box must have 4 values (x0, y0, x1, y1), got {len(b)}")
        self.box = b  # type: ignore[assignment]
        self.mask = np.asarray(self.mask, dtype=bool)
        self.feature = np.asarray(self.feature, dtype=np.float32).reshape(-1)
        self.score = float(self.score)
        self.label = str(self.label)

    @property
    def area(self) -> int:
        """Number of mask pixels."""
        return int(np.count_nonzero(self.mask))

    @property
    def box_array(self) -> np.ndarray:
        """``[4]`` float64 box."""
        return np.asarray(self.box, dtype=np.float64)

    def validate(self, image_shape: tuple[int, int] | None = None, name: str = "detection") -> Detection:
        """Check the record; raise ``ValueError`` naming ``name`` and the problem.

        Args:
            image_shape: ``(H, W)`` the mask must have (the frame's size), or ``None`` to skip.
            name: how the error names this detection.
        """
        if self.mask.ndim != 2:
            raise ValueError(f"{name}: mask must be [H, W], got shape {self.mask.shape}")
        if image_shape is not None and tuple(self.mask.shape) != tuple(image_shape):
            raise ValueError(
                f"{name}: mask shape {self.mask.shape} does not match the frame {tuple(image_shape)}"
            )
        x0, y0, x1, y1 = self.box
        if not np.all(np.isfinite(self.box)) or x1 < x0 or y1 < y0:
            raise ValueError(
                f"{name}: box must be finite (x0, y0, x1, y1) with x1 >= x0, y1 >= y0, got {self.box}"
            )
        if not (0.0 <= self.score <= 1.0) or not np.isfinite(self.score):
            raise ValueError(f"{name}: score must be in [0, 1], got {self.score}")
        if self.feature.ndim != 1 or self.feature.size == 0:
            raise ValueError(
                f"{name}: feature must be a non-empty [F] vector, got shape {self.feature.shape}"
            )
        if not np.all(np.isfinite(self.feature)):
            raise ValueError(f"{name}: feature contains NaN or inf")
        n = float(np.linalg.norm(self.feature))
        if abs(n - 1.0) > FEATURE_NORM_ATOL:
            raise ValueError(f"{name}: feature must be a unit vector, got norm {n:.4f}")
        if not self.label:
            raise ValueError(f"{name}: label is empty")
        return self


def validate_detections(detections: list[Detection], frame: Frame) -> list[Detection]:
    """Validate every detection against ``frame`` (mask size, box, score, unit feature, one dim).

    Raises:
        ValueError: naming the frame index, the detection's position and label, and the problem.
    """
    H, W = int(frame.rgb.shape[0]), int(frame.rgb.shape[1])
    dims = set()
    for i, d in enumerate(detections):
        d.validate((H, W), name=f"frame {frame.index}: detection {i} ({d.label!r})")
        dims.add(d.feature.size)
    if len(dims) > 1:
        raise ValueError(f"frame {frame.index}: detections mix feature dimensions {sorted(dims)}")
    return detections


@runtime_checkable
class Detector(Protocol):
    """Anything that turns a :class:`~dsg_env.geometry.Frame` into detections.

    ``name`` records which detector produced a result (written into results and maps).
    """

    name: str

    def detect(self, frame: Frame) -> list[Detection]:
        """Detections of one frame; masks are ``[frame.height, frame.width]``."""
        ...


# ---------------------------------------------------------------------------------------------
# 2D helpers
# ---------------------------------------------------------------------------------------------
def mask_to_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    """Tight box of a ``[H, W]`` bool mask: ``(min col, min row, max col + 1, max row + 1)``.

    Raises:
        ValueError: if the mask is empty or not 2D.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be [H, W], got shape {mask.shape}")
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise ValueError("mask_to_box: mask is empty")
    return float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1)


def box_area(boxes: np.ndarray) -> np.ndarray:
    """Areas of ``[N, 4]`` boxes (0 for degenerate ones)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of ``[A, 4]`` and ``[B, 4]`` boxes -> ``[A, B]`` (0 where the union is empty)."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two same-shape bool masks (0 when both are empty)."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"mask_iou: shapes differ {a.shape} vs {b.shape}")
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0
