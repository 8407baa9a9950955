"""Keyframes at the map's resolution: what window optimisation fits and change detection renders against."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dsg_env.geometry import Frame

__all__ = ["Keyframe", "resize_frame", "resize_mask"]


@dataclass
class Keyframe:
    """A keyframe kept for window optimisation, at the map's resolution."""

    index: int
    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32
    K: np.ndarray
    T_wc: np.ndarray
    labels: np.ndarray  # [H, W] int32 map-object id per pixel (0 = background / none)
    stage: int = 0



def resize_frame(frame: Frame, width: int, height: int) -> Frame:
    """The frame at another resolution: RGB by area averaging, depth and ids by nearest, K scaled."""
    H, W = frame.depth.shape
    if (W, H) == (width, height):
        return frame
    sx, sy = width / W, height / H
    K = np.asarray(frame.K, dtype=np.float64).copy()
    K[0] *= sx
    K[1] *= sy
    rgb = cv2.resize(frame.rgb, (width, height), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(frame.depth.astype(np.float32), (width, height), interpolation=cv2.INTER_NEAREST)
    inst = None
    if frame.instance is not None:
        inst = cv2.resize(frame.instance.astype(np.int32), (width, height), interpolation=cv2.INTER_NEAREST)
    return Frame(rgb, depth, K, frame.T_wc, frame.index, inst, dict(frame.instance_ids), dict(frame.meta))


def resize_mask(mask: np.ndarray, width: int, height: int) -> np.ndarray:
    if mask.shape == (height, width):
        return mask
    return cv2.resize(mask.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST).astype(bool)
