"""Dyn-THOR: the two-stage dynamic-scene benchmark of the DSG paper ("Dyn-THOR"), generated on the
built-in simulator, and its reader.

The paper's benchmark: 20 sequences over kitchens, living rooms, bedrooms and bathrooms (5 each),
3326 keyframes in all; each sequence has two stages, the original layout and one where up to ten
movable objects were relocated; both stages share the identical camera trajectory; keyframes carry
RGB, depth and the GT pose; objects carry a state (stable / appeared / missing), a GT 3D box and GT
spatial relations.

Generation of one sequence (seed ``s``):

1. Scene ``scene_for_seed(s)``: kind ``KINDS[s % 4]``, ``FloorPlan{base + 1 + (s // 4) % 30}``
   (canonical layout; seeds >= 120 use seeded layouts of the same scenes). Seeds ``0..19`` are the
   ``test`` split (scenes 1-5 of each kind), ``20..119`` the ``train`` split (scenes 6-30), so the
   splits hold out whole scenes.
2. Relocation: ``n`` objects (uniform in ``[min_relocated, max_relocated]``) moved by the
   simulator's relocation engine (``dsg_env.sim.relocation.relocate_random``: another allowed
   receptacle, resting, collision free, within reach of the agent).
3. Trajectory (:mod:`dsg_env.data.trajectory`): a tour over the reachable grid that looks at every
   receptacle and at each relocated object's old and new place, with sweeps and look-down views;
   the same keyframe poses are replayed in both stages.
4. Check by rendering: every relocated object must cover ``>= min_pixels`` pixels of the instance
   image in ``>= min_views`` keyframes of stage 1 (at its old place) and of stage 2 (at its new
   place), and its old place must be in unoccluded view in ``>= min_views`` stage-2 keyframes (its
   new place in stage 1). A place seen too rarely gets more visits; an object that cannot be seen
   well enough is excluded and the relocation is drawn again (``max_attempts``).
5. Rendering and writing (stage-2 nuisances of :mod:`dsg_env.data.nuisance` when ``realistic``).

On disk (every file written atomically; ``done.json`` is written last and records every file's size
and SHA-256, so an interrupted generation resumes by skipping complete sequences, and a sequence
whose files no longer match what ``done.json`` records, e.g. a truncated PNG, is damaged: see
:func:`check_sequence`)::

    OUT/
      manifest.json                 format, package version, config (+ sha), split, seeds, sequences
      0000_FloorPlan1/
        camera.json                 width, height, fov, K, depth_scale, camera_height,
                                    poses {stage: [N x 4x4 T_wc]} (recorded), poses_gt (rendered from),
                                    trajectory (keyframe poses, visits), actions (AI2-THOR TeleportFull)
        annotations.json            scene, kind, seed, vocab, relation_rules, instances {iid: objectId},
                                    stages {stage: {objects: [...], relations: [[s, p, o, rule]]}},
                                    relocations, visibility, nuisance
        stage1/rgb/000000.png       8-bit RGB
        stage1/depth/000000.png     16-bit depth, value / depth_scale = metres (mm), 0 = invalid
        stage1/instance/000000.png  16-bit instance ids (0 = nothing), ``instances`` maps them to ids
        stage2/...
        done.json                   file count and bytes of the sequence, config sha, sizes and
                                    sha256 {relative path: ...} of every other file, digest (the
                                    SHA-256 of that index: the sequence's content identity)

Object records (``annotations.json``, per stage): ``id`` (AI2-THOR objectId), ``type``,
``instance_id``, ``state``, ``box`` ``{min, max}`` (world AABB, z up, metres), ``centroid``,
``parent``, ``inside``, flags, ``n_views`` (keyframes of that stage with ``>= min_pixels`` pixels of
the object). In stage 2 a relocated object keeps its objectId with state ``appeared`` at its new box
and a twin ``<objectId>#old`` with state ``missing`` and the old box (``twin`` links them; its
``n_views`` counts the stage-2 keyframes that see the emptied old place), which is what
:func:`dsg_env.eval.nodes.gt_objects_from_graph` expects of a last-stage GT graph.

``realistic``: stage 2 is rendered under changed lighting and exposure, with depth noise and holes,
motion blur, and its recorded ``poses`` carry small noise (``poses_gt`` stay exact); stage 1 is
byte-identical to the clean variant of the same seed. Structural
surfaces (floor, walls, ceiling) are in ``instances`` but are not objects.

The same config and seed give byte-identical files.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from dsg_env import __version__
from dsg_env.data.gt_relations import RelationObject, gt_relations
from dsg_env.data.io import (
    DataError,
    as_rgb,
    read_depth,
    read_image,
    read_json,
    write_bytes_atomic,
    write_json_atomic,
)
from dsg_env.data.io import encode_png as _encode_png
from dsg_env.data.nuisance import (
    NuisanceConfig,
    StageNuisance,
    depth_noise,
    motion_blur,
    perturb_pose,
    photometric,
)
from dsg_env.data.trajectory import KeyPose, TrajectoryConfig, TrajectoryPlanner, ViewTarget
from dsg_env.geometry import AABB, Frame, check_rigid, project, world_to_unity
from dsg_env.graph import vocab
from dsg_env.graph.relation_rules import RelationRules
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NODE_STATES, NodeState
from dsg_env.sim.scenes import FLOORPLANS_PER_KIND, ROOM_KINDS, floorplan_name

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "KINDS",
    "PRESETS",
    "STAGES",
    "DynThorConfig",
    "DynThorDataset",
    "DynThorObject",
    "DynThorSequence",
    "GenerationError",
    "dataset_stats",
    "format_stats",
    "generate_dataset",
    "generate_sequence",
    "check_sequence",
    "is_complete",
    "preset_config",
    "scene_for_seed",
    "sequence_name",
    "split_seeds",
]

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


# ---------------------------------------------------------------------------------------------
# Generation
# ---------------------------------------------------------------------------------------------
def _place_seen(points: np.ndarray, depth: np.ndarray, K: np.ndarray, T_wc: np.ndarray, frac: float) -> bool:
    """An (empty) place is in view: ``frac`` of its points project into the image and the rendered
    depth there is not in front of them."""
    H, W = depth.shape
    uv, z = project(points, K, T_wc)
    ok = (z > 0.05) & np.isfinite(uv[:, 0])
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    if not ok.any():
        return False
    c = np.clip(uv[ok, 0].astype(int), 0, W - 1)
    r = np.clip(uv[ok, 1].astype(int), 0, H - 1)
    d = depth[r, c]
    vis = (d <= 0) | (d >= z[ok] - (0.03 + 0.02 * z[ok]))
    return bool(vis.sum() >= frac * len(points))


@dataclass
class _Views:
    """Per-keyframe visibility of one stage: pixel counts per instance id and empty-place checks."""

    pixels: np.ndarray  # [K, max_iid + 1]
    places: dict[str, np.ndarray]  # target name -> [K] bool


def _stage_views(renderer, cs, poses: list[np.ndarray], n_iid: int, places: dict[str, np.ndarray],
                 frac: float) -> _Views:
    pix = np.zeros((len(poses), n_iid), np.int64)
    seen = {k: np.zeros(len(poses), bool) for k in places}
    for i, T in enumerate(poses):
        _, depth, inst = renderer.render(cs, T, want_rgb=False)
        pix[i] = np.bincount(inst.ravel(), minlength=n_iid)[:n_iid]
        for k, pts in places.items():
            seen[k][i] = _place_seen(pts, depth, renderer.K, T, frac)
    return _Views(pix, seen)


def _rigid_json(T: np.ndarray) -> list:
    return [[round(float(v), 9) for v in row] for row in np.asarray(T)]


def _box_dict(b: AABB) -> dict:
    return {"min": [round(float(v), 6) for v in b.min], "max": [round(float(v), 6) for v in b.max]}


def _teleport_action(kp: KeyPose) -> dict:
    u = world_to_unity(np.asarray(kp.position))
    return {"action": "TeleportFull", "position": {"x": round(float(u[0]), 4), "y": round(float(u[1]), 4),
                                                   "z": round(float(u[2]), 4)},
            "rotation": {"x": 0.0, "y": round((90.0 - kp.yaw_deg) % 360.0, 3), "z": 0.0},
            "horizon": kp.horizon_deg, "standing": True}


def generate_sequence(out_dir: str | os.PathLike, seed: int, config: DynThorConfig | None = None,
                      progress: bool = False) -> dict:
    """Generate one sequence into ``out_dir / sequence_name(seed)`` (overwriting its files).

    Returns:
        A summary: name, scene, relocated count, keyframes, seconds (plan / render+write), bytes.

    Raises:
        GenerationError: no relocation could be made visible enough within ``max_attempts``.
    """
    from dsg_env.sim import relocation as reloc
    from dsg_env.sim.builtin.renderer import CompiledScene, RenderConfig, Renderer
    from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

    cfg = (config or DynThorConfig()).validate()
    t0 = time.perf_counter()
    name = sequence_name(seed)
    scene, kind, layout = scene_for_seed(seed)
    root = Path(out_dir) / name
    sim = BuiltinSimulator(BuiltinConfig(width=cfg.width, height=cfg.height, fov=cfg.fov, shadows=cfg.shadows,
                                         nthreads=cfg.threads))
    sim.reset(scene, layout)
    sc = sim.scene
    reach = sim.reachable_positions()
    info = sim.room_info()
    rcfg = RenderConfig(width=cfg.width, height=cfg.height, fov=cfg.fov, shadows=cfg.shadows, nthreads=cfg.threads)
    clean = Renderer(rcfg)
    K = clean.K.copy()
    npts = int(cfg.points_per_object)
    state1 = sc.layout_state()
    objs1 = {o.object_id: o for o in sim.objects()}
    pts1 = {oid: sim.object_points(oid, npts, seed=0) for oid, o in objs1.items() if not o.structural}
    cs1 = CompiledScene(sc)
    n_iid = 1 + max(o.instance_id for o in sc.objects)
    rng = np.random.default_rng([int(cfg.seed), int(seed), 1])
    n_rel = int(rng.integers(cfg.min_relocated, cfg.max_relocated + 1))
    excluded: set[str] = set()
    thr = cfg.pixel_threshold
    result = None
    log = []
    for attempt in range(int(cfg.max_attempts)):
        sc.apply_layout(state1)
        rels = reloc.relocate_random(sc, np.random.default_rng([int(cfg.seed), int(seed), 2, attempt]), n_rel,
                                     reachable_xy=reach[:, :2], exclude_ids=sorted(excluded))
        if n_rel > 0 and not rels:
            raise GenerationError(f"{name}: no object could be relocated (excluded: {sorted(excluded)})")
        objs2 = {o.object_id: o for o in sim.objects()}
        pts2 = {r.object_id: sim.object_points(r.object_id, npts, seed=0) for r in rels}
        cs2 = CompiledScene(sc)
        moved = {r.object_id for r in rels}
        targets = []
        for r in rels:
            targets.append(ViewTarget("old:" + r.object_id, "place", pts1[r.object_id], (0, 1), cfg.min_views))
            targets.append(ViewTarget("new:" + r.object_id, "place", pts2[r.object_id], (0, 1), cfg.min_views))
        for rid in info.receptacles:
            targets.append(ViewTarget("receptacle:" + rid, "receptacle", pts1[rid], (0,), cfg.receptacle_need))
        for oid, o in sorted(objs1.items()):
            if not o.structural and o.pickupable and oid not in moved:
                targets.append(ViewTarget("object:" + oid, "object", pts1[oid], (0,), 1))
        planner = TrajectoryPlanner(reach, sim.config.grid_size, sim.config.camera_height, K, cfg.width, cfg.height,
                                    [cs1.raycaster, cs2.raycaster], start=sim.agent_xy, config=cfg.trajectory)
        extra: dict[str, int] = {}
        bad: set[str] = set()
        for _round in range(3):
            traj = planner.plan(targets, extra)
            if traj.unmet:
                bad = {n.split(":", 1)[1] for n in traj.unmet}
                break
            poses = [kp.T_wc(sim.config.camera_height) for kp in traj.keyframes]
            v1 = _stage_views(clean, cs1, poses, n_iid, {"new:" + r.object_id: pts2[r.object_id] for r in rels},
                              cfg.place_min_fraction)
            v2 = _stage_views(clean, cs2, poses, n_iid, {"old:" + r.object_id: pts1[r.object_id] for r in rels},
                              cfg.place_min_fraction)
            vis = {}
            short: dict[str, int] = {}
            for r in rels:
                iid = objs1[r.object_id].instance_id
                c = {"stage1_at_old": int((v1.pixels[:, iid] >= thr).sum()),
                     "stage2_at_new": int((v2.pixels[:, iid] >= thr).sum()),
                     "stage2_old_place": int(v2.places["old:" + r.object_id].sum()),
                     "stage1_new_place": int(v1.places["new:" + r.object_id].sum())}
                vis[r.object_id] = c
                d_old = cfg.min_views - min(c["stage1_at_old"], c["stage2_old_place"])
                d_new = cfg.min_views - min(c["stage2_at_new"], c["stage1_new_place"])
                if d_old > 0:
                    short["old:" + r.object_id] = d_old
                if d_new > 0:
                    short["new:" + r.object_id] = d_new
            if not short:
                result = (rels, objs2, cs2, traj, poses, v1, v2, vis, attempt)
                break
            for k, d in short.items():
                extra[k] = extra.get(k, 0) + d
            bad = {k.split(":", 1)[1] for k in short}
        if result is not None:
            break
        log.append({"attempt": attempt, "excluded": sorted(bad)})
        excluded |= bad
    if result is None:
        raise GenerationError(f"{name} ({scene}): relocated objects could not be seen in >= {cfg.min_views} "
                              f"keyframes per stage after {cfg.max_attempts} attempts (excluded {sorted(excluded)})")
    rels, objs2, cs2, traj, poses, v1, v2, vis, attempt = result
    t_plan = time.perf_counter() - t0

    # -- render and write -----------------------------------------------------------------------
    if root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True)
    nrng = np.random.default_rng([int(cfg.seed), int(seed), 3])
    stage_nuis = StageNuisance.sample(nrng, cfg.nuisance) if cfg.realistic else None
    renderers = {"stage1": clean,
                 "stage2": Renderer(replace(rcfg, ambient=stage_nuis.ambient)) if stage_nuis else clean}
    scenes = {"stage1": cs1, "stage2": cs2}
    recorded: dict[str, list] = {}
    n_files, n_bytes = 0, 0
    sizes: dict[str, int] = {}  # relative path -> bytes / sha256, recorded in done.json
    digests: dict[str, str] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=2 * len(poses), desc=name, unit="frame", leave=False, disable=None)  # none in a log
    for stage in STAGES:
        rec = []
        prev = None
        for i, T in enumerate(poses):
            rgb, depth, inst = renderers[stage].render(scenes[stage], T, want_rgb=True)
            T_rec = T
            if stage == "stage2" and stage_nuis is not None:
                frng = np.random.default_rng([int(cfg.seed), int(seed), 4, i])
                rgb = photometric(rgb, stage_nuis, cfg.nuisance, frng)
                if prev is not None and frng.random() < cfg.nuisance.blur_prob:
                    rgb = motion_blur(rgb, _centre_flow(depth, K, T, prev), cfg.nuisance)
                depth = depth_noise(depth, cfg.nuisance, frng)
                T_rec = perturb_pose(T, cfg.nuisance, frng)
            prev = T
            rec.append(T_rec)
            files = {"rgb": rgb, "depth": np.rint(np.asarray(depth, np.float64) * cfg.depth_scale),
                     "instance": inst}
            for kind_, arr in files.items():
                if kind_ == "depth":
                    if arr.max(initial=0) > 65535:
                        raise GenerationError(f"{name}: depth beyond the 16-bit range at scale {cfg.depth_scale}")
                    arr = arr.astype(np.uint16)
                elif kind_ == "instance":
                    if int(arr.max(initial=0)) > 65535:
                        raise GenerationError(f"{name}: instance id beyond 16 bits")
                    arr = arr.astype(np.uint16)
                data = _encode_png(arr, cfg.png_compression)
                rel = f"{stage}/{kind_}/{i:06d}.png"
                write_bytes_atomic(root / rel, data, fsync=cfg.fsync)
                n_files += 1
                n_bytes += len(data)
                sizes[rel], digests[rel] = len(data), hashlib.sha256(data).hexdigest()
            if bar is not None:
                bar.update(1)
        recorded[stage] = rec
    if bar is not None:
        bar.close()

    camera = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "sequence": name,
        "width": int(cfg.width), "height": int(cfg.height), "fov": float(cfg.fov),
        "K": [[round(float(v), 9) for v in row] for row in K], "depth_scale": float(cfg.depth_scale),
        "camera_height": float(sim.config.camera_height), "stages": list(STAGES),
        "poses": {s: [_rigid_json(T) for T in recorded[s]] for s in STAGES},
        "poses_gt": {s: [_rigid_json(T) for T in poses] for s in STAGES},
        "trajectory": {"keyframes": [kp.to_dict() for kp in traj.keyframes],
                       "visits": [{"position": [round(float(v), 4) for v in reach[p]], "target": t}
                                  for p, t in traj.visits],
                       "path_length": traj.path_length, "dense_poses": traj.dense_poses},
        "actions": [_teleport_action(kp) for kp in traj.keyframes],
    }
    ann = _annotations(cfg, name, scene, kind, layout, seed, sc, objs1, objs2, rels, v1, v2, vis, thr,
                       attempt, log, stage_nuis)
    for fname, obj in (("camera.json", camera), ("annotations.json", ann)):
        data = write_json_atomic(root / fname, obj, fsync=cfg.fsync).read_bytes()
        n_files += 1
        n_bytes += len(data)
        sizes[fname], digests[fname] = len(data), hashlib.sha256(data).hexdigest()
    write_json_atomic(root / "done.json", {"sequence": name, "files": n_files, "bytes": n_bytes,
                                           "config_sha": cfg.sha(), "format_version": FORMAT_VERSION,
                                           "sizes": sizes, "sha256": digests,
                                           "digest": _index_digest(sizes, digests)},
                      fsync=True)
    t_all = time.perf_counter() - t0
    return {"name": name, "scene": scene, "kind": kind, "seed": int(seed), "relocated": len(rels),
            "keyframes": len(poses), "attempts": attempt + 1, "plan_s": t_plan, "write_s": t_all - t_plan,
            "total_s": t_all, "bytes": n_bytes, "files": n_files}


def _centre_flow(depth: np.ndarray, K: np.ndarray, T: np.ndarray, T_prev: np.ndarray) -> np.ndarray:
    """Pixel motion ``[2]`` of the image centre between the previous keyframe and this one."""
    H, W = depth.shape
    c = depth[H // 3: 2 * H // 3, W // 3: 2 * W // 3]
    z = float(np.median(c[c > 0])) if (c > 0).any() else 2.0
    p_c = np.array([[(W / 2 - K[0, 2]) / K[0, 0] * z, (H / 2 - K[1, 2]) / K[1, 1] * z, z]])
    p_w = p_c @ T[:3, :3].T + T[:3, 3]
    uv, zz = project(p_w, K, T_prev)
    if not np.all(np.isfinite(uv)):
        return np.zeros(2)
    return uv[0] - np.array([W / 2, H / 2])


def _obj_record(o, state: str, n_views: int) -> dict:
    return {"id": o.object_id, "type": o.object_type, "instance_id": int(o.instance_id), "state": state,
            "box": _box_dict(o.aabb), "centroid": [round(float(v), 6) for v in o.position],
            "parent": o.parent_receptacles[0] if o.parent_receptacles else None, "inside": bool(o.inside),
            "pickupable": bool(o.pickupable), "moveable": bool(o.moveable), "receptacle": bool(o.receptacle),
            "n_views": int(n_views)}


def _relations(objs: dict, rules: RelationRules) -> list[list]:
    structural = {oid for oid, o in objs.items() if o.structural}
    ro = [RelationObject(oid, o.aabb, (o.parent_receptacles[0] if o.parent_receptacles else None), bool(o.inside))
          for oid, o in sorted(objs.items()) if oid not in structural]
    ro = [r if r.parent not in structural else replace(r, parent=None) for r in ro]
    return [[t.subject, t.predicate, t.object, t.rule] for t in gt_relations(ro, rules)]


def _annotations(cfg, name, scene, kind, layout, seed, sc, objs1, objs2, rels, v1, v2, vis, thr, attempt, log,
                 stage_nuis) -> dict:
    moved = {r.object_id: r for r in rels}
    st1, st2 = [], []
    for _oid, o in sorted(objs1.items()):
        if o.structural:
            continue
        st1.append(_obj_record(o, NodeState.STABLE, int((v1.pixels[:, o.instance_id] >= thr).sum())))
    for oid, o in sorted(objs2.items()):
        if o.structural:
            continue
        n2 = int((v2.pixels[:, o.instance_id] >= thr).sum())
        if oid in moved:
            rec = _obj_record(o, NodeState.APPEARED, n2)
            rec["twin"] = oid + OLD_SUFFIX
            old = _obj_record(objs1[oid], NodeState.MISSING, vis[oid]["stage2_old_place"])
            old["id"] = oid + OLD_SUFFIX
            old["twin"] = oid
            st2 += [rec, old]
        else:
            st2.append(_obj_record(o, NodeState.STABLE, n2))
    st2.sort(key=lambda r: r["id"])
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION, "sequence": name, "scene": scene, "kind": kind,
        "layout_seed": layout, "seed": int(seed), "split": split_of(seed), "stages": list(STAGES),
        "vocab": vocab.as_dict(), "relation_rules": cfg.relations.to_dict(),
        "instances": {str(o.instance_id): o.object_id for o in sorted(sc.objects, key=lambda o: o.instance_id)
                      if o.enabled},
        "structural": sorted(oid for oid, o in objs1.items() if o.structural),
        "objects": {"stage1": st1, "stage2": st2},
        "relations": {"stage1": _relations(objs1, cfg.relations), "stage2": _relations(objs2, cfg.relations)},
        "relocations": [{**r.to_dict(), "visibility": vis[r.object_id]} for r in rels],
        "visibility": {"min_pixels": int(thr), "min_views": int(cfg.min_views),
                       "place_min_fraction": float(cfg.place_min_fraction)},
        "generation": {"attempt": int(attempt), "rejected": log},
        "nuisance": None if stage_nuis is None else {"stage2": stage_nuis.to_dict(), "config": cfg.nuisance.to_dict()},
    }


def _gen_worker(args):
    out, seed, cfg_dict = args
    return generate_sequence(out, seed, DynThorConfig.from_dict(cfg_dict))


def _manifest(cfg: DynThorConfig, seeds: list[int]) -> dict:
    seqs = []
    for s in seeds:
        scene, kind, layout = scene_for_seed(s)
        seqs.append({"name": sequence_name(s), "seed": int(s), "scene": scene, "kind": kind, "layout_seed": layout,
                     "split": split_of(s)})
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "package": "dsg-env", "package_version": __version__,
            "preset": cfg.preset, "config": {k: v for k, v in cfg.to_dict().items() if k not in _RUNTIME_FIELDS},
            "config_sha": cfg.sha(), "seeds": list(seeds),
            "splits": {k: list(v) for k, v in SPLITS.items()}, "sequences": seqs, "vocab": vocab.as_dict()}


def _index_digest(sizes: dict[str, int], digests: dict[str, str]) -> str:
    """SHA-256 of a sequence's file index (sorted ``path size sha256`` lines): its content identity."""
    lines = "".join(f"{k} {sizes[k]} {digests[k]}\n" for k in sorted(sizes))
    return hashlib.sha256(lines.encode("utf-8")).hexdigest()


