"""Reader for 3RScan (Wald et al., ICCV 2019): reference/rescan pairs, posed RGB-D frames, objects.

Layout read (as distributed; ``sequence/`` may also be left zipped as ``sequence.zip``)::

    ROOT/
      3RScan.json                 # [{reference, type, scans: [{reference, transform, rigid, removed, nonrigid}]}]
      objects.json                # optional (3DSSG): {"scans": [{"scan", "objects": [{"id", "label", "global_id", ...}]}]}
      relationships.json          # optional (3DSSG): {"scans": [{"scan", "relationships": [[s, o, id, name]]}]}
      <scan_id>/
        semseg.v2.json            # {"segGroups": [{"objectId", "label", "obb": {"centroid", "axesLengths",
                                  #                 "normalizedAxes"}}]}  (semseg.json as fallback)
        sequence/                 # or sequence.zip with the same members
          _info.txt               # "key = value" lines: m_colorWidth/Height, m_depthWidth/Height,
                                  #  m_calibrationColorIntrinsic / m_calibrationDepthIntrinsic (16 values,
                                  #  row-major 4x4: fx [0], cx [2], fy [5], cy [6]), m_frames.size
          frame-XXXXXX.color.jpg  # colour
          frame-XXXXXX.depth.pgm  # 16-bit depth in millimetres (0 = invalid)
          frame-XXXXXX.pose.txt   # 4x4 camera-to-world, metres, row per line

``objects.json`` and ``relationships.json`` are looked up in ``ROOT`` and ``ROOT/3DSSG`` unless
given explicitly.

Conventions applied:

- World frame of a pair = the **reference scan's** frame (3RScan is z up like dsg-env). A rescan's
  ``transform`` (16 values, **column-major**, translation in **millimetres** as the 3RScan FAQ says;
  ``translation_unit="m"`` if a copy stores metres) maps rescan coordinates into the reference:
  rescan frames get ``T_wc = T_rescan->ref @ pose`` and rescan boxes are transformed by it.
- Intrinsics: 3RScan's principal point counts pixel centres at integers (its backprojection uses
  ``(col - cx) / fx``); dsg-env puts them at ``+0.5``, so ``pixel_center_offset=0.5`` is added to cx, cy.
- Resolution (``resolution``): ``"depth"`` (default, like 3RScan's own backprojection) resizes the
  colour image to the depth size (``INTER_AREA``) and uses the depth intrinsics
  (``m_calibrationDepthIntrinsic``, or the colour ones scaled by the size ratio when absent);
  ``"color"`` upsamples depth to the colour size (nearest neighbour, no invented depths) and uses the
  colour intrinsics.
- Objects: each ``segGroup``'s oriented box (``normalizedAxes`` = three consecutive unit axis
  vectors in the order of ``axesLengths``) becomes the world AABB of its 8 corners. Node ids are
  ``"<label>|<instance id>"`` (reference instance ids; instance ids are consistent across a scene's
  scans), ``"<label>|<instance id>|rescan"`` for instances that exist only in the rescan.

Changes mapped to dsg-env's three states (the rescan-stage graph of :meth:`ThreeRScanPair.rescan_graph`):

- ``removed`` reference instance -> ``missing`` at its reference box.
- ``rigid`` change ``instance_reference -> instance_rescan`` -> the reference instance becomes
  ``missing`` at its old box and a twin node ``appeared`` at the rescan box (``attrs["twin"]`` links
  them both ways). The rescan box comes from the rescan's ``semseg.v2.json``; without it, from the
  reference box moved by the rigid ``transform`` (reference -> rescan, same units as above).
- ``nonrigid`` instance -> ``stable`` (deformed in place, not relocated), ``attrs["nonrigid"] = True``.
- a rescan instance unknown to the reference and not a rigid target -> ``appeared``.
- everything else -> ``stable`` (box from the rescan when it annotates the instance, else the reference).

Ground-truth relations: 3DSSG's predicates are mapped to the project vocabulary by
:data:`RELATION_MAP` (``supported by`` / ``standing on`` / ``lying on`` -> ``on``; ``inside`` /
``standing in`` / ``lying in`` / ``hanging in`` -> ``in``; ``close by`` -> ``next to``); the others
(``left``, ``bigger than``, ...) have no counterpart and stay available unmapped via
:meth:`ThreeRScanScan.relationships`.
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from dsg_env.data.io import DataError, as_rgb, decode_image, depth_from_array, read_json
from dsg_env.geometry import AABB, Frame, aabb_from_points, check_rigid
from dsg_env.graph import vocab
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState

__all__ = [
    "RELATION_MAP",
    "RescanChange",
    "ScanObject",
    "ThreeRScan",
    "ThreeRScanConfig",
    "ThreeRScanPair",
    "ThreeRScanScan",
    "parse_info",
    "transform_from_json",
]

RELATION_MAP: dict[str, str] = {
    "supported by": vocab.ON,
    "standing on": vocab.ON,
    "lying on": vocab.ON,
    "inside": vocab.IN,
    "standing in": vocab.IN,
    "lying in": vocab.IN,
    "hanging in": vocab.IN,
    "close by": vocab.NEXT_TO,
}


@dataclass(frozen=True)
class ThreeRScanConfig:
    """How 3RScan is read.

    Attributes:
        translation_unit: unit of the translations in ``3RScan.json`` transforms, ``"mm"`` (the FAQ)
            or ``"m"``.
        resolution: ``"depth"`` (colour resized to depth) or ``"color"`` (depth resized to colour).
        depth_scale: stored depth units per metre; None: ``m_depthShift`` of ``_info.txt``, else 1000 (mm).
        stride: keep every ``stride``-th frame in :meth:`ThreeRScanScan.frames`.
        invalid_pose: ``"raise"`` on a frame whose pose is not rigid/finite, or ``"skip"`` it in
            :meth:`ThreeRScanScan.frames` (3RScan has some frames with invalid tracking).
        pixel_center_offset: added to cx, cy (see the module docstring).
        objects_json, relationships_json: explicit paths of the 3DSSG files (None: look in the root).
        relation_map: 3DSSG predicate -> vocabulary predicate.
        exclude_labels: object labels to leave out of the graphs (e.g. ``("wall", "floor", "ceiling")``).
    """

    translation_unit: str = "mm"
    resolution: str = "depth"
    depth_scale: float | None = None
    stride: int = 1
    invalid_pose: str = "raise"
    pixel_center_offset: float = 0.5
    objects_json: str | None = None
    relationships_json: str | None = None
    relation_map: dict[str, str] = field(default_factory=lambda: dict(RELATION_MAP))
    exclude_labels: tuple[str, ...] = ()

    def __post_init__(self):
        if self.translation_unit not in ("mm", "m"):
            raise ValueError(f"translation_unit must be 'mm' or 'm', got {self.translation_unit!r}")
        if self.resolution not in ("depth", "color"):
            raise ValueError(f"resolution must be 'depth' or 'color', got {self.resolution!r}")
        if self.invalid_pose not in ("raise", "skip"):
            raise ValueError(f"invalid_pose must be 'raise' or 'skip', got {self.invalid_pose!r}")
        if int(self.stride) < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        if self.depth_scale is not None and self.depth_scale <= 0:
            raise ValueError(f"depth_scale must be positive, got {self.depth_scale}")
        norm = {" ".join(str(k).lower().split()): vocab.check_predicate(v) for k, v in self.relation_map.items()}
        object.__setattr__(self, "relation_map", norm)


def transform_from_json(values, unit: str = "mm", name: str = "transform") -> np.ndarray:
    """4x4 metres transform from 3RScan.json's 16 column-major values.

    Raises:
        DataError: not 16 finite numbers or not a rigid transform (message names ``name``).
    """
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"{name}: transform must be 16 numbers ({e})") from e
    if a.shape != (16,):
        raise DataError(f"{name}: transform must have 16 values, got shape {a.shape}")
    T = a.reshape(4, 4, order="F")
    if unit == "mm":
        T[:3, 3] /= 1000.0
    try:
        return check_rigid(T, name=name)
    except ValueError as e:
        raise DataError(str(e)) from e


def parse_info(text: str, name: str = "_info.txt") -> dict:
    """Parse ``_info.txt``'s ``key = value`` lines (numbers become int/float or float lists)."""
    out: dict = {}
    for ln, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if "=" not in line:
            raise DataError(f"{name}: line {ln} is not 'key = value': {line!r}")
        k, v = (s.strip() for s in line.split("=", 1))
        parts = v.split()
        try:
            nums = [float(p) for p in parts]
        except ValueError:
            out[k] = v
            continue
        if len(nums) == 1:
            out[k] = int(nums[0]) if nums[0].is_integer() and "." not in parts[0] else nums[0]
        else:
            out[k] = nums
    return out


