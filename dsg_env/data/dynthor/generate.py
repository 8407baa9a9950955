"""Dyn-THOR generation: one sequence (:func:`generate_sequence`: the plan of :mod:`.plan`, then
rendering and writing its files) and a resumable dataset of them (:func:`generate_dataset`). The
steps and the files written: :mod:`dsg_env.data.dynthor`."""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dsg_env import __version__
from dsg_env.data.dynthor.check import check_sequence, index_digest
from dsg_env.data.dynthor.config import (
    _RUNTIME_FIELDS,
    FORMAT,
    FORMAT_VERSION,
    OLD_SUFFIX,
    SPLITS,
    STAGES,
    DynThorConfig,
    GenerationError,
    scene_for_seed,
    sequence_name,
    split_of,
    split_seeds,
)
from dsg_env.data.dynthor.plan import RelocationPlan, Stage1Scene, load_scene, plan_relocation
from dsg_env.data.gt_relations import RelationObject, gt_relations
from dsg_env.data.io import DataError, read_json, write_bytes_atomic, write_json_atomic
from dsg_env.data.io import encode_png as _encode_png
from dsg_env.data.nuisance import StageNuisance, depth_noise, motion_blur, perturb_pose, photometric
from dsg_env.data.trajectory import KeyPose
from dsg_env.geometry import AABB, project, world_to_unity
from dsg_env.graph import vocab
from dsg_env.graph.relation_rules import RelationRules
from dsg_env.graph.state import NodeState

__all__ = ["generate_dataset", "generate_sequence"]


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


@dataclass
class _FileIndex:
    """The files written so far: relative path -> bytes and SHA-256 (recorded in ``done.json``)."""

    root: Path
    fsync: bool
    sizes: dict[str, int] = field(default_factory=dict)
    digests: dict[str, str] = field(default_factory=dict)

    def add(self, rel: str, data: bytes) -> None:
        self.sizes[rel], self.digests[rel] = len(data), hashlib.sha256(data).hexdigest()

    def write(self, rel: str, data: bytes) -> None:
        write_bytes_atomic(self.root / rel, data, fsync=self.fsync)
        self.add(rel, data)

    def write_json(self, rel: str, obj) -> None:
        self.add(rel, write_json_atomic(self.root / rel, obj, fsync=self.fsync).read_bytes())

    @property
    def files(self) -> int:
        return len(self.sizes)

    @property
    def bytes(self) -> int:
        return sum(self.sizes.values())


def _frame_pngs(name: str, rgb: np.ndarray, depth: np.ndarray, inst: np.ndarray,
                cfg: DynThorConfig) -> dict[str, bytes]:
    """The three PNGs of a keyframe (RGB 8-bit, depth 16-bit in ``1 / depth_scale`` m, instance 16-bit)."""
    files = {"rgb": rgb, "depth": np.rint(np.asarray(depth, np.float64) * cfg.depth_scale), "instance": inst}
    out = {}
    for kind_, arr in files.items():
        if kind_ == "depth":
            if arr.max(initial=0) > 65535:
                raise GenerationError(f"{name}: depth beyond the 16-bit range at scale {cfg.depth_scale}")
            arr = arr.astype(np.uint16)
        elif kind_ == "instance":
            if int(arr.max(initial=0)) > 65535:
                raise GenerationError(f"{name}: instance id beyond 16 bits")
            arr = arr.astype(np.uint16)
        out[kind_] = _encode_png(arr, cfg.png_compression)
    return out


def _render_stages(s: Stage1Scene, plan: RelocationPlan, seed: int, cfg: DynThorConfig, index: _FileIndex,
                   progress: bool) -> tuple[dict[str, list], StageNuisance | None]:
    """Render and write every keyframe of both stages (stage-2 nuisances when ``realistic``).

    Returns:
        The recorded poses per stage (noisy in a realistic stage 2) and the stage-2 nuisance (or None).
    """
    from dsg_env.sim.builtin.renderer import Renderer

    name = sequence_name(seed)
    K = s.K
    nrng = np.random.default_rng([int(cfg.seed), int(seed), 3])
    stage_nuis = StageNuisance.sample(nrng, cfg.nuisance) if cfg.realistic else None
    renderers = {"stage1": s.renderer,
                 "stage2": Renderer(replace(s.render_config, ambient=stage_nuis.ambient)) if stage_nuis
                 else s.renderer}
    scenes = {"stage1": s.cs1, "stage2": plan.cs2}
    recorded: dict[str, list] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=2 * len(plan.poses), desc=name, unit="frame", leave=False, disable=None)  # none in a log
    for stage in STAGES:
        rec = []
        prev = None
        for i, T in enumerate(plan.poses):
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
            for kind_, data in _frame_pngs(name, rgb, depth, inst, cfg).items():
                index.write(f"{stage}/{kind_}/{i:06d}.png", data)
            if bar is not None:
                bar.update(1)
        recorded[stage] = rec
    if bar is not None:
        bar.close()
    return recorded, stage_nuis