def _safe_member(root: Path, rel: object) -> Path | None:
    """``root / rel`` for a relative path inside ``root`` recorded in done.json, else None."""
    if not isinstance(rel, str) or not rel or rel.startswith(("/", "\\")) or ".." in Path(rel).parts:
        return None
    return root / rel


def check_sequence(root: str | os.PathLike, config: DynThorConfig | None = None,
                   verify: bool = False) -> tuple[str, str]:
    """Whether a generated sequence folder is what its ``done.json`` records.

    Checks the marker (and, with ``config``, that the same config produced it), that every file it
    lists exists with the recorded size and, with ``verify``, the recorded SHA-256 (reads every
    byte). A ``done.json`` from before sizes were recorded is checked by its file count.

    Returns:
        ``(state, detail)``: state ``"complete"``, ``"incomplete"`` (no ``done.json``: generation
        interrupted), ``"stale"`` (another config) or ``"damaged"`` (a file is missing, truncated or
        altered, or ``done.json`` is corrupt); ``detail`` names the file and the problem.
    """
    root = Path(root)
    p = root / "done.json"
    if not p.is_file():
        return "incomplete", f"{p} missing (generation interrupted)"
    try:
        d = read_json(p, "done marker")
    except DataError as e:
        return "damaged", str(e)
    if not isinstance(d, dict):
        return "damaged", f"{p}: not a JSON object"
    if config is not None and d.get("config_sha") != config.sha():
        return "stale", f"{p}: generated with config sha {d.get('config_sha')}, not {config.sha()}"
    sizes, digests = d.get("sizes"), d.get("sha256")
    if not isinstance(sizes, dict):
        # an older marker: every file the generation wrote is still there (a deleted frame makes the sequence redo)
        n = sum(1 for f in root.rglob("*") if f.is_file() and f.name != "done.json" and not f.name.endswith(".tmp"))
        if n != d.get("files"):
            return "damaged", f"{root}: {n} files, {p} records {d.get('files')}"
        return "complete", ""
    for rel, size in sizes.items():
        f = _safe_member(root, rel)
        if f is None:
            return "damaged", f"{p}: bad file name {rel!r}"
        try:
            n = f.stat().st_size
        except OSError:
            return "damaged", f"{f} is missing"
        if n != size:
            return "damaged", f"{f} has {n} bytes, {p} records {size}"
    if verify:
        if not isinstance(digests, dict) or set(digests) != set(sizes):
            return "damaged", f"{p}: no sha256 for every file (cannot verify)"
        for rel, want in digests.items():
            f = root / rel
            h = hashlib.sha256()
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
            if h.hexdigest() != want:
                return "damaged", f"{f} does not match its sha256 in {p}"
    return "complete", ""


