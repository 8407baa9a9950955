"""Synthetic labelled frames for the perception tests (no simulator needed)."""

from __future__ import annotations

import numpy as np

from dsg_env.geometry import Frame, intrinsics_from_fov

# instance id -> (object id, (row0, row1, col0, col1), colour)
SCENE_160 = {
    1: ("Floor|+00.00|+00.00|+00.00", (80, 120, 0, 160), (150, 120, 90)),
    2: ("Wall|+00.00|+01.25|+02.00", (0, 80, 0, 160), (220, 220, 210)),
    3: ("CoffeeTable|+01.00|+00.40|+00.50", (60, 100, 30, 130), (120, 70, 30)),
    4: ("Mug|+01.10|+00.85|+00.52", (45, 60, 40, 52), (40, 90, 160)),
    5: ("Sofa|-01.00|+00.50|+01.50", (30, 75, 110, 158), (60, 110, 60)),
    6: ("Apple|+00.90|+00.84|+00.40", (52, 60, 70, 78), (200, 30, 30)),
    7: ("Book|+00.70|+00.82|+00.45", (56, 60, 90, 100), (30, 30, 120)),  # 40 px
    8: ("Pen|+00.60|+00.82|+00.45", (57, 60, 104, 107), (10, 10, 10)),  # 9 px: below min area
}


def make_frame(height: int = 120, width: int = 160, index: int = 0, scene=None) -> Frame:
    """A painted frame whose instance image holds rectangles of the scene (later ones on top)."""
    scene = SCENE_160 if scene is None else scene
    sy, sx = height / 120.0, width / 160.0
    rgb = np.zeros((height, width, 3), dtype=np.uint8)
    inst = np.zeros((height, width), dtype=np.int32)
    ids = {}
    for iid, (oid, (r0, r1, c0, c1), col) in scene.items():
        rr0, rr1 = int(round(r0 * sy)), int(round(r1 * sy))
        cc0, cc1 = int(round(c0 * sx)), int(round(c1 * sx))
        rgb[rr0:rr1, cc0:cc1] = col
        inst[rr0:rr1, cc0:cc1] = iid
        ids[iid] = oid
    rng = np.random.default_rng(index)
    rgb = np.clip(rgb.astype(np.int16) + rng.integers(-8, 9, rgb.shape), 0, 255).astype(np.uint8)
    depth = np.full((height, width), 2.0, dtype=np.float32)
    return Frame(
        rgb=rgb,
        depth=depth,
        K=intrinsics_from_fov(width, height, 90.0),
        T_wc=np.eye(4),
        index=index,
        instance=inst,
        instance_ids=ids,
    )
