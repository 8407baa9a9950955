"""The optimal virtual viewpoint (Eqs. 7-13): the loss decreases and the uncertain object's coverage rises."""

import numpy as np
import torch

from dsg_env.change.config import OptimalViewConfig
from dsg_env.change.optimal_view import frustum_loss, visibility_scores
from dsg_env.change.pose_validity import is_valid
from dsg_env.change.viewpoint_search import render_mask_of, search_viewpoint
from dsg_env.geometry import intrinsics_from_fov, look_at, world_to_camera
from dsg_env.mapping import MapConfig, SemanticGaussianMap

from ..mapping.conftest import H, W
from .conftest import BoxDetector, BoxScene, poses


def test_visibility_score_eq11_inside_and_outside():
    K = torch.as_tensor(intrinsics_from_fov(W, H, 90.0))
    T = look_at([0, 0, 1], [2, 0, 1])
    view = torch.as_tensor(np.linalg.inv(T))
    pts = torch.tensor([[2.0, 0.0, 1.0], [2.0, 5.0, 1.0], [-2.0, 0.0, 1.0]], dtype=torch.float64)
    s = visibility_scores(pts, view, K, W, H, 0.1)
    assert s[0] > 0.99 and s[1] < 0.01 and s[2] < 0.01  # centre, far outside, behind
    lc = frustum_loss([pts[:1]], view, K, W, H, 0.1)
    lo = frustum_loss([pts[1:2]], view, K, W, H, 0.1)
    assert float(lc) < 1e-3 and float(lo) > 0.9  # Eq. 12: (1 - mean s)^2


def test_search_raises_coverage_and_lowers_the_loss():
    sc = BoxScene()
    m = SemanticGaussianMap(MapConfig(width=W, height=H))
    det = BoxDetector()
    for i, T in enumerate(poses(3)):
        f = sc.render(T, i)
        m.update(f, det.detect(f))
    box = next(o for o in m.objects_by_id if m.objects_by_id[o].label == "Box")
    K = intrinsics_from_fov(W, H, 90.0)
    start = look_at([0.6, -0.3, 1.0], [2.0, 2.2, 0.2])  # the box cut by the right border
    cfg = OptimalViewConfig()
    res = search_viewpoint(m.store, [box], K, W, H, start, cfg, 0.0, "auto")
    assert res.losses[-1] < res.losses[0]
    assert res.coverage_end > res.coverage_start and res.in_view_end > res.in_view_start
    m0 = render_mask_of(m.store, box, K, W, H, start, "auto").sum()
    m1 = render_mask_of(m.store, box, K, W, H, res.T_wc, "auto").sum()
    assert m1 > m0
    assert is_valid(res.T_wc, m.store.means.detach().numpy(), 0.0, cfg)
    # the virtual camera stays a proper camera: rotation orthonormal, near the start
    R = res.T_wc[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    assert np.linalg.norm(res.T_wc[:3, 3] - start[:3, 3]) <= cfg.max_travel + 1e-6
    assert world_to_camera(np.array([[2.0, -0.3, 0.2]]), res.T_wc)[0, 2] > 0  # the box is in front