def is_complete(root: str | os.PathLike, cfg: DynThorConfig, verify: bool = False) -> bool:
    """True when the sequence at ``root`` is complete, generated by ``cfg`` and undamaged (:func:`check_sequence`)."""
    return check_sequence(root, cfg, verify)[0] == "complete"


def generate_dataset(out: str | os.PathLike, config: DynThorConfig | None = None,
                     seeds: Sequence[int] | None = None, workers: int = 1, progress: bool = True,
                     verify: bool = False) -> dict:
    """Generate (or resume) a Dyn-THOR dataset in ``out``.

    Complete sequences (``done.json`` with the same config digest, every file of the recorded size,
    and with ``verify`` of the recorded SHA-256: :func:`check_sequence`) are skipped; any other
    sequence folder (unfinished or damaged) is regenerated from scratch. ``manifest.json`` lists the
    union of the seeds generated into ``out`` so far; a folder generated with a different config is
    refused.

    Returns:
        ``{"generated": [summaries], "skipped": [names], "damaged": {name: what was wrong},
        "manifest": path}`` (``damaged``: finished sequences found damaged and regenerated).

    Raises:
        DataError: ``out`` holds a dataset of another config or format.
    """
    cfg = (config or DynThorConfig()).validate()
    out = Path(out)
    seeds = list(seeds) if seeds is not None else split_seeds("test", num_sequences=cfg.num_sequences)
    out.mkdir(parents=True, exist_ok=True)
    mpath = out / "manifest.json"
    if mpath.exists():
        old = read_json(mpath, "Dyn-THOR manifest")
        if not isinstance(old, dict) or old.get("format") != FORMAT:
            raise DataError(f"{mpath}: not a Dyn-THOR manifest")
        if old.get("config_sha") != cfg.sha():
            raise DataError(f"{mpath}: {out} holds a dataset generated with another config "
                            f"(sha {old.get('config_sha')} != {cfg.sha()}); choose another --out")
        seeds_all = sorted(set(int(s) for s in old.get("seeds", [])) | set(seeds))
    else:
        seeds_all = sorted(set(seeds))
    write_json_atomic(mpath, _manifest(cfg, seeds_all))
    todo, skipped, damaged = [], [], {}
    for s in seeds:
        state, detail = check_sequence(out / sequence_name(s), cfg, verify=verify)
        if state == "complete":
            skipped.append(sequence_name(s))
        else:
            todo.append(s)
            if state == "damaged":
                damaged[sequence_name(s)] = detail
    results = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(seeds), initial=len(skipped), desc="Dyn-THOR", unit="seq", disable=None)
    if workers <= 1 or len(todo) <= 1:
        for s in todo:
            results.append(generate_sequence(out, s, cfg, progress=progress))
            if bar is not None:
                bar.update(1)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(_gen_worker, (str(out), s, cfg.to_dict())) for s in todo]
            for f in as_completed(futs):
                results.append(f.result())
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    results.sort(key=lambda r: r["seed"])
    return {"generated": results, "skipped": skipped, "damaged": damaged, "manifest": str(mpath)}