def _camera(s: Stage1Scene, plan: RelocationPlan, seed: int, recorded: dict[str, list], cfg: DynThorConfig) -> dict:
    """``camera.json``: intrinsics, recorded and true poses per stage, the trajectory and its actions."""
    K, traj = s.K, plan.traj
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION, "sequence": sequence_name(seed),
        "width": int(cfg.width), "height": int(cfg.height), "fov": float(cfg.fov),
        "K": [[round(float(v), 9) for v in row] for row in K], "depth_scale": float(cfg.depth_scale),
        "camera_height": float(s.sim.config.camera_height), "stages": list(STAGES),
        "poses": {st: [_rigid_json(T) for T in recorded[st]] for st in STAGES},
        "poses_gt": {st: [_rigid_json(T) for T in plan.poses] for st in STAGES},
        "trajectory": {"keyframes": [kp.to_dict() for kp in traj.keyframes],
                       "visits": [{"position": [round(float(v), 4) for v in s.reach[p]], "target": t}
                                  for p, t in traj.visits],
                       "path_length": traj.path_length, "dense_poses": traj.dense_poses},
        "actions": [_teleport_action(kp) for kp in traj.keyframes],
    }


def generate_sequence(out_dir: str | os.PathLike, seed: int, config: DynThorConfig | None = None,
                      progress: bool = False) -> dict:
    """Generate one sequence into ``out_dir / sequence_name(seed)`` (overwriting its files).

    Returns:
        A summary: name, scene, relocated count, keyframes, seconds (plan / render+write), bytes.

    Raises:
        GenerationError: no relocation could be made visible enough within ``max_attempts``.
    """
    cfg = (config or DynThorConfig()).validate()
    t0 = time.perf_counter()
    name = sequence_name(seed)
    scene, kind, _ = scene_for_seed(seed)
    root = Path(out_dir) / name
    s = load_scene(seed, cfg)
    plan = plan_relocation(s, seed, cfg)
    t_plan = time.perf_counter() - t0

    if root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True)
    index = _FileIndex(root, cfg.fsync)
    recorded, stage_nuis = _render_stages(s, plan, seed, cfg, index, progress)
    index.write_json("camera.json", _camera(s, plan, seed, recorded, cfg))
    index.write_json("annotations.json", _annotations(s, plan, seed, stage_nuis, cfg))
    n_files, n_bytes = index.files, index.bytes
    write_json_atomic(root / "done.json", {"sequence": name, "files": n_files, "bytes": n_bytes,
                                           "config_sha": cfg.sha(), "format_version": FORMAT_VERSION,
                                           "sizes": index.sizes, "sha256": index.digests,
                                           "digest": index_digest(index.sizes, index.digests)},
                      fsync=True)
    t_all = time.perf_counter() - t0
    return {"name": name, "scene": scene, "kind": kind, "seed": int(seed), "relocated": len(plan.rels),
            "keyframes": len(plan.poses), "attempts": plan.attempt + 1, "plan_s": t_plan,
            "write_s": t_all - t_plan, "total_s": t_all, "bytes": n_bytes, "files": n_files}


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


def _stage_objects(s: Stage1Scene, plan: RelocationPlan, thr: int) -> dict[str, list[dict]]:
    """The object records of both stages: stage 1 all ``stable``; in stage 2 each relocated object
    ``appeared`` at its new box beside its ``#old`` twin, ``missing`` at the old one."""
    moved = {r.object_id for r in plan.rels}
    st1, st2 = [], []
    for _oid, o in sorted(s.objs1.items()):
        if o.structural:
            continue
        st1.append(_obj_record(o, NodeState.STABLE, int((plan.v1.pixels[:, o.instance_id] >= thr).sum())))
    for oid, o in sorted(plan.objs2.items()):
        if o.structural:
            continue
        n2 = int((plan.v2.pixels[:, o.instance_id] >= thr).sum())
        if oid in moved:
            rec = _obj_record(o, NodeState.APPEARED, n2)
            rec["twin"] = oid + OLD_SUFFIX
            old = _obj_record(s.objs1[oid], NodeState.MISSING, plan.vis[oid]["stage2_old_place"])
            old["id"] = oid + OLD_SUFFIX
            old["twin"] = oid
            st2 += [rec, old]
        else:
            st2.append(_obj_record(o, NodeState.STABLE, n2))
    st2.sort(key=lambda r: r["id"])
    return {"stage1": st1, "stage2": st2}


def _annotations(s: Stage1Scene, plan: RelocationPlan, seed: int, stage_nuis: StageNuisance | None, cfg: DynThorConfig) -> dict:
    """``annotations.json``: scene, objects and relations per stage, relocations, visibility, nuisance."""
    scene, kind, layout = scene_for_seed(seed)
    thr = cfg.pixel_threshold
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION, "sequence": sequence_name(seed), "scene": scene,
        "kind": kind, "layout_seed": layout, "seed": int(seed), "split": split_of(seed), "stages": list(STAGES),
        "vocab": vocab.as_dict(), "relation_rules": cfg.relations.to_dict(),
        "instances": {str(o.instance_id): o.object_id
                      for o in sorted(s.sim.scene.objects, key=lambda o: o.instance_id) if o.enabled},
        "structural": sorted(oid for oid, o in s.objs1.items() if o.structural),
        "objects": _stage_objects(s, plan, thr),
        "relations": {"stage1": _relations(s.objs1, cfg.relations), "stage2": _relations(plan.objs2, cfg.relations)},
        "relocations": [{**r.to_dict(), "visibility": plan.vis[r.object_id]} for r in plan.rels],
        "visibility": {"min_pixels": int(thr), "min_views": int(cfg.min_views),
                       "place_min_fraction": float(cfg.place_min_fraction)},
        "generation": {"attempt": int(plan.attempt), "rejected": plan.rejected},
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
