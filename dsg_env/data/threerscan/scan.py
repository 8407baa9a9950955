"""One 3RScan scan (reference or rescan): its posed RGB-D frames in the pair's world frame, its
annotated objects and its 3DSSG relationships."""

from __future__ import annotations

from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from dsg_env.data.io import DataError, as_rgb, decode_image, depth_from_array, read_json
from dsg_env.data.threerscan.formats import ScanObject, SequenceStore, intrinsics_from_info, parse_info
from dsg_env.geometry import Frame, aabb_from_points, check_rigid

if TYPE_CHECKING:
    from dsg_env.data.threerscan.dataset import ThreeRScan

__all__ = ["ThreeRScanScan"]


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
    def _store(self) -> SequenceStore:
        return SequenceStore(self.dir)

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
        Kc = intrinsics_from_info(self.info["m_calibrationColorIntrinsic"], name, "m_calibrationColorIntrinsic")
        Kc[0, 2] += off
        Kc[1, 2] += off
        if self.config.resolution == "color":
            return Kc
        if "m_calibrationDepthIntrinsic" in self.info:
            Kd = intrinsics_from_info(self.info["m_calibrationDepthIntrinsic"], name, "m_calibrationDepthIntrinsic")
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