# ---------------------------------------------------------------------------------------------
# Reader
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DynThorObject:
    """One GT object of one stage (see the module docstring for the fields)."""

    id: str
    type: str
    instance_id: int
    state: str
    box: AABB
    centroid: np.ndarray
    parent: str | None
    inside: bool
    n_views: int
    twin: str | None = None
    attrs: dict = field(default_factory=dict, compare=False)


def _need(d: dict, key: str, where: str):
    if not isinstance(d, dict) or key not in d:
        raise DataError(f"{where}: missing key {key!r}")
    return d[key]


class DynThorSequence:
    """One Dyn-THOR sequence folder.

    Args:
        root: the sequence folder (``OUT/0000_FloorPlan1``).
        require_complete: refuse a folder without ``done.json`` (an unfinished generation).

    Raises:
        DataError / FileNotFoundError: naming the file and the problem (corrupt JSON, non-rigid or
            NaN poses, bad intrinsics, boxes, states or relations).
    """

    def __init__(self, root: str | os.PathLike, require_complete: bool = True):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"Dyn-THOR sequence folder not found: {self.root}")
        if (self.root / "manifest.json").is_file() and not (self.root / "camera.json").exists():
            names = sorted(d.name for d in self.root.iterdir() if (d / "camera.json").is_file())
            shown = ", ".join(names[:8]) + (f", ... ({len(names)} in all)" if len(names) > 8 else "")
            raise DataError(f"{self.root} is a dataset, not a sequence; pick a sequence: "
                            + (f"{shown} (e.g. {self.root / names[0]})" if names else "(none generated yet)"))
        if require_complete and not (self.root / "done.json").is_file():
            raise DataError(f"{self.root / 'done.json'}: missing: the sequence is incomplete "
                            "(generation interrupted; rerun `dsg data dynthor` on the same --out to resume)")
        self._camera = self._read_camera()
        self._ann = self._read_annotations()

    def __repr__(self) -> str:
        return f"DynThorSequence({self.name!r}, scene={self.scene!r}, keyframes={self.num_keyframes()})"

    # -- metadata ---------------------------------------------------------------------------------
    def _read_camera(self) -> dict:
        p = self.root / "camera.json"
        d = read_json(p, "Dyn-THOR camera file")
        w = str(p)
        if not isinstance(d, dict):
            raise DataError(f"{w}: must be a JSON object")
        if d.get("format") != FORMAT:
            raise DataError(f"{w}: not a Dyn-THOR camera file (format {d.get('format')!r})")
        if int(d.get("format_version", 0)) > FORMAT_VERSION:
            raise DataError(f"{w}: format version {d.get('format_version')} is newer than this reader "
                            f"({FORMAT_VERSION})")
        try:
            K = np.asarray(_need(d, "K", w), np.float64)
            width, height = int(_need(d, "width", w)), int(_need(d, "height", w))
            scale = float(_need(d, "depth_scale", w))
        except (TypeError, ValueError) as e:
            raise DataError(f"{w}: bad intrinsics ({e})") from e
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise DataError(f"{w}: K must be a finite 3x3 with positive focal lengths, got {K.tolist()}")
        if width <= 0 or height <= 0 or scale <= 0:
            raise DataError(f"{w}: width, height and depth_scale must be positive")
        stages = list(_need(d, "stages", w))
        poses = {}
        for key in ("poses", "poses_gt"):
            block = _need(d, key, w)
            for s in stages:
                arr = _need(block, s, f"{w}: {key}")
                try:
                    arr = np.asarray(arr, np.float64)
                except (TypeError, ValueError) as e:
                    raise DataError(f"{w}: {key}.{s} is not a list of 4x4 numbers ({e})") from e
                if arr.ndim != 3 or arr.shape[1:] != (4, 4):
                    raise DataError(f"{w}: {key}.{s} must be [N, 4, 4], got shape {arr.shape}")
                for i, T in enumerate(arr):
                    try:
                        check_rigid(T, name=f"{w}: {key}.{s}[{i}]")
                    except ValueError as e:
                        raise DataError(str(e)) from e
                poses[(key, s)] = arr
        n = {len(poses[("poses", s)]) for s in stages} | {len(poses[("poses_gt", s)]) for s in stages}
        if len(n) != 1:
            raise DataError(f"{w}: stages have different keyframe counts {sorted(n)} (the trajectory is shared)")
        self.K, self.width, self.height, self.depth_scale = K, width, height, scale
        self.stages = stages
        self._poses = poses
        return d

    def _read_annotations(self) -> dict:
        p = self.root / "annotations.json"
        w = str(p)
        d = read_json(p, "Dyn-THOR annotation file")
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise DataError(f"{w}: not a Dyn-THOR annotation file")
        objs = _need(d, "objects", w)
        rels = _need(d, "relations", w)
        self._objects: dict[str, list[DynThorObject]] = {}
        for s in self.stages:
            out = []
            for k, r in enumerate(_need(objs, s, f"{w}: objects")):
                where = f"{w}: objects.{s}[{k}]"
                try:
                    box = AABB.from_dict(_need(r, "box", where))
                    state = str(_need(r, "state", where))
                    ob = DynThorObject(id=str(_need(r, "id", where)), type=str(_need(r, "type", where)),
                                       instance_id=int(_need(r, "instance_id", where)), state=state, box=box,
                                       centroid=np.asarray(r.get("centroid", box.center), np.float64),
                                       parent=r.get("parent"), inside=bool(r.get("inside", False)),
                                       n_views=int(r.get("n_views", 0)), twin=r.get("twin"),
                                       attrs={k2: v for k2, v in r.items() if k2 in
                                              ("pickupable", "moveable", "receptacle")})
                except (TypeError, ValueError, KeyError) as e:
                    raise DataError(f"{where}: bad object record ({e})") from e
                if state not in NODE_STATES:
                    raise DataError(f"{where}: state {state!r} is not one of {list(NODE_STATES)}")
                if not np.all(np.isfinite(ob.centroid)) or ob.centroid.shape != (3,):
                    raise DataError(f"{where}: centroid must be 3 finite numbers")
                out.append(ob)
            ids = [o.id for o in out]
            if len(set(ids)) != len(ids):
                raise DataError(f"{w}: objects.{s} has duplicate ids")
            self._objects[s] = out
            idset = set(ids)
            for k, t in enumerate(_need(rels, s, f"{w}: relations")):
                if not isinstance(t, list) or len(t) < 3:
                    raise DataError(f"{w}: relations.{s}[{k}] must be [subject, predicate, object, rule]")
                try:
                    vocab.check_predicate(t[1])
                except ValueError as e:
                    raise DataError(f"{w}: relations.{s}[{k}]: {e}") from e
                for nid in (t[0], t[2]):
                    if nid not in idset:
                        raise DataError(f"{w}: relations.{s}[{k}] refers to {nid!r}, not an object of {s}")
        try:
            self._instances = {int(k): str(v) for k, v in _need(d, "instances", w).items()}
        except (TypeError, ValueError, AttributeError) as e:
            raise DataError(f"{w}: instances must map integer ids to object ids ({e})") from e
        return d

    @property
    def name(self) -> str:
        return str(self._ann["sequence"])

    @property
    def scene(self) -> str:
        return str(self._ann["scene"])

    @property
    def kind(self) -> str:
        return str(self._ann["kind"])

    @property
    def seed(self) -> int:
        return int(self._ann["seed"])

    @property
    def annotations(self) -> dict:
        return self._ann

    @property
    def digest(self) -> str | None:
        """The sequence's content identity: the SHA-256 of its file index recorded in ``done.json``.

        A ``done.json`` from before the index was recorded gives the SHA-256 of its own bytes (it
        holds the config sha, file count and bytes); None without a ``done.json``.
        """
        p = self.root / "done.json"
        if not p.is_file():
            return None
        raw = p.read_bytes()
        try:
            d = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            d = None
        if isinstance(d, dict) and isinstance(d.get("digest"), str):
            return d["digest"]
        return hashlib.sha256(raw).hexdigest()

    @property
    def camera(self) -> dict:
        return self._camera

    @property
    def relocations(self) -> list[dict]:
        return list(self._ann.get("relocations", []))

    @property
    def instance_ids(self) -> dict[int, str]:
        return dict(self._instances)

    def _stage(self, stage: str | int) -> str:
        if isinstance(stage, (int, np.integer)) and not isinstance(stage, bool):
            if not -len(self.stages) <= int(stage) < len(self.stages):
                raise IndexError(f"stage index {stage} out of range for {self.stages}")
            return self.stages[int(stage)]
        if stage not in self.stages:
            raise KeyError(f"unknown stage {stage!r}; stages: {self.stages}")
        return str(stage)

    def num_keyframes(self, stage: str | int = 0) -> int:
        return len(self._poses[("poses", self._stage(stage))])

    def __len__(self) -> int:
        return self.num_keyframes(0)

    def poses(self, stage: str | int = 0, gt: bool = False) -> np.ndarray:
        """``[N, 4, 4]`` T_wc of a stage: the recorded poses (noisy in a realistic stage 2) or the
        true ones the images were rendered from (``gt=True``)."""
        return self._poses[("poses_gt" if gt else "poses", self._stage(stage))].copy()

    # -- frames -----------------------------------------------------------------------------------
    def frame_paths(self, stage: str | int, index: int) -> dict[str, Path]:
        s = self._stage(stage)
        n = self.num_keyframes(s)
        if not 0 <= int(index) < n:
            raise IndexError(f"keyframe {index} out of range [0, {n}) in {self.root}/{s}")
        return {k: self.root / s / k / f"{int(index):06d}.png" for k in ("rgb", "depth", "instance")}

    def frame(self, stage: str | int, index: int) -> Frame:
        """Keyframe ``index`` of ``stage`` as a :class:`~dsg_env.geometry.Frame` (instance ids included)."""
        s = self._stage(stage)
        paths = self.frame_paths(s, index)
        for k, p in paths.items():
            if not p.is_file():
                raise DataError(f"{p}: missing {k} image of keyframe {index} ({self.num_keyframes(s)} keyframes "
                                f"listed in {self.root / 'camera.json'})")
        rgb = as_rgb(read_image(paths["rgb"], "RGB image"), str(paths["rgb"]))
        want = (self.height, self.width)
        if rgb.shape[:2] != want:
            raise DataError(f"{paths['rgb']}: image is {rgb.shape[1]}x{rgb.shape[0]}, camera.json says "
                            f"{self.width}x{self.height}")
        raw = read_image(paths["depth"], "depth image")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise DataError(f"{paths['depth']}: depth must be a 16-bit single-channel PNG, got {raw.dtype} "
                            f"{raw.shape}")
        if raw.shape != want:
            raise DataError(f"{paths['depth']}: depth is {raw.shape[1]}x{raw.shape[0]}, expected "
                            f"{self.width}x{self.height}")
        depth = read_depth(paths["depth"], self.depth_scale)
        inst = read_image(paths["instance"], "instance image")
        if inst.dtype != np.uint16 or inst.shape != want:
            raise DataError(f"{paths['instance']}: instance image must be 16-bit {self.width}x{self.height}, got "
                            f"{inst.dtype} {inst.shape[::-1]}")
        T = self._poses[("poses", s)][int(index)].copy()
        T_gt = self._poses[("poses_gt", s)][int(index)].copy()
        return Frame(rgb=rgb, depth=depth, K=self.K.copy(), T_wc=T, index=int(index), instance=inst.astype(np.int32),
                     instance_ids=dict(self._instances),
                     meta={"dataset": "dynthor", "sequence": self.name, "scene": self.scene, "kind": self.kind,
                           "stage": s, "T_wc_gt": T_gt})

    def frames(self, stage: str | int = 0, stride: int = 1) -> Iterator[Frame]:
        if int(stride) < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        for i in range(0, self.num_keyframes(stage), int(stride)):
            yield self.frame(stage, i)

    # -- ground truth -----------------------------------------------------------------------------
    def objects(self, stage: str | int = -1) -> list[DynThorObject]:
        """GT objects of a stage (default: the last), sorted by id; stage 2 holds the ``#old`` twins."""
        s = self._stage(stage)
        return list(self._objects[s])

    def relations(self, stage: str | int = -1) -> list[tuple[str, str, str]]:
        s = self._stage(stage)
        return [(t[0], vocab.check_predicate(t[1]), t[2]) for t in self._ann["relations"][s]]

    def gt_graph(self, stage: str | int = -1, observed_only: bool = False) -> SceneGraph:
        """The GT :class:`SceneGraph` of a stage (default: the last) with that stage's relations.

        For the last stage: every final object (``stable``/``appeared``, objectId as node id) plus
        each relocated object's pre-relocation instance (``<objectId>#old``, ``missing``, the old
        box), as :func:`dsg_env.eval.nodes.gt_objects_from_graph` expects; ``attrs["twin"]`` links
        the pair. The graph's stage history holds every stage up to ``stage``.

        Args:
            observed_only: keep only objects seen in at least one keyframe of the stage (``n_views``;
                for a ``missing`` twin: its empty place seen); relations between kept objects only.
        """
        s = self._stage(stage)
        g = SceneGraph(name=f"dynthor:{self.name}:{s}",
                       meta={"dataset": "dynthor", "sequence": self.name, "scene": self.scene, "stage": s})
        upto = self.stages[: self.stages.index(s) + 1]
        for k, st in enumerate(upto):
            g.begin_stage(st)
            keep = [o for o in self._objects[st] if not observed_only or o.n_views > 0]
            keep_ids = {o.id for o in keep}
            for nid in list(g.node_ids()):
                if nid not in keep_ids:
                    g.remove_node(nid, reason="not in stage")
            for o in keep:
                attrs = {"instance_id": o.instance_id, "type": o.type, "parent": o.parent, "inside": o.inside,
                         "n_views": o.n_views, **o.attrs}
                if o.twin is not None:
                    attrs["twin"] = o.twin
                    attrs["change"] = "relocated"
                if o.id in g:
                    g.update_node(o.id, state=o.state, box=o.box, centroid=o.centroid, attrs=attrs)
                else:
                    g.add_node(o.id, o.type, state=o.state, box=o.box, centroid=o.centroid, attrs=attrs)
            if k < len(upto) - 1:
                continue
            for t in self._ann["relations"][st]:
                if t[0] in keep_ids and t[2] in keep_ids:
                    g.add_edge(t[0], t[1], t[2], confidence=1.0, source="gt", attrs={"rule": t[3]} if len(t) > 3
                               else {})
        return g


