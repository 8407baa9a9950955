"""The paper's Fig. 3 claim on a constructed case: optimise-then-render (and the optimal view) keeps a
poorly reconstructed, unchanged object that DynamicGSG's render-before-optimise rule deletes.

Stage 1 sees the boxes through a noisy depth sensor (sigma 10 cm) and optimises only 4 iterations per
keyframe, so the Gaussians are scattered; stage 2 looks from the side with clean depth. Nothing moved.
"""

import numpy as np

from dsg_env.change.config import ChangeConfig, CurrentViewConfig
from dsg_env.change.states import UNCERTAIN
from dsg_env.geometry import look_at
from dsg_env.mapping import MapConfig
from dsg_env.pipeline import DSGConfig

from ..mapping.conftest import H, W
from .conftest import BoxDetector, BoxScene, poses, run_stages


def _frames():
    sc = BoxScene()
    rng = np.random.default_rng(0)
    s1 = [sc.render(T, i) for i, T in enumerate(poses(3))]
    for f in s1:
        f.depth = np.where(f.depth > 0, f.depth + rng.normal(0, 0.1, f.depth.shape), 0).astype(np.float32)
    s2 = [sc.render(look_at([1.0 + 0.1 * k, -1.6, 1.0], [2.0, -0.3, 0.2]), 10 + k) for k in range(2)]
    return s1, s2


def _cfg(method):
    # DSG gets DynamicGSG's size guard and mask threshold here, so both judge the same objects and the
    # difference is the update rule alone (render before vs optimise then render + the optimal view)
    cur = CurrentViewConfig(trust_matched=False, min_mask_fraction=2000 / (640 * 480), mask_threshold=0.5)
    cfg = DSGConfig(method=method, map=MapConfig(width=W, height=H), change=ChangeConfig(current=cur))
    cfg.map.optim.iterations = 4
    # seeds at the normal stride: with stride-1 seeding of small masks the noisy-depth seeds are so dense that
    # 4 iterations leave the Box's optimised current view at SSIM 0.27, and DSG removes it as well
    cfg.map.seeding.small_object_fraction = 0.0
    cfg.map.seeding.thickness = 1.0  # isotropic blobs: the poorer reconstruction the case is built on
    return cfg


def test_dynamicgsg_deletes_a_poorly_reconstructed_unchanged_object_dsg_keeps_it():
    s1, s2 = _frames()
    dyn, dyn_reps = run_stages(_cfg("dynamicgsg"), s1, s2, BoxDetector())
    assert [r["label"] for r in dyn.map.removed] == ["Bin"]  # SSIM of the stale render < 0.15
    low = [c.score for r in dyn_reps for c in r.change.checks.values() if c.score is not None and c.score < 0.15]
    assert low

    dsg, reps = run_stages(_cfg("dsg"), s1, s2, BoxDetector())
    assert dsg.map.removed == []
    labels = {o: ob.label for o, ob in dsg.map.objects_by_id.items() if ob.first_seen < 10}
    assert sorted(labels.values()) == ["Bin", "Box"]  # both stage-1 objects survive the revisit
    # the Box: after optimisation the current view is Uncertain, the optimal view settles it as Stable
    box = next(o for o, lab in labels.items() if lab == "Box")
    first = reps[0].change
    assert first.checks[box].state == UNCERTAIN
    assert first.optimal[box] > 0.9 and dsg.map.objects_by_id[box].state == "stable"
