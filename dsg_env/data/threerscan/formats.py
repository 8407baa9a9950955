"""3RScan's settings and file formats: :class:`ThreeRScanConfig`, the transforms of ``3RScan.json``,
``_info.txt``, the ``sequence/`` folder or ``sequence.zip`` (:class:`SequenceStore`), and the
records of an annotated instance and of a rescan's changes (conventions: :mod:`dsg_env.data.threerscan`)."""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsg_env.data.io import DataError
from dsg_env.geometry import AABB, check_rigid
from dsg_env.graph import vocab

__all__ = [
    "RELATION_MAP",
    "RescanChange",
    "ScanObject",
    "SequenceStore",
    "ThreeRScanConfig",
    "intrinsics_from_info",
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


def intrinsics_from_info(vals, name: str, key: str) -> np.ndarray:
    a = np.asarray(vals, dtype=np.float64).reshape(-1)
    if a.shape != (16,):
        raise DataError(f"{name}: {key} must have 16 values, got {a.size}")
    if not np.all(np.isfinite(a)) or a[0] <= 0 or a[5] <= 0:
        raise DataError(f"{name}: {key} has invalid focal lengths or non-finite values: {a.tolist()}")
    return np.array([[a[0], 0.0, a[2]], [0.0, a[5], a[6]], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Sequence storage: a folder or a zip archive
# ---------------------------------------------------------------------------------------------
class SequenceStore:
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