class DynThorDataset:
    """A generated Dyn-THOR folder (``manifest.json`` + sequence folders).

    Args:
        root: the dataset folder.
        allow_incomplete: skip unfinished or damaged sequences (:func:`check_sequence`, sizes only)
            instead of raising; ``problems`` maps their names to ``(state, detail)``.
    """

    def __init__(self, root: str | os.PathLike, allow_incomplete: bool = False):
        self.root = Path(root)
        mp = self.root / "manifest.json"
        m = read_json(mp, "Dyn-THOR manifest")
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise DataError(f"{mp}: not a Dyn-THOR manifest")
        if int(m.get("format_version", 0)) > FORMAT_VERSION:
            raise DataError(f"{mp}: format version {m.get('format_version')} is newer than this reader")
        self.manifest = m
        try:
            self.config = DynThorConfig.from_dict(m["config"])
        except (KeyError, TypeError) as e:
            raise DataError(f"{mp}: bad config ({e})") from e
        names = [s["name"] for s in _need(m, "sequences", str(mp))]
        self.problems: dict[str, tuple[str, str]] = {}
        for n in names:
            state, detail = check_sequence(self.root / n)
            if state != "complete":
                self.problems[n] = (state, detail)
        if self.problems and not allow_incomplete:
            bad = list(self.problems)
            raise DataError(f"{mp}: {len(bad)} sequence(s) incomplete, missing or damaged: {bad[:5]} "
                            f"({self.problems[bad[0]][1]}; resume with `dsg data dynthor` on the same --out, "
                            "which regenerates them, or pass allow_incomplete=True)")
        self.names = [n for n in names if n not in self.problems]
        self._cache: dict[str, DynThorSequence] = {}

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[DynThorSequence]:
        for n in self.names:
            yield self[n]

    def __getitem__(self, key: int | str) -> DynThorSequence:
        name = self.names[key] if isinstance(key, int) else key
        if name not in self.names:
            raise KeyError(f"no sequence {name!r} in {self.root}; sequences: {self.names}")
        if name not in self._cache:
            self._cache[name] = DynThorSequence(self.root / name)
        return self._cache[name]

    def split(self, split: str) -> list[DynThorSequence]:
        return [s for s in self if split_of(s.seed) == split]