def _k_from_info(vals, name: str, key: str) -> np.ndarray:
    a = np.asarray(vals, dtype=np.float64).reshape(-1)
    if a.shape != (16,):
        raise DataError(f"{name}: {key} must have 16 values, got {a.size}")
    if not np.all(np.isfinite(a)) or a[0] <= 0 or a[5] <= 0:
        raise DataError(f"{name}: {key} has invalid focal lengths or non-finite values: {a.tolist()}")
    return np.array([[a[0], 0.0, a[2]], [0.0, a[5], a[6]], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Sequence storage: a folder or a zip archive
# ---------------------------------------------------------------------------------------------
class _SequenceStore:
    """Read members of ``<scan>/sequence/`` or ``<scan>/sequence.zip`` by file name."""

    def __init__(self, scan_dir: Path):
        self.dir = scan_dir / "sequence"
        self.zip_path = scan_dir / "sequence.zip"
        self._zip: zipfile.ZipFile | None = None
        self._members: dict[str, str] = {}
        if self.dir.is_dir():
            self.kind = "dir"
        elif self.zip_path.is_file():
            self.kind = "zip"
            try:
                self._zip = zipfile.ZipFile(self.zip_path)
            except zipfile.BadZipFile as e:
                raise DataError(f"{self.zip_path}: corrupt zip archive ({e})") from e
            for m in self._zip.namelist():
                self._members.setdefault(m.rsplit("/", 1)[-1], m)
        else:
            raise FileNotFoundError(f"3RScan sequence not found: neither {self.dir} nor {self.zip_path} exists")

    def where(self, fname: str) -> str:
        return str(self.dir / fname) if self.kind == "dir" else f"{self.zip_path}:{self._members.get(fname, fname)}"

    def exists(self, fname: str) -> bool:
        return (self.dir / fname).is_file() if self.kind == "dir" else fname in self._members

    def read(self, fname: str, what: str) -> bytes:
        if not self.exists(fname):
            raise FileNotFoundError(f"3RScan {what} missing: {self.where(fname)}")
        if self.kind == "dir":
            return (self.dir / fname).read_bytes()
        return self._zip.read(self._members[fname])

    def names(self) -> list[str]:
        if self.kind == "dir":
            return sorted(p.name for p in self.dir.iterdir())
        return sorted(self._members)


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------
@dataclass
class ScanObject:
    """One annotated instance of a scan, its box already in the pair's world (reference) frame."""

    instance_id: int
    label: str
    box: AABB
    global_id: int | None = None
    attributes: dict = field(default_factory=dict)


@dataclass
class RescanChange:
    """The change annotation of one rescan (``3RScan.json``'s entry).

    Attributes:
        scan_id: the rescan id.
        reference: its reference scan id.
        T_rescan_to_ref: ``[4, 4]`` metres.
        rigid: ``instance_reference -> (instance_rescan, T_ref_to_rescan [4, 4] metres, symmetry)``.
        removed: reference instance ids removed in the rescan.
        nonrigid: instance ids with non-rigid (in-place) changes.
    """

    scan_id: str
    reference: str
    T_rescan_to_ref: np.ndarray
    rigid: dict[int, tuple[int, np.ndarray, int]]
    removed: list[int]
    nonrigid: list[int]


# ---------------------------------------------------------------------------------------------
# One scan
# ---------------------------------------------------------------------------------------------
class ThreeRScanScan:
    """One scan (reference or rescan): frames in the pair's world frame, objects, relationships.

    Args:
        dataset: the :class:`ThreeRScan` it belongs to.
        scan_id: scan id (folder name).
        T_align: ``[4, 4]`` scan -> world (identity for a reference).
        stage: ``"reference"`` or ``"rescan"`` (written into frame meta).
    """

    def __init__(self, dataset: ThreeRScan, scan_id: str, T_align: np.ndarray, stage: str):
        self.dataset = dataset
        self.config = dataset.config
        self.scan_id = scan_id
        self.dir = dataset.root / scan_id
        if not self.dir.is_dir():
            raise FileNotFoundError(f"3RScan scan folder not found: {self.dir}")
        self.T_align = np.asarray(T_align, dtype=np.float64)
        self.stage = stage

    def __repr__(self) -> str:
        return f"ThreeRScanScan({self.scan_id!r}, stage={self.stage!r})"

    @cached_property
    def _store(self) -> _SequenceStore:
        return _SequenceStore(self.dir)

    @cached_property
    def info(self) -> dict:
        """Parsed ``_info.txt``."""
        name = self._store.where("_info.txt")
        raw = self._store.read("_info.txt", "camera info")
        return parse_info(raw.decode("utf-8", errors="replace"), name)

    def _size(self, kind: str) -> tuple[int, int] | None:
        w, h = self.info.get(f"m_{kind}Width"), self.info.get(f"m_{kind}Height")
        if w is None or h is None:
            return None
        if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
            raise DataError(f"{self._store.where('_info.txt')}: bad m_{kind}Width/Height {w!r} x {h!r}")
        return int(w), int(h)

    @property
    def depth_scale(self) -> float:
        """Stored depth units per metre: the config's, else ``m_depthShift``, else 1000."""
        if self.config.depth_scale is not None:
            return float(self.config.depth_scale)
        v = self.info.get("m_depthShift", 1000.0)
        if not isinstance(v, (int, float)) or v <= 0:
            raise DataError(f"{self._store.where('_info.txt')}: bad m_depthShift {v!r}")
        return float(v)

    @property
    def color_size(self) -> tuple[int, int] | None:
        """``(W, H)`` of the colour images from ``_info.txt`` (None if absent)."""
        return self._size("color")

    @property
    def depth_size(self) -> tuple[int, int] | None:
        """``(W, H)`` of the depth images from ``_info.txt`` (None if absent)."""
        return self._size("depth")

    def intrinsics(self, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """``[3, 3]`` K (dsg-env pixel-centre convention) for the chosen ``resolution``.

        Args:
            image_size: ``(W, H)`` of the images actually delivered (to scale from the colour
                calibration when no depth calibration exists); defaults to the sizes in ``_info.txt``.
        """
        name = self._store.where("_info.txt")
        off = self.config.pixel_center_offset
        if "m_calibrationColorIntrinsic" not in self.info:
            raise DataError(f"{name}: m_calibrationColorIntrinsic is missing")
        Kc = _k_from_info(self.info["m_calibrationColorIntrinsic"], name, "m_calibrationColorIntrinsic")
        Kc[0, 2] += off
        Kc[1, 2] += off
        if self.config.resolution == "color":
            return Kc
        if "m_calibrationDepthIntrinsic" in self.info:
            Kd = _k_from_info(self.info["m_calibrationDepthIntrinsic"], name, "m_calibrationDepthIntrinsic")
            Kd[0, 2] += off
            Kd[1, 2] += off
            return Kd
        csize, dsize = self.color_size, image_size or self.depth_size
        if csize is None or dsize is None:
            raise DataError(f"{name}: needs m_colorWidth/Height and the depth size to scale the colour "
                            f"intrinsics to the depth resolution (or set resolution='color')")
        S = np.diag([dsize[0] / csize[0], dsize[1] / csize[1], 1.0])
        return S @ Kc

    @cached_property
    def frame_ids(self) -> list[int]:
        """Frame numbers of the sequence: ``0 .. m_frames.size-1`` when given, else those found."""
        n = self.info.get("m_frames.size")
        if n is not None:
            if not isinstance(n, int) or n < 0:
                raise DataError(f"{self._store.where('_info.txt')}: bad m_frames.size {n!r}")
            return list(range(n))
        ids = []
        for nm in self._store.names():
            if nm.startswith("frame-") and nm.endswith(".color.jpg"):
                try:
                    ids.append(int(nm[6:-10]))
                except ValueError:
                    continue
        return sorted(ids)

    def __len__(self) -> int:
        return len(self.frame_ids)

    def pose(self, frame_id: int) -> np.ndarray:
        """``[4, 4]`` camera-to-world of a frame in the pair's world frame.

        Raises:
            FileNotFoundError: the pose file is missing.
            DataError: unparsable, NaN, or not a rigid transform (naming the file).
        """
        fname = f"frame-{frame_id:06d}.pose.txt"
        where = self._store.where(fname)
        txt = self._store.read(fname, "pose file").decode("utf-8", errors="replace")
        try:
            vals = np.array([float(v) for v in txt.split()], dtype=np.float64)
        except ValueError as e:
            raise DataError(f"{where}: pose is not 16 numbers ({e})") from e
        if vals.size != 16:
            raise DataError(f"{where}: pose must be 16 numbers (4x4), got {vals.size}")
        try:
            T = check_rigid(vals.reshape(4, 4), name=where)
        except ValueError as e:
            raise DataError(str(e)) from e
        return self.T_align @ T

    def frame(self, frame_id: int) -> Frame:
        """Read one frame as a validated :class:`~dsg_env.geometry.Frame`.

        Raises:
            FileNotFoundError: a file of the frame is missing (named).
            DataError: a corrupt image, a depth image whose size differs from ``_info.txt``, NaNs,
                or a pose that is not rigid (the file and the problem named).
        """
        cname, dname = f"frame-{frame_id:06d}.color.jpg", f"frame-{frame_id:06d}.depth.pgm"
        cwhere, dwhere = self._store.where(cname), self._store.where(dname)
        rgb = as_rgb(decode_image(self._store.read(cname, "colour image"), cwhere), cwhere)
        raw = decode_image(self._store.read(dname, "depth image"), dwhere)
        if raw.dtype != np.uint16:
            raise DataError(f"{dwhere}: depth must be a 16-bit image, got {raw.dtype}")
        depth = depth_from_array(raw, self.depth_scale, dwhere)
        dsize = self.depth_size
        if dsize is not None and (depth.shape[1], depth.shape[0]) != dsize:
            raise DataError(f"{dwhere}: depth image is {depth.shape[1]}x{depth.shape[0]}, but _info.txt says "
                            f"m_depthWidth x m_depthHeight = {dsize[0]}x{dsize[1]}")
        csize = self.color_size
        if csize is not None and (rgb.shape[1], rgb.shape[0]) != csize:
            raise DataError(f"{cwhere}: colour image is {rgb.shape[1]}x{rgb.shape[0]}, but _info.txt says "
                            f"m_colorWidth x m_colorHeight = {csize[0]}x{csize[1]}")
        Hd, Wd = depth.shape
        Hc, Wc = rgb.shape[:2]
        if self.config.resolution == "depth":
            if (Hc, Wc) != (Hd, Wd):
                rgb = cv2.resize(rgb, (Wd, Hd), interpolation=cv2.INTER_AREA)
            K = self.intrinsics((Wd, Hd))
        else:
            if (Hc, Wc) != (Hd, Wd):
                depth = cv2.resize(depth, (Wc, Hc), interpolation=cv2.INTER_NEAREST)
            K = self.intrinsics((Wc, Hc))
        T_wc = self.pose(frame_id)
        f = Frame(rgb=rgb, depth=depth, K=K, T_wc=T_wc, index=int(frame_id),
                  meta={"dataset": "3rscan", "scan": self.scan_id, "stage": self.stage, "file": cwhere})
        try:
            return f.validate(name=cwhere)
        except ValueError as e:
            raise DataError(str(e)) from e

    def frames(self, stride: int | None = None) -> Iterator[Frame]:
        """Iterate frames (every ``stride``-th, default the config's), in frame order.

        With ``invalid_pose="skip"`` frames whose pose is not rigid/finite are skipped; every other
        problem raises.
        """
        step = int(stride or self.config.stride)
        for fid in self.frame_ids[::step]:
            if self.config.invalid_pose == "skip":
                try:
                    self.pose(fid)
                except DataError:
                    continue
            yield self.frame(fid)

    # -- annotations --------------------------------------------------------------------------
    @cached_property
    def _semseg(self) -> tuple[dict, Path]:
        for nm in ("semseg.v2.json", "semseg.json"):
            p = self.dir / nm
            if p.is_file():
                return read_json(p, "3RScan semseg file"), p
        raise FileNotFoundError(f"3RScan annotation not found: {self.dir / 'semseg.v2.json'}")

    def objects(self) -> dict[int, ScanObject]:
        """Annotated instances by instance id, boxes in the pair's world frame.

        Raises:
            DataError: a malformed ``segGroups`` entry (file and entry named).
        """
        data, path = self._semseg
        groups = data.get("segGroups") if isinstance(data, dict) else None
        if not isinstance(groups, list):
            raise DataError(f"{path}: 'segGroups' list is missing")
        extra = self.dataset._objects_by_scan().get(self.scan_id, {})
        out: dict[int, ScanObject] = {}
        for i, g in enumerate(groups):
            try:
                iid = int(g.get("objectId", g.get("id")))
                label = str(g["label"])
                obb = g["obb"]
                c = np.asarray(obb["centroid"], dtype=np.float64).reshape(3)
                lengths = np.asarray(obb["axesLengths"], dtype=np.float64).reshape(3)
                axes = np.asarray(obb["normalizedAxes"], dtype=np.float64).reshape(3, 3)
            except (KeyError, TypeError, ValueError) as e:
                raise DataError(f"{path}: segGroups[{i}] is malformed ({type(e).__name__}: {e})") from e
            if not (np.all(np.isfinite(c)) and np.all(np.isfinite(lengths)) and np.all(np.isfinite(axes))):
                raise DataError(f"{path}: segGroups[{i}] (objectId {iid}) has NaN or inf in its obb")
            signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
            corners = c + (signs * lengths / 2) @ axes
            corners_w = corners @ self.T_align[:3, :3].T + self.T_align[:3, 3]
            meta = extra.get(iid, {})
            gid = meta.get("global_id")
            out[iid] = ScanObject(instance_id=iid, label=label, box=aabb_from_points(corners_w),
                                  global_id=None if gid is None else int(gid),
                                  attributes=dict(meta.get("attributes") or {}))
        return out

    def relationships(self) -> list[tuple[int, int, str]]:
        """The raw 3DSSG relationships of this scan: ``(subject instance, object instance, name)``."""
        return list(self.dataset._relationships_by_scan().get(self.scan_id, []))


# ---------------------------------------------------------------------------------------------
# A reference/rescan pair and its ground truth
# ---------------------------------------------------------------------------------------------
class ThreeRScanPair:
    """A reference scan and one rescan, both in the reference's world frame, with the change GT."""

    def __init__(self, dataset: ThreeRScan, change: RescanChange):
        self.dataset = dataset
        self.change = change
        self.reference = ThreeRScanScan(dataset, change.reference, np.eye(4), "reference")
        self.rescan = ThreeRScanScan(dataset, change.scan_id, change.T_rescan_to_ref, "rescan")

    def __repr__(self) -> str:
        return f"ThreeRScanPair(reference={self.reference.scan_id!r}, rescan={self.rescan.scan_id!r})"

    def _keep(self, label: str) -> bool:
        return label not in self.dataset.config.exclude_labels

    def _add_edges(self, g: SceneGraph, scan: ThreeRScanScan, id_of: dict[int, str]) -> int:
        """Add the mapped GT relations of ``scan``; returns how many raw relations had no mapping."""
        rmap = self.dataset.config.relation_map
        skipped = 0
        for s, o, name in scan.relationships():
            p = rmap.get(" ".join(name.lower().split()))
            if p is None or s not in id_of or o not in id_of or id_of[s] == id_of[o]:
                skipped += 1
                continue
            g.add_edge(id_of[s], p, id_of[o], confidence=1.0, source="gt", attrs={"3dssg": name})
        return skipped

    @staticmethod
    def node_id(label: str, instance_id: int, rescan_only: bool = False) -> str:
        return f"{label}|{instance_id}" + ("|rescan" if rescan_only else "")

    def reference_graph(self) -> SceneGraph:
        """Stage ``"reference"``: every reference object ``stable``, with the reference relations."""
        g = SceneGraph(name=f"3rscan:{self.reference.scan_id}",
                       meta={"dataset": "3rscan", "reference": self.reference.scan_id,
                             "rescan": self.rescan.scan_id})
        g.begin_stage("reference")
        id_of = {}
        for iid, ob in sorted(self.reference.objects().items()):
            if not self._keep(ob.label):
                continue
            nid = self.node_id(ob.label, iid)
            g.add_node(nid, ob.label, state=NodeState.STABLE, box=ob.box,
                       attrs={"instance_id": iid, "global_id": ob.global_id, "attributes": ob.attributes})
            id_of[iid] = nid
        g.meta["unmapped_relations"] = {"reference": self._add_edges(g, self.reference, id_of)}
        return g

    def rescan_graph(self) -> SceneGraph:
        """The reference graph carried into stage ``"rescan"`` with the change states applied.

        The returned graph's :attr:`~SceneGraph.history` holds both stages; its edges are the
        rescan's relations only (the reference relations describe the old layout).
        """
        ch = self.change
        g = self.reference_graph()
        ref_objs = {i: o for i, o in self.reference.objects().items() if self._keep(o.label)}
        res_objs = {i: o for i, o in self.rescan.objects().items() if self._keep(o.label)}
        for t in g.edges():
            g.remove_edge(*t)
        g.begin_stage("rescan")
        rigid_targets = {v[0]: r for r, v in ch.rigid.items()}
        id_of: dict[int, str] = {}  # rescan instance id -> node id
        for iid, ob in sorted(ref_objs.items()):
            nid = self.node_id(ob.label, iid)
            if iid in ch.removed:
                g.update_node(nid, state=NodeState.MISSING, attrs={"change": "removed"})
            elif iid in ch.rigid:
                s_iid, T_ref_to_rescan, sym = ch.rigid[iid]
                if s_iid in res_objs:
                    box = res_objs[s_iid].box
                else:  # move the reference box by the rigid transform (in the reference frame)
                    corners = ob.box.corners() @ T_ref_to_rescan[:3, :3].T + T_ref_to_rescan[:3, 3]
                    box = aabb_from_points(corners)
                label = res_objs[s_iid].label if s_iid in res_objs else ob.label
                twin = self.node_id(label, s_iid, rescan_only=True)
                g.update_node(nid, state=NodeState.MISSING, attrs={"change": "rigid", "twin": twin})
                g.add_node(twin, label, state=NodeState.APPEARED, box=box,
                           attrs={"instance_id": s_iid, "change": "rigid", "twin": nid, "symmetry": sym,
                                  "global_id": ob.global_id})
                id_of[s_iid] = twin
            else:
                attrs = {"nonrigid": True} if iid in ch.nonrigid else {}
                if iid in res_objs and iid not in rigid_targets:
                    g.update_node(nid, box=res_objs[iid].box, attrs=attrs)
                    id_of[iid] = nid
                else:
                    g.update_node(nid, attrs={**attrs, "unobserved_in_rescan": True})
        for iid, ob in sorted(res_objs.items()):
            if iid in id_of or iid in rigid_targets or iid in ref_objs:
                continue
            nid = self.node_id(ob.label, iid, rescan_only=True)
            g.add_node(nid, ob.label, state=NodeState.APPEARED, box=ob.box,
                       attrs={"instance_id": iid, "change": "new", "global_id": ob.global_id,
                              "attributes": ob.attributes})
            id_of[iid] = nid
        g.meta["unmapped_relations"]["rescan"] = self._add_edges(g, self.rescan, id_of)
        return g


# ---------------------------------------------------------------------------------------------
# The dataset
# ---------------------------------------------------------------------------------------------
class ThreeRScan:
    """A 3RScan root folder.

    Args:
        root: folder holding ``3RScan.json`` and the scan folders.
        config: :class:`ThreeRScanConfig`.

    Example:
        >>> ds = ThreeRScan("/data/3RScan")  # doctest: +SKIP
        >>> pair = ds.pair(ds.rescans(ds.references()[0])[0])  # doctest: +SKIP
        >>> for f in pair.rescan.frames(stride=10): ...  # doctest: +SKIP
        >>> gt = pair.rescan_graph()  # doctest: +SKIP
    """

    def __init__(self, root: str | Path, config: ThreeRScanConfig | None = None):
        self.root = Path(root)
        self.config = config or ThreeRScanConfig()
        meta_path = self.root / "3RScan.json"
        data = read_json(meta_path, "3RScan metadata file")
        if not isinstance(data, list):
            raise DataError(f"{meta_path}: expected a list of scenes, got {type(data).__name__}")
        self._scenes: dict[str, dict] = {}
        self._changes: dict[str, RescanChange] = {}
        for i, scene in enumerate(data):
            if not isinstance(scene, dict) or not isinstance(scene.get("reference"), str):
                raise DataError(f"{meta_path}: scene #{i} has no 'reference' id")
            ref = scene["reference"]
            self._scenes[ref] = scene
            for j, sc in enumerate(scene.get("scans") or []):
                where = f"{meta_path}: scene {ref} scans[{j}]"
                if not isinstance(sc, dict) or not isinstance(sc.get("reference"), str):
                    raise DataError(f"{where} has no 'reference' id")
                sid = sc["reference"]
                self._changes[sid] = self._parse_change(sc, ref, f"{meta_path}: rescan {sid}")

    def _parse_change(self, sc: dict, ref: str, where: str) -> RescanChange:
        unit = self.config.translation_unit
        T = (transform_from_json(sc["transform"], unit, f"{where} transform") if sc.get("transform")
             else np.eye(4))
        rigid = {}
        for k, r in enumerate(sc.get("rigid") or []):
            try:
                ri, si = int(r["instance_reference"]), int(r["instance_rescan"])
            except (KeyError, TypeError, ValueError) as e:
                raise DataError(f"{where} rigid[{k}] is malformed ({e})") from e
            Tr = (transform_from_json(r["transform"], unit, f"{where} rigid[{k}] transform")
                  if r.get("transform") else np.eye(4))
            rigid[ri] = (si, Tr, int(r.get("symmetry", 0) or 0))
        try:
            removed = [int(v) for v in sc.get("removed") or []]
            nonrigid = [int(v) for v in sc.get("nonrigid") or []]
        except (TypeError, ValueError) as e:
            raise DataError(f"{where}: 'removed'/'nonrigid' must be lists of instance ids ({e})") from e
        return RescanChange(scan_id=sc["reference"], reference=ref, T_rescan_to_ref=T, rigid=rigid,
                            removed=removed, nonrigid=nonrigid)

    def references(self) -> list[str]:
        """Reference scan ids, in file order."""
        return list(self._scenes)

    def rescans(self, reference: str) -> list[str]:
        """Rescan ids of a reference, in file order."""
        if reference not in self._scenes:
            raise KeyError(f"{reference!r} is not a reference scan in {self.root / '3RScan.json'}")
        return [s["reference"] for s in self._scenes[reference].get("scans") or []]

    def pairs(self) -> list[tuple[str, str]]:
        """All ``(reference, rescan)`` id pairs."""
        return [(r, s) for r in self._scenes for s in self.rescans(r)]

    def change(self, rescan: str) -> RescanChange:
        if rescan not in self._changes:
            raise KeyError(f"{rescan!r} is not a rescan in {self.root / '3RScan.json'}")
        return self._changes[rescan]

    def pair(self, rescan: str) -> ThreeRScanPair:
        """The reference/rescan pair of a rescan id."""
        return ThreeRScanPair(self, self.change(rescan))

    def scan(self, scan_id: str) -> ThreeRScanScan:
        """One scan in its reference's frame (a reference: identity)."""
        if scan_id in self._scenes:
            return ThreeRScanScan(self, scan_id, np.eye(4), "reference")
        ch = self.change(scan_id)
        return ThreeRScanScan(self, scan_id, ch.T_rescan_to_ref, "rescan")

    # -- 3DSSG files --------------------------------------------------------------------------
    def _find(self, explicit: str | None, name: str) -> Path | None:
        if explicit:
            p = Path(explicit)
            if not p.is_file():
                raise FileNotFoundError(f"3DSSG file not found: {p}")
            return p
        for p in (self.root / name, self.root / "3DSSG" / name):
            if p.is_file():
                return p
        return None

    @cached_property
    def _objects_cache(self) -> dict[str, dict[int, dict]]:
        p = self._find(self.config.objects_json, "objects.json")
        if p is None:
            return {}
        data = read_json(p, "3DSSG objects file")
        out: dict[str, dict[int, dict]] = {}
        try:
            for sc in data["scans"]:
                out[sc["scan"]] = {int(o["id"]): o for o in sc.get("objects", [])}
        except (KeyError, TypeError, ValueError) as e:
            raise DataError(f"{p}: malformed objects file ({type(e).__name__}: {e})") from e
        return out

    def _objects_by_scan(self) -> dict[str, dict[int, dict]]:
        return self._objects_cache

    @cached_property
    def _relationships_cache(self) -> dict[str, list[tuple[int, int, str]]]:
        p = self._find(self.config.relationships_json, "relationships.json")
        if p is None:
            return {}
        data = read_json(p, "3DSSG relationships file")
        out: dict[str, list[tuple[int, int, str]]] = {}
        try:
            for sc in data["scans"]:
                out.setdefault(sc["scan"], []).extend(
                    (int(r[0]), int(r[1]), str(r[3])) for r in sc.get("relationships", []))
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise DataError(f"{p}: malformed relationships file ({type(e).__name__}: {e})") from e
        return out

    def _relationships_by_scan(self) -> dict[str, list[tuple[int, int, str]]]:
        return self._relationships_cache

