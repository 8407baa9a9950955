"""Scenes for change-detection tests: the built-in simulator (a relocated kettle) and the box scene."""

from __future__ import annotations

import numpy as np
import pytest

from dsg_env.geometry import look_at
from dsg_env.pipeline import DSG, DSGConfig

from ..mapping.conftest import BoxScene, detections, poses  # noqa: F401  (re-exported for the tests)


class BoxDetector:
    """Oracle detections of the box scene (labels Box / Bin, fixed text-like features)."""

    name = "boxes"

    def detect(self, frame):
        return detections(frame, {k: lab for k, lab in {1: "Box", 2: "Bin", 3: "Crate"}.items()
                                  if (frame.instance == k).any()})


def run_stages(cfg: DSGConfig, stage1, stage2, detector=None) -> tuple[DSG, list]:
    """Stage 1 then a revisit; returns the builder and the stage-2 update reports."""
    d = DSG(cfg, detector=detector)
    d.run_stage(stage1, graph=False)
    reports = []
    d.run_stage(stage2, graph=False, on_update=lambda f, rep: reports.append(rep))
    return d, reports


@pytest.fixture(scope="session")
def kettle_relocation():
    """FloorPlan1 at 160x120: the kettle moves from a counter to the dining table (relocation seed 21).

    Stage 1 and stage 2 replay the same six views: three of the old place, three of the new one.
    """
    from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

    sim = BuiltinSimulator(BuiltinConfig(width=160, height=120))
    sim.reset("FloorPlan1", seed=0)
    reach = sim.reachable_positions()
    oid = "Kettle|+00.81|+01.02|+00.17"
    old = next(o for o in sim.objects() if o.object_id == oid)
    rel = sim.relocate(n=1, seed=21)
    assert [r.object_id for r in rel] == [oid]
    new = next(o for o in sim.objects() if o.object_id == oid)

    def views(target, k=3):
        d = np.linalg.norm(reach[:, :2] - target[:2], axis=1)
        cand = reach[(d > 0.5) & (d < 1.2)]
        cand = cand[np.argsort(np.linalg.norm(cand[:, :2] - target[:2], axis=1))]
        sel = cand[np.linspace(0, len(cand) - 1, k).astype(int)]
        return [look_at([p[0], p[1], 1.4], target + [0.3 * np.cos(i), 0.3 * np.sin(i), 0]) for i, p in enumerate(sel)]

    path = views(old.position) + views(new.position)
    sim.set_object_poses([{"objectId": oid, "position": old.position, "yaw_deg": old.yaw_deg}])
    stage1 = [sim.render_pose(T) for T in path]
    sim.set_object_poses([{"objectId": oid, "position": new.position, "yaw_deg": new.yaw_deg}])
    stage2 = [sim.render_pose(T) for T in path]
    for i, f in enumerate(stage1 + stage2):
        f.index = i
    return {"stage1": stage1, "stage2": stage2, "old": old, "new": new}
