"""Dyn-THOR settings: :class:`DynThorConfig`, its presets, and the seed -> scene -> split mapping
(see :mod:`dsg_env.data.dynthor` for the benchmark and the on-disk format)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

from dsg_env.data.nuisance import NuisanceConfig
from dsg_env.data.trajectory import TrajectoryConfig
from dsg_env.graph.relation_rules import RelationRules
from dsg_env.sim.scenes import FLOORPLANS_PER_KIND, ROOM_KINDS, floorplan_name

__all__ = ["FORMAT", "FORMAT_VERSION", "KINDS", "OLD_SUFFIX", "PRESETS", "SPLITS", "STAGES", "DynThorConfig",
           "GenerationError", "preset_config", "scene_for_seed", "sequence_name", "split_of", "split_seeds"]

FORMAT = "dsg-env/dynthor"
FORMAT_VERSION = 1
STAGES: tuple[str, str] = ("stage1", "stage2")
KINDS: tuple[str, ...] = ROOM_KINDS
SPLITS = {"test": (0, 20), "train": (20, 120)}
OLD_SUFFIX = "#old"
_RUNTIME_FIELDS = ("threads", "fsync")  # settings that do not change the files (left out of the manifest)


class GenerationError(RuntimeError):
    """A sequence could not be generated to the requirements (names the scene and the reason)."""


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DynThorConfig:
    """Settings of Dyn-THOR generation (defaults: the ``full`` preset, the paper's benchmark).

    Attributes:
        preset: name of the preset the config came from (recorded only).
        num_sequences: sequences of the default seed range (20: five per room kind).
        width, height, fov: image size and vertical field of view (degrees).
        min_relocated, max_relocated: relocated objects per sequence (paper: up to ten).
        min_views: keyframes per stage in which each relocated object (and its other place) must be seen.
        min_pixels, min_pixel_fraction: an object is seen in a keyframe with at least
            ``max(min_pixels, min_pixel_fraction * W * H)`` instance pixels.
        place_min_fraction: an empty place is in view when this fraction of its points projects
            into the image unoccluded.
        receptacle_need: keyframes the planner aims for per receptacle.
        points_per_object: surface points per target for the planner and the place check.
        trajectory: planner settings (its ``keyframes`` is the keyframes per stage).
        relations: GT relation thresholds.
        realistic: apply the stage-2 nuisances.
        nuisance: their strengths.
        shadows: ray-cast shadows of the ceiling light.
        seed: base seed, mixed with each sequence seed.
        depth_scale: stored depth units per metre (1000 = millimetres).
        max_attempts: relocation draws per sequence before giving up.
        png_compression: PNG compression level (0-9).
        fsync: flush every file to disk before its rename.
        threads: ray-casting threads (0 = all cores).
    """

    preset: str = "full"
    num_sequences: int = 20
    width: int = 640
    height: int = 480
    fov: float = 90.0
    min_relocated: int = 4
    max_relocated: int = 10
    min_views: int = 3
    min_pixels: int = 6
    min_pixel_fraction: float = 2e-4
    place_min_fraction: float = 0.3
    receptacle_need: int = 2
    points_per_object: int = 48
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    relations: RelationRules = field(default_factory=RelationRules)
    realistic: bool = False
    nuisance: NuisanceConfig = field(default_factory=NuisanceConfig)
    shadows: bool = True
    seed: int = 0
    depth_scale: float = 1000.0
    max_attempts: int = 8
    png_compression: int = 3
    fsync: bool = True
    threads: int = 0

    @property
    def keyframes(self) -> int:
        return int(self.trajectory.keyframes)

    @property
    def pixel_threshold(self) -> int:
        return int(max(self.min_pixels, round(self.min_pixel_fraction * self.width * self.height)))

    def validate(self) -> DynThorConfig:
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not (0 <= self.min_relocated <= self.max_relocated):
            raise ValueError(f"need 0 <= min_relocated <= max_relocated, got {self.min_relocated}, "
                             f"{self.max_relocated}")
        if self.min_views < 1:
            raise ValueError(f"min_views must be >= 1, got {self.min_views}")
        if self.depth_scale <= 0:
            raise ValueError(f"depth_scale must be positive, got {self.depth_scale}")
        if self.num_sequences < 1:
            raise ValueError(f"num_sequences must be >= 1, got {self.num_sequences}")
        self.trajectory.validate()
        return self

    def to_dict(self) -> dict:
        d = asdict(self)
        d["trajectory"] = self.trajectory.to_dict()
        d["relations"] = self.relations.to_dict()
        d["nuisance"] = self.nuisance.to_dict()
        return json.loads(json.dumps(d))  # tuples -> lists

    @classmethod
    def from_dict(cls, d: dict) -> DynThorConfig:
        d = dict(d)
        tr = dict(d.pop("trajectory", {}))
        for k in ("view_distance", "horizon_limits"):
            if k in tr:
                tr[k] = tuple(tr[k])
        nu = dict(d.pop("nuisance", {}))
        for k in ("ambient_range", "exposure_range", "gamma_range"):
            if k in nu:
                nu[k] = tuple(nu[k])
        return cls(trajectory=TrajectoryConfig(**tr), relations=RelationRules(**d.pop("relations", {})),
                   nuisance=NuisanceConfig(**nu), **d)

    def sha(self) -> str:
        """Digest of the settings that change the generated files (``threads``/``fsync`` do not)."""
        d = self.to_dict()
        for k in _RUNTIME_FIELDS + ("num_sequences", "preset"):
            d.pop(k, None)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _small() -> DynThorConfig:
    return DynThorConfig(preset="small", num_sequences=4, width=160, height=120, min_relocated=2, max_relocated=3,
                         min_views=2, receptacle_need=1, shadows=False,
                         trajectory=TrajectoryConfig(keyframes=20, frames_per_visit=2, sweep_deg=15.0,
                                                     min_transit_fraction=0.15, min_extent_px=2.0))


PRESETS: dict[str, Callable[[], DynThorConfig]] = {
    "full": lambda: DynThorConfig(),
    "small": _small,
    "realistic": lambda: DynThorConfig(preset="realistic", realistic=True),
}


def preset_config(name: str = "full", **overrides) -> DynThorConfig:
    """A preset (``full``: the paper's benchmark, 20 x ~80+80 keyframes at 640x480; ``small``: 4
    sequences, 20 keyframes per stage at 160x120; ``realistic``: ``full`` with stage-2 nuisances),
    with field overrides (``trajectory`` may be a dict of TrajectoryConfig overrides)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {sorted(PRESETS)}")
    cfg = PRESETS[name]()
    tr = overrides.pop("trajectory", None)
    if isinstance(tr, dict):
        overrides["trajectory"] = replace(cfg.trajectory, **tr)
    elif tr is not None:
        overrides["trajectory"] = tr
    return replace(cfg, **overrides).validate()


# ---------------------------------------------------------------------------------------------
# Seeds, scenes, splits
# ---------------------------------------------------------------------------------------------
def scene_for_seed(seed: int) -> tuple[str, str, int | None]:
    """``(scene name, kind, layout seed)`` of a sequence seed (see the module docstring)."""
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"sequence seeds must be >= 0, got {seed}")
    kind = KINDS[seed % 4]
    layout = None if seed < 120 else seed // 120
    return floorplan_name(kind, 1 + (seed // 4) % FLOORPLANS_PER_KIND), kind, layout


def sequence_name(seed: int) -> str:
    scene, _, layout = scene_for_seed(seed)
    return f"{int(seed):04d}_{scene}" + ("" if layout is None else f"_l{layout}")


def split_seeds(split: str | None = None, seeds: str | Sequence[int] | None = None,
                num_sequences: int | None = None) -> list[int]:
    """Sequence seeds: an explicit ``"A:B"`` range or list, else the first ``num_sequences`` of
    ``split`` (``test``: 0-19, scenes 1-5 of each kind; ``train``: 20-119, scenes 6-30)."""
    if seeds is not None:
        if isinstance(seeds, str):
            try:
                a, b = (int(v) for v in seeds.split(":"))
            except ValueError as e:
                raise ValueError(f"seeds must be 'A:B' (e.g. 0:20), got {seeds!r}") from e
            if not (0 <= a < b):
                raise ValueError(f"seed range must satisfy 0 <= A < B, got {seeds!r}")
            return list(range(a, b))
        out = sorted({int(s) for s in seeds})
        if any(s < 0 for s in out):
            raise ValueError("seeds must be >= 0")
        return out
    split = split or "test"
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; known: {sorted(SPLITS)}")
    a, b = SPLITS[split]
    n = b - a if num_sequences is None else min(int(num_sequences), b - a)
    return list(range(a, a + n))


def split_of(seed: int) -> str:
    s = int(seed) % 120
    return next(k for k, (a, b) in SPLITS.items() if a <= s < b)