# ---------------------------------------------------------------------------------------------
# Stats
# ---------------------------------------------------------------------------------------------
def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def dataset_stats(root: str | os.PathLike, verify: bool = False) -> dict:
    """Counts over a generated dataset (sequences, keyframes, objects, relocations, relations, sizes).

    Unfinished and damaged sequences (a file missing or of another size than ``done.json`` records;
    with ``verify`` also another SHA-256) are counted and named, not read.
    """
    ds = DynThorDataset(root, allow_incomplete=True)
    problems = dict(ds.problems)
    if verify:
        for n in ds.names:
            state, detail = check_sequence(ds.root / n, verify=True)
            if state != "complete":
                problems[n] = (state, detail)
        ds.names = [n for n in ds.names if n not in problems]
    rows = []
    for seq in ds:
        objs1, objs2 = seq.objects(0), seq.objects(-1)
        rel_counts: dict[str, int] = {}
        for s in seq.stages:
            for _, p, _ in seq.relations(s):
                rel_counts[p] = rel_counts.get(p, 0) + 1
        relv = [r["visibility"] for r in seq.relocations]
        rows.append({
            "name": seq.name, "kind": seq.kind, "keyframes": seq.num_keyframes(0) * len(seq.stages),
            "objects": len(objs1), "observed": sum(o.n_views > 0 for o in objs1),
            "stable": sum(o.state == NodeState.STABLE for o in objs2), "appeared": sum(o.state == NodeState.APPEARED for o in objs2),
            "missing": sum(o.state == NodeState.MISSING for o in objs2), "relations": rel_counts,
            "min_reloc_views": min((min(v.values()) for v in relv), default=0),
            "bytes": _du(seq.root),
        })
    kinds: dict[str, int] = {}
    preds: dict[str, int] = {}
    for r in rows:
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
        for p, c in r["relations"].items():
            preds[p] = preds.get(p, 0) + c
    damaged = {n: d for n, (state, d) in problems.items() if state == "damaged"}
    return {"root": str(ds.root), "sequences": len(rows),
            "incomplete": len(ds.manifest["sequences"]) - len(rows) - len(damaged), "damaged": damaged,
            "kinds": kinds, "keyframes": sum(r["keyframes"] for r in rows),
            "objects": sum(r["objects"] for r in rows), "observed": sum(r["observed"] for r in rows),
            "relocated": sum(r["appeared"] for r in rows), "missing": sum(r["missing"] for r in rows),
            "relations": dict(sorted(preds.items())), "bytes": _du(ds.root), "per_sequence": rows,
            "config": ds.manifest.get("config", {}), "package_version": ds.manifest.get("package_version")}


