"""Stage-2 nuisances of the ``realistic`` Dyn-THOR variant: what changes between two real visits
besides the objects.

Applied to the second stage only (the first stage is the clean reference), all randomness from a
``numpy.random.Generator`` seeded by the sequence:

- **Lighting** (per stage): the renderer's ambient term is changed (``ambient_range``), and a
  smooth multiplicative illumination field (a random linear gradient across the image plus a
  radial falloff, ``gradient_strength`` / ``vignetting``) stands in for a moved or dimmed lamp.
- **Exposure and white balance** (per stage, with a small per-frame jitter): a global gain in
  linear light (``exposure_range``), per-channel gains (``white_balance_std``) and a gamma change
  (``gamma_range``); pixels are converted sRGB -> linear -> sRGB around them.
- **Depth noise and holes** (per frame): axial noise ``sigma(z) = a + b (z - 0.4)^2`` metres
  (Nguyen et al., 3DIMPVT 2012, Kinect model), invalid pixels at depth discontinuities
  (``edge_hole_prob`` of the pixels whose neighbours jump by more than ``edge_jump``), random
  pixel dropout and a few elliptical hole blobs; depth beyond ``max_depth`` is invalid.
- **Pose noise** (per frame): the *recorded* pose is the true pose perturbed by a random rotation
  (``pose_rot_std_deg``) and translation (``pose_trans_std``); images are rendered from the true
  pose, which the files keep as ``T_wc_gt``.
- **Motion blur** (a fraction ``blur_prob`` of the frames): a linear kernel along the image motion
  of the frame centre between the previous and the current keyframe, ``blur_exposure`` of that
  motion long (at most ``blur_max_px``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["NuisanceConfig", "StageNuisance", "depth_noise", "motion_blur", "perturb_pose", "photometric"]


@dataclass(frozen=True)
class NuisanceConfig:
    """Strengths of the stage-2 nuisances (see the module docstring)."""

    ambient_range: tuple[float, float] = (0.2, 0.45)
    gradient_strength: float = 0.25
    vignetting: float = 0.2
    exposure_range: tuple[float, float] = (0.7, 1.35)
    exposure_jitter: float = 0.03
    white_balance_std: float = 0.06
    gamma_range: tuple[float, float] = (0.9, 1.1)
    depth_noise_a: float = 0.0012
    depth_noise_b: float = 0.0019
    edge_jump: float = 0.1
    edge_hole_prob: float = 0.5
    dropout: float = 0.005
    hole_blobs: int = 2
    max_depth: float = 8.0
    pose_rot_std_deg: float = 0.3
    pose_trans_std: float = 0.01
    blur_prob: float = 0.3
    blur_exposure: float = 0.15
    blur_max_px: float = 9.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class StageNuisance:
    """The per-stage draws: lighting, exposure, white balance, gamma, illumination gradient."""

    ambient: float
    exposure: float
    wb_gains: tuple[float, float, float]
    gamma: float
    gradient: tuple[float, float]

    @classmethod
    def sample(cls, rng: np.random.Generator, cfg: NuisanceConfig) -> StageNuisance:
        amb = float(rng.uniform(*cfg.ambient_range))
        exp = float(rng.uniform(*cfg.exposure_range))
        wb = np.clip(1.0 + cfg.white_balance_std * rng.standard_normal(3), 0.7, 1.3)
        gam = float(rng.uniform(*cfg.gamma_range))
        ang = float(rng.uniform(0, 2 * np.pi))
        return cls(round(amb, 4), round(exp, 4), tuple(round(float(g), 4) for g in wb), round(gam, 4),
                   (round(cfg.gradient_strength * np.cos(ang), 4), round(cfg.gradient_strength * np.sin(ang), 4)))

    def to_dict(self) -> dict:
        return asdict(self)


def _srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def _linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def photometric(rgb: np.ndarray, stage: StageNuisance, cfg: NuisanceConfig, rng: np.random.Generator) -> np.ndarray:
    """Exposure, white balance, gamma and the illumination field applied to ``[H, W, 3]`` uint8 RGB."""
    H, W = rgb.shape[:2]
    lin = _srgb_to_linear(rgb.astype(np.float32) / 255.0)
    gain = stage.exposure * (1.0 + cfg.exposure_jitter * float(rng.standard_normal()))
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    un, vn = (u + 0.5) / W - 0.5, (v + 0.5) / H - 0.5
    field = 1.0 + stage.gradient[0] * 2 * un + stage.gradient[1] * 2 * vn
    field *= 1.0 - cfg.vignetting * (un ** 2 + vn ** 2) * 2.0
    lin = lin * (gain * np.clip(field, 0.2, 2.0))[..., None] * np.asarray(stage.wb_gains, np.float32)
    out = _linear_to_srgb(lin) ** stage.gamma
    return np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)


def depth_noise(depth: np.ndarray, cfg: NuisanceConfig, rng: np.random.Generator) -> np.ndarray:
    """Axial noise, edge holes, dropout and hole blobs on ``[H, W]`` float32 metres (0 = invalid)."""
    d = np.asarray(depth, np.float32).copy()
    valid = d > 0
    sigma = cfg.depth_noise_a + cfg.depth_noise_b * (d - 0.4) ** 2  # Nguyen et al. 2012 axial model
    d = np.where(valid, d + sigma * rng.standard_normal(d.shape).astype(np.float32), 0.0)
    # holes at depth discontinuities
    pad = np.pad(np.asarray(depth, np.float32), 1, mode="edge")
    jump = np.zeros(d.shape, bool)
    for dy, dx in ((0, 1), (1, 0), (1, 2), (2, 1)):
        jump |= np.abs(pad[dy:dy + d.shape[0], dx:dx + d.shape[1]] - pad[1:-1, 1:-1]) > cfg.edge_jump
    d[jump & (rng.random(d.shape) < cfg.edge_hole_prob)] = 0.0
    d[rng.random(d.shape) < cfg.dropout] = 0.0
    H, W = d.shape
    mask = np.zeros((H, W), np.uint8)
    for _ in range(int(rng.integers(0, cfg.hole_blobs + 1))):
        c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        ax = (max(1, int(rng.uniform(0.01, 0.05) * W)), max(1, int(rng.uniform(0.01, 0.05) * H)))
        cv2.ellipse(mask, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    d[mask > 0] = 0.0
    d[(d < 0) | (d > cfg.max_depth)] = 0.0
    return d.astype(np.float32)


def perturb_pose(T_wc: np.ndarray, cfg: NuisanceConfig, rng: np.random.Generator) -> np.ndarray:
    """The recorded pose: ``T_wc`` right-multiplied by a small random rigid motion (camera frame)."""
    rv = np.deg2rad(cfg.pose_rot_std_deg) * rng.standard_normal(3)
    dT = np.eye(4)
    dT[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
    dT[:3, 3] = cfg.pose_trans_std * rng.standard_normal(3)
    T = np.asarray(T_wc, np.float64) @ dT
    # re-orthonormalise (float round-off) so check_rigid's tolerance holds after JSON round trips
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = U @ Vt
    return T


def motion_blur(rgb: np.ndarray, flow_px: np.ndarray, cfg: NuisanceConfig) -> np.ndarray:
    """Linear motion blur of ``[H, W, 3]`` uint8 along ``flow_px`` ``[2]`` (u, v), scaled by ``blur_exposure``."""
    f = np.asarray(flow_px, np.float64) * cfg.blur_exposure
    n = float(np.linalg.norm(f))
    if not np.isfinite(n) or n < 1.0:
        return rgb
    if n > cfg.blur_max_px:
        f *= cfg.blur_max_px / n
        n = cfg.blur_max_px
    k = int(np.ceil(n)) * 2 + 1
    ker = np.zeros((k, k), np.float32)
    c = k // 2
    steps = max(2, int(np.ceil(n)) * 2)
    for t in np.linspace(-0.5, 0.5, steps):
        ker[int(round(c + t * f[1])), int(round(c + t * f[0]))] += 1.0
    ker /= ker.sum()
    return cv2.filter2D(rgb, -1, ker, borderType=cv2.BORDER_REFLECT)
