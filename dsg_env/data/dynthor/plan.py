"""Dyn-THOR planning, steps 1-4 of :mod:`dsg_env.data.dynthor`: the stage-1 scene, a relocation,
the trajectory that shows both stages, and the check by rendering that every relocated object and
its emptied place are seen often enough (else more visits, then another draw)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dsg_env.data.dynthor.config import DynThorConfig, GenerationError, scene_for_seed, sequence_name
from dsg_env.data.trajectory import TrajectoryPlanner, ViewTarget
from dsg_env.geometry import project

__all__ = ["RelocationPlan", "Stage1Scene", "load_scene", "plan_relocation"]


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



@dataclass
class Stage1Scene:
    """The stage-1 scene of a sequence: the simulator, its clean renderer and what each relocation
    attempt starts from (layout, objects, their surface points)."""

    sim: object  # BuiltinSimulator, its scene is relocated in place by each attempt
    K: np.ndarray  # [3, 3] intrinsics
    renderer: object  # the clean Renderer (stage 1, and the visibility checks)
    render_config: object  # its RenderConfig (stage 2 of a realistic sequence changes the ambient light)
    reach: np.ndarray  # reachable agent positions
    receptacles: list[str]
    state1: object  # the stage-1 layout, restored before each attempt
    objs1: dict  # objectId -> stage-1 object
    pts1: dict[str, np.ndarray]  # objectId -> surface points at the stage-1 place (non-structural objects)
    cs1: object  # the compiled stage-1 scene
    n_iid: int  # 1 + the largest instance id


@dataclass
class RelocationPlan:
    """A relocation that passed the visibility check, with the trajectory that shows it."""

    rels: list  # the relocations
    objs2: dict  # objectId -> stage-2 object
    cs2: object  # the compiled stage-2 scene
    traj: object  # the planned Trajectory
    poses: list[np.ndarray]  # its keyframe T_wc, shared by both stages
    v1: _Views
    v2: _Views
    vis: dict[str, dict[str, int]]  # relocated objectId -> keyframe counts of its four views
    attempt: int = 0
    rejected: list[dict] = field(default_factory=list)  # earlier attempts and the objects they excluded


def load_scene(seed: int, cfg: DynThorConfig) -> Stage1Scene:
    from dsg_env.sim.builtin.renderer import CompiledScene, RenderConfig, Renderer
    from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

    scene, _, layout = scene_for_seed(seed)
    sim = BuiltinSimulator(BuiltinConfig(width=cfg.width, height=cfg.height, fov=cfg.fov, shadows=cfg.shadows,
                                         nthreads=cfg.threads))
    sim.reset(scene, layout)
    sc = sim.scene
    reach = sim.reachable_positions()
    info = sim.room_info()
    rcfg = RenderConfig(width=cfg.width, height=cfg.height, fov=cfg.fov, shadows=cfg.shadows, nthreads=cfg.threads)
    clean = Renderer(rcfg)
    npts = int(cfg.points_per_object)
    state1 = sc.layout_state()
    objs1 = {o.object_id: o for o in sim.objects()}
    pts1 = {oid: sim.object_points(oid, npts, seed=0) for oid, o in objs1.items() if not o.structural}
    cs1 = CompiledScene(sc)
    n_iid = 1 + max(o.instance_id for o in sc.objects)
    return Stage1Scene(sim, clean.K.copy(), clean, rcfg, reach, list(info.receptacles), state1, objs1, pts1, cs1, n_iid)


def _view_targets(s: Stage1Scene, rels: list, pts2: dict[str, np.ndarray], cfg: DynThorConfig) -> list[ViewTarget]:
    """What the trajectory must look at: each relocated object's old and new place (both stages),
    every receptacle and every other pickupable object (stage 1)."""
    moved = {r.object_id for r in rels}
    targets = []
    for r in rels:
        targets.append(ViewTarget("old:" + r.object_id, "place", s.pts1[r.object_id], (0, 1), cfg.min_views))
        targets.append(ViewTarget("new:" + r.object_id, "place", pts2[r.object_id], (0, 1), cfg.min_views))
    for rid in s.receptacles:
        targets.append(ViewTarget("receptacle:" + rid, "receptacle", s.pts1[rid], (0,), cfg.receptacle_need))
    for oid, o in sorted(s.objs1.items()):
        if not o.structural and o.pickupable and oid not in moved:
            targets.append(ViewTarget("object:" + oid, "object", s.pts1[oid], (0,), 1))
    return targets


def _relocation_views(s: Stage1Scene, rels: list, v1: _Views, v2: _Views, thr: int) -> dict[str, dict[str, int]]:
    """Keyframes in which each relocated object is seen at its old place (stage 1) and its new one
    (stage 2), and in which its other place is in view empty."""
    vis = {}
    for r in rels:
        iid = s.objs1[r.object_id].instance_id
        vis[r.object_id] = {"stage1_at_old": int((v1.pixels[:, iid] >= thr).sum()),
                            "stage2_at_new": int((v2.pixels[:, iid] >= thr).sum()),
                            "stage2_old_place": int(v2.places["old:" + r.object_id].sum()),
                            "stage1_new_place": int(v1.places["new:" + r.object_id].sum())}
    return vis


def _shortfall(vis: dict[str, dict[str, int]], min_views: int) -> dict[str, int]:
    """Target name (``old:``/``new:`` + objectId) -> keyframes it lacks of ``min_views``."""
    short: dict[str, int] = {}
    for oid, c in vis.items():
        d_old = min_views - min(c["stage1_at_old"], c["stage2_old_place"])
        d_new = min_views - min(c["stage2_at_new"], c["stage1_new_place"])
        if d_old > 0:
            short["old:" + oid] = d_old
        if d_new > 0:
            short["new:" + oid] = d_new
    return short


def _plan_attempt(s: Stage1Scene, seed: int, attempt: int, n_rel: int, excluded: set[str],
                  cfg: DynThorConfig) -> tuple[RelocationPlan | None, set[str]]:
    """One relocation draw and up to three trajectory plans (each giving the places seen too rarely
    more visits): the plan, or None and the objects to exclude from the next draw."""
    from dsg_env.sim import relocation as reloc
    from dsg_env.sim.builtin.renderer import CompiledScene

    sim, sc = s.sim, s.sim.scene
    sc.apply_layout(s.state1)
    rels = reloc.relocate_random(sc, np.random.default_rng([int(cfg.seed), int(seed), 2, attempt]), n_rel,
                                 reachable_xy=s.reach[:, :2], exclude_ids=sorted(excluded))
    if n_rel > 0 and not rels:
        raise GenerationError(f"{sequence_name(seed)}: no object could be relocated (excluded: {sorted(excluded)})")
    objs2 = {o.object_id: o for o in sim.objects()}
    pts2 = {r.object_id: sim.object_points(r.object_id, int(cfg.points_per_object), seed=0) for r in rels}
    cs2 = CompiledScene(sc)
    targets = _view_targets(s, rels, pts2, cfg)
    planner = TrajectoryPlanner(s.reach, sim.config.grid_size, sim.config.camera_height, s.K, cfg.width,
                                cfg.height, [s.cs1.raycaster, cs2.raycaster], start=sim.agent_xy,
                                config=cfg.trajectory)
    extra: dict[str, int] = {}
    bad: set[str] = set()
    for _round in range(3):
        traj = planner.plan(targets, extra)
        if traj.unmet:
            return None, {n.split(":", 1)[1] for n in traj.unmet}
        poses = [kp.T_wc(sim.config.camera_height) for kp in traj.keyframes]
        v1 = _stage_views(s.renderer, s.cs1, poses, s.n_iid,
                          {"new:" + r.object_id: pts2[r.object_id] for r in rels}, cfg.place_min_fraction)
        v2 = _stage_views(s.renderer, cs2, poses, s.n_iid,
                          {"old:" + r.object_id: s.pts1[r.object_id] for r in rels}, cfg.place_min_fraction)
        vis = _relocation_views(s, rels, v1, v2, cfg.pixel_threshold)
        short = _shortfall(vis, cfg.min_views)
        if not short:
            return RelocationPlan(rels, objs2, cs2, traj, poses, v1, v2, vis, attempt), bad
        for k, d in short.items():
            extra[k] = extra.get(k, 0) + d
        bad = {k.split(":", 1)[1] for k in short}
    return None, bad


def plan_relocation(s: Stage1Scene, seed: int, cfg: DynThorConfig) -> RelocationPlan:
    """Draw relocations until one is seen well enough (steps 2-4 of :mod:`dsg_env.data.dynthor`)."""
    rng = np.random.default_rng([int(cfg.seed), int(seed), 1])
    n_rel = int(rng.integers(cfg.min_relocated, cfg.max_relocated + 1))
    excluded: set[str] = set()
    log = []
    for attempt in range(int(cfg.max_attempts)):
        plan, bad = _plan_attempt(s, seed, attempt, n_rel, excluded, cfg)
        if plan is not None:
            plan.rejected = log
            return plan
        log.append({"attempt": attempt, "excluded": sorted(bad)})
        excluded |= bad
    name = sequence_name(seed)
    raise GenerationError(f"{name} ({scene_for_seed(seed)[0]}): relocated objects could not be seen in >= "
                          f"{cfg.min_views} keyframes per stage after {cfg.max_attempts} attempts "
                          f"(excluded {sorted(excluded)})")
