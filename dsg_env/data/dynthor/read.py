"""The Dyn-THOR reader: :class:`DynThorSequence` (one sequence folder: camera, annotations, frames,
GT objects, relations and graph) and :class:`DynThorDataset` (a generated folder)."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsg_env.data.dynthor.check import check_sequence
from dsg_env.data.dynthor.config import FORMAT, FORMAT_VERSION, DynThorConfig, split_of
from dsg_env.data.io import DataError, as_rgb, read_depth, read_image, read_json
from dsg_env.geometry import AABB, Frame, check_rigid
from dsg_env.graph import vocab
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NODE_STATES

__all__ = ["DynThorDataset", "DynThorObject", "DynThorSequence"]


@dataclass(frozen=True)
class DynThorObject:
    """One GT object of one stage (fields: :mod:`dsg_env.data.dynthor`, "Object records")."""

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
