"""Thresholds and guards of change detection, with the paper's defaults."""

from __future__ import annotations

from dataclasses import dataclass, field

from dsg_env import config as _config

__all__ = ["ChangeConfig", "CurrentViewConfig", "OptimalViewConfig"]


@dataclass
class CurrentViewConfig:
    """Current-view comparison (paper Eq. 5-6) and its guards.

    Guards (DynamicGSG's, in the same spirit; each skips the object for this frame, it keeps its state):
      - ``min_in_frustum``: at least this fraction of the object's Gaussian means project into the
        image in front of the camera (a half-seen object cannot be judged);
      - ``min_mask_fraction``: the rendered object mask covers at least this fraction of the image
        (0.0016: 30 px at 160x120, 490 px at 640x480; DynamicGSG's own 0.0065 stays in its rule);
      - ``occlusion``: on more than ``max_occluded`` of the mask pixels the observed depth is nearer
        than the rendered object depth by more than ``occlusion_margin`` metres: something stands in
        front of the object, so a low SSIM says nothing about it. (A missing object shows the
        opposite: the observed surface lies *behind* where the object was.)
      - ``trust_matched``: an object associated with a detection in this frame is Stable: the
        detector sees it where the map has it.

    Departure (depth, not in the paper's Eq. 5-6): an Uncertain object (by Eq. 6, or vanished from the
    optimised render) whose own surface, rendered from the historical map, has the observed surface *behind*
    it on more than ``vacated_fraction`` of its footprint has left its place: Missing without the optimal
    view (:func:`dsg_env.change.current_view.depth_evidence`). An occluder shows the opposite (nearer).
    """

    tau_high: float = 0.9  # paper: tau_high
    tau_low: float = 0.3  # paper: tau_low
    min_in_frustum: float = 0.5
    # DynamicGSG's guard is 2000 px at 640x480 (0.65% of the image); on Dyn-THOR at room scale that skips
    # every small movable object (an apple at 1.5 m is ~40 px at 160x120), so DSG judges masks from 0.16%.
    min_mask_fraction: float = 0.0016
    occlusion_margin: float = 0.1
    max_occluded: float = 0.5
    trust_matched: bool = True
    vanished_fraction: float = 0.5  # optimised mask under this fraction of the historical one: "vanished"
    mask_threshold: float = 0.3  # a pixel is in the rendered object mask m_hat when its composited weight >= this
    # Departure (None: the paper's Eq. 5-6 alone). Why: tracing every relocated object's old instance
    # (benchmarks/change_trace.py, Dyn-THOR small, oracle) shows the ones dual-view keeps are flat-coloured objects
    # on a similar surface (a box on a shelf: lambda 0.60-0.84, lambda* 0.75-0.88: SSIM is blind to a colour shift
    # on textureless regions) while the observed depth lies 9-16 cm behind where the object was. The evidence
    # (``depth_evidence``) compares the observed depth with the object's OWN surface (its historical Gaussians
    # rendered alone, over their opaque body within the historical footprint), with a margin of ``vacated_margin``
    # plus the Gaussians' own extent. Measured on the tuning split (seeds 40:48 --seed 13, stride 2), on the
    # checks of Uncertain unmatched stable objects vs the relocated ones' old instances: oracle, stable max 0.53
    # (29 checks), old instances 0.86-1.00 at their judged views; oracle-noisy, stable 99th percentile 0.64, max
    # 0.92 (one object mixing a relocated bottle's detections), old instances 0.43-0.98. 0.8 ("consistently
    # behind") sits in the oracle gap and above all but that one noisy stable check. An earlier version against
    # the full render's depth (a blend with the background where optimisation erased the object, no extent
    # margin) culled 8 of 28 stable objects of a noisy kitchen at 0.7. Masks under the size guard stay unjudged:
    # there stable objects reach 0.85 (oracle) and old instances 0.42-0.71.
    vacated_fraction: float | None = 0.8
    vacated_margin: float = 0.05  # metres: depth noise and surface blur, on top of the Gaussians' own extent
    vacated_core: float = 0.5  # own opacity from which a footprint pixel is the object's body (not its rim)
    vacated_min_pixels: int = 10  # fewer judged pixels: no depth evidence

    def validate(self) -> CurrentViewConfig:
        for name in ("tau_high", "tau_low", "min_in_frustum", "min_mask_fraction", "max_occluded",
                     "vanished_fraction", "mask_threshold", "vacated_core"):
            _config.check_range(self, name, 0.0, 1.0)
        _config.check_range(self, "occlusion_margin", 0.0)
        _config.check_range(self, "vacated_margin", 0.0)
        if self.vacated_fraction is not None:
            _config.check_range(self, "vacated_fraction", 0.0, 1.0)
        _config.check_below(self, "tau_low", "tau_high")  # Eq. 6: Missing at <= tau_low, Stable at >= tau_high
        return self