def format_stats(st: dict) -> str:
    cfg = st.get("config", {})
    lines = [f"Dyn-THOR dataset {st['root']} (dsg-env {st.get('package_version')}, preset {cfg.get('preset')}, "
             f"{cfg.get('width')}x{cfg.get('height')}, realistic={cfg.get('realistic')})",
             f"sequences: {st['sequences']} complete, {st['incomplete']} incomplete, "
             f"{len(st.get('damaged', {}))} damaged; kinds: "
             + ", ".join(f"{k} {v}" for k, v in sorted(st["kinds"].items())),
             *(f"damaged: {n}: {d} (regenerate with `dsg data dynthor` on the same --out)"
               for n, d in st.get("damaged", {}).items()),
             f"keyframes: {st['keyframes']} (both stages)",
             f"objects: {st['objects']} ({st['observed']} seen in stage 1, "
             f"{100.0 * st['observed'] / max(1, st['objects']):.1f}%); relocated: {st['relocated']} "
             f"(missing twins {st['missing']})",
             "relations (both stages): " + ", ".join(f"{p} {c}" for p, c in st["relations"].items()),
             f"size on disk: {st['bytes'] / 1e6:.1f} MB",
             "",
             f"{'sequence':<24} {'kind':<12} {'kf':>4} {'obj':>4} {'seen':>4} {'reloc':>5} {'minv':>4} "
             f"{'rels':>5} {'MB':>7}"]
    for r in st["per_sequence"]:
        lines.append(f"{r['name']:<24} {r['kind']:<12} {r['keyframes']:>4} {r['objects']:>4} {r['observed']:>4} "
                     f"{r['appeared']:>5} {r['min_reloc_views']:>4} {sum(r['relations'].values()):>5} "
                     f"{r['bytes'] / 1e6:>7.2f}")
    return "\n".join(lines)