@dataclass
class OptimalViewConfig:
    """Optimal-viewpoint search (paper Eq. 7-14) and the validity of the virtual pose."""

    # weight of L_vis (Eq. 7). The paper gives no value. With 1.0 the frustum term wins and the camera backs
    # off (box test: coverage 0.035 -> 0.024, mask 253 -> 143 px); 10 keeps it close (0.035 -> 0.078, 517 px).
    alpha: float = 10.0
    delta: float = 0.1  # sigmoid temperature of the visibility score (Eq. 11)
    iterations: int = 30
    lr_translation: float = 0.05
    lr_rotation: float = 0.05
    render_scale: float = 0.5  # L_vis is rendered at this fraction of the map resolution (speed)
    # Before Eq. 14 the current map is optimised once more on the new keyframe, moving only the uncertain
    # objects' Gaussians with opacity/colour learning rates scaled by ``refine_lr_scale``. The paper's GPU map
    # converges on each frame; ours runs 10 CPU iterations, after which a moved object's Gaussians are still
    # almost intact and the current map renders like the historical one (kettle test: lambda* 0.85-0.92).
    refine_iterations: int = 20
    refine_lr_scale: float = 5.0
    min_height: float = 0.3  # camera height range (metres above the floor, z up)
    max_height: float = 2.2
    max_pitch_deg: float = 70.0  # up vector sane: |pitch| limited and roll removed after each step
    min_clearance: float = 0.25  # metres from the nearest mapped Gaussian (free space, not in a wall)
    max_travel: float = 2.0  # metres from the current camera
    # Off (None: Eq. 14 on the whole historical mask, the paper's). A share: where the current map has something
    # new in front of the object at (R*, t*) (its expected depth nearer than the historical one by more than
    # CurrentViewConfig.occlusion_margin: an object relocated before it), those pixels leave Eq. 14, and above
    # this share of the mask there is no comparison (lambda* NaN: no verdict), as the current view skips an
    # occluded object. Tried at 0.5 and left off, measured (stride 2): on the tuning split (seeds 40:48 --seed 13)
    # it spares the stable kettle behind the house plant relocated onto its counter (47% of its mask covered,
    # lambda* 0.29 -> 0.39) only for the refinement to erase it two keyframes later (oracle F1 / MRR / stable
    # culls 81.4 / 4.8 / 3 of 171 either way; oracle-noisy 51.8 / 9.5 / 9 -> 51.3 / 9.5 / 10 of 186); on the
    # fresh split (seeds 110:118 --seed 23, oracle) it keeps one relocated object's old instance (dual-view MRR
    # 4.2 -> 8.3, F1 80.4 -> 80.2, stable culls 6 -> 6 of 179).
    max_new_occluded: float | None = None
    # Departure (None: Eq. 14 alone). An Uncertain object is Missing when, at (R*, t*), the refined current map
    # renders (its own mask, threshold 0.5) less than this share of its historical mask on ``vanished_checks``
    # keyframes of the revisit, and no detection of the revisit was associated with it. Why: tracing the Eq. 14
    # comparisons of the relocated objects' old instances that dual-view kept (12 of 57, seeds 70:78 --seed 43,
    # --preset full, stride 2, oracle) shows 9 of them with lambda* >= tau_low while the refined map had erased
    # them (a watch, a statue, an alarm clock on flat furniture: SSIM is blind to it, and the observed depth lies
    # within the object's own thickness, so the current view's depth evidence reads 0.1-0.3); stable objects at
    # the optimal view kept >= 0.43 of it (oracle). With oracle-noisy perception the map also erases stable objects
    # a detector missed: one low check culled 31 stable objects of 184 (seeds 40:48 --seed 13), against 9 without
    # the rule; the revisit-detection gate 24, two checks 12, three 11. Chosen on those two splits (dsg, stride 2):
    # oracle MRR 15.6 -> 5.6, F1 86.2 -> 87.2, stable culls 1 -> 1 of 209; oracle-noisy F1 / MRR 51.8 / 4.2 either
    # way, stable culls 9 -> 11 of 184. Reported on splits nobody tuned it on: the full test split (oracle) MRR
    # 16.1 -> 10.4, F1 88.8 -> 89.5, stable culls 3 -> 3 of 506; seeds 24:28 --seed 31 (full preset), 130:138
    # --seed 29 (oracle and oracle-noisy) unchanged (results/change_vanished_ab/, results/dynthor_full_s2_vanished/).
    vanished_fraction: float | None = 0.15
    vanished_checks: int = 3

    def validate(self) -> OptimalViewConfig:
        for name in ("alpha", "refine_lr_scale", "min_clearance", "max_travel", "lr_translation", "lr_rotation"):
            _config.check_range(self, name, 0.0)
        _config.check_range(self, "delta", 1e-12)  # Eq. 11 divides by it
        _config.check_range(self, "render_scale", 1e-3, 1.0)
        _config.check_range(self, "max_pitch_deg", 0.0, 90.0)
        _config.check_below(self, "min_height", "max_height")
        if self.max_new_occluded is not None:
            _config.check_range(self, "max_new_occluded", 0.0, 1.0)
        if self.vanished_fraction is not None:
            _config.check_range(self, "vanished_fraction", 0.0, 1.0)
        if self.vanished_checks < 1:
            raise ValueError(f"vanished_checks must be >= 1, got {self.vanished_checks}")
        if self.iterations < 0 or self.refine_iterations < 0:
            raise ValueError(f"iterations and refine_iterations must be >= 0, got {self.iterations}, "
                             f"{self.refine_iterations}")
        return self


@dataclass
class ChangeConfig:
    current: CurrentViewConfig = field(default_factory=CurrentViewConfig)
    optimal: OptimalViewConfig = field(default_factory=OptimalViewConfig)

    def to_dict(self) -> dict:
        return _config.to_dict(self)
