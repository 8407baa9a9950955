"""Generic posed RGB-D folder reader, for users' own sequences (RealSense + VINS, TUM RGB-D, ...).

Layout (names configurable through :class:`RGBDFolderConfig`)::

    ROOT/
      rgb/          colour images, .png / .jpg / .jpeg (8-bit, gray or RGB), sorted by file name
      depth/        depth images: 16-bit .png / .pgm / .tif (value / depth_scale = metres) or
                    .npy (value / depth_scale; use depth_scale=1 for float metres), sorted by file name
      poses.txt     camera-to-world poses, one of (``pose_format="auto"`` tells them apart):
                      "tum":    ``timestamp tx ty tz qx qy qz qw`` per line (TUM RGB-D / VINS output)
                      "matrix": 16 numbers per line, a row-major 4x4 per frame (or 12 numbers: the top 3x4)
                    or a folder ``poses/`` with one text file per frame holding a 4x4 (16 numbers)
      intrinsics.json   {"fx", "fy", "cx", "cy"} (optional "width", "height", "depth_scale")
                        or {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}
                    or intrinsics.txt: "fx fy cx cy" or the 9 numbers of K

Lines starting with ``#`` and empty lines in text files are ignored. Poses are OpenCV-camera to
world (x right, y down, z forward), metres. The principal point is read in OpenCV's convention
(pixel centres at integers) and ``pixel_center_offset`` (0.5) is added to match dsg-env's.

Pairing of images and poses:

- colour and depth: by file stem when the stems match, else by order when the counts match, else
  (file stems are timestamps, as in TUM RGB-D) by nearest timestamp within ``max_time_diff``;
- poses: by order when there are as many poses as frames (per-file poses: by stem first), else, for
  TUM poses and timestamp stems, by nearest timestamp within ``max_time_diff``.

Anything else raises :class:`~dsg_env.data.io.DataError` naming the file and the problem. TUM RGB-D's
own depth scale is 5000 (set ``depth_scale=5000``); RealSense z16 at the default 1 mm unit is 1000.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from dsg_env.data.io import DataError, as_rgb, read_depth, read_image, read_json
from dsg_env.geometry import Frame, check_rigid

__all__ = ["RGBDFolder", "RGBDFolderConfig", "read_intrinsics", "read_poses"]

_RGB_EXT = (".png", ".jpg", ".jpeg")
_DEPTH_EXT = (".png", ".pgm", ".tif", ".tiff", ".npy")


@dataclass(frozen=True)
class RGBDFolderConfig:
    """Names and units of a posed RGB-D folder.

    Attributes:
        rgb_dir, depth_dir: sub-folders of colour and depth images.
        poses: pose file (``poses.txt``) or folder (``poses``) relative to the root.
        pose_format: ``"auto"``, ``"tum"``, ``"matrix"`` or ``"dir"`` (one file per frame).
        intrinsics: intrinsics file relative to the root (``.json`` or ``.txt``).
        depth_scale: stored depth units per metre; None takes ``depth_scale`` from intrinsics.json,
            else 1000 (millimetres).
        stride: keep every ``stride``-th frame.
        max_time_diff: seconds allowed between associated timestamps.
        pixel_center_offset: added to cx, cy (OpenCV -> dsg-env pixel-centre convention).
    """

    rgb_dir: str = "rgb"
    depth_dir: str = "depth"
    poses: str = "poses.txt"
    pose_format: str = "auto"
    intrinsics: str = "intrinsics.json"
    depth_scale: float | None = None
    stride: int = 1
    max_time_diff: float = 0.02
    pixel_center_offset: float = 0.5

    def __post_init__(self):
        if self.pose_format not in ("auto", "tum", "matrix", "dir"):
            raise ValueError(f"pose_format must be auto/tum/matrix/dir, got {self.pose_format!r}")
        if int(self.stride) < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        if self.depth_scale is not None and self.depth_scale <= 0:
            raise ValueError(f"depth_scale must be positive, got {self.depth_scale}")
        if self.max_time_diff < 0:
            raise ValueError(f"max_time_diff must be >= 0, got {self.max_time_diff}")


def _numeric_lines(path: Path) -> list[tuple[int, list[float]]]:
    """``(line number, numbers)`` of the non-comment lines; DataError naming the bad line."""
    if not path.is_file():
        raise FileNotFoundError(f"file not found: {path}")
    out = []
    for ln, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            out.append((ln, [float(v) for v in line.replace(",", " ").split()]))
        except ValueError as e:
            raise DataError(f"{path}: line {ln} is not numeric ({e})") from e
    return out


def _rigid(T: np.ndarray, name: str) -> np.ndarray:
    try:
        return check_rigid(T, name=name)
    except ValueError as e:
        raise DataError(str(e)) from e


def read_intrinsics(path: str | Path, pixel_center_offset: float = 0.5) -> tuple[np.ndarray, dict]:
    """``(K [3, 3], extras)`` from intrinsics.json or a text file (see the module docstring).

    ``extras`` holds the optional ``width``, ``height`` and ``depth_scale`` of a JSON file.

    Raises:
        FileNotFoundError / DataError: naming the file and the problem.
    """
    path = Path(path)
    extras: dict = {}
    if path.suffix.lower() == ".json":
        d = read_json(path, "intrinsics file")
        if not isinstance(d, dict):
            raise DataError(f"{path}: intrinsics must be a JSON object")
        try:
            if "K" in d:
                K = np.asarray(d["K"], dtype=np.float64).reshape(3, 3)
            else:
                K = np.array([[d["fx"], 0.0, d["cx"]], [0.0, d["fy"], d["cy"]], [0.0, 0.0, 1.0]], np.float64)
        except KeyError as e:
            raise DataError(f"{path}: intrinsics need fx, fy, cx, cy (or K); missing {e}") from e
        except (TypeError, ValueError) as e:
            raise DataError(f"{path}: intrinsics are not numbers ({e})") from e
        for k in ("width", "height", "depth_scale"):
            if k in d:
                extras[k] = d[k]
    else:
        vals = [v for _, nums in _numeric_lines(path) for v in nums]
        if len(vals) == 4:
            fx, fy, cx, cy = vals
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        elif len(vals) == 9:
            K = np.asarray(vals, np.float64).reshape(3, 3)
        else:
            raise DataError(f"{path}: expected 4 numbers (fx fy cx cy) or 9 (K), got {len(vals)}")
    if not np.all(np.isfinite(K)):
        raise DataError(f"{path}: intrinsics contain NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"{path}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0 or K[2, 0] != 0:
        raise DataError(f"{path}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    K = K.copy()
    K[0, 2] += pixel_center_offset
    K[1, 2] += pixel_center_offset
    return K, extras


def read_poses(path: str | Path, fmt: str = "auto") -> tuple[list[np.ndarray], np.ndarray | None, list[str]]:
    """Read camera-to-world poses.

    Args:
        path: a pose file, or a folder of per-frame pose files (``fmt="dir"``/auto).
        fmt: ``"auto"``, ``"tum"``, ``"matrix"`` or ``"dir"``.

    Returns:
        ``(poses [4, 4] list, timestamps [N] or None, names)``: ``names`` names each pose's source
        (``file:line`` or the per-frame file) for error messages and stem matching.

    Raises:
        DataError: a line with the wrong number of values, NaNs, or a pose that is not rigid.
    """
    path = Path(path)
    if fmt == "dir" or (fmt == "auto" and path.is_dir()):
        if not path.is_dir():
            raise FileNotFoundError(f"pose folder not found: {path}")
        files = sorted(p for p in path.iterdir() if p.suffix.lower() == ".txt")
        if not files:
            raise DataError(f"{path}: no .txt pose files")
        poses = []
        for f in files:
            vals = [v for _, nums in _numeric_lines(f) for v in nums]
            if len(vals) != 16:
                raise DataError(f"{f}: a pose file must hold 16 numbers (4x4), got {len(vals)}")
            poses.append(_rigid(np.asarray(vals).reshape(4, 4), str(f)))
        return poses, None, [str(f) for f in files]
    rows = _numeric_lines(path)
    if not rows:
        raise DataError(f"{path}: no poses")
    if fmt == "auto":
        n = {len(nums) for _, nums in rows}
        fmt = "tum" if n == {8} else "matrix" if n <= {12, 16} else ""
        if not fmt:
            raise DataError(f"{path}: cannot tell the pose format (values per line: {sorted(n)}); "
                            f"expected 8 (TUM) or 12/16 (matrix)")
    poses, times, names = [], [], []
    for ln, nums in rows:
        where = f"{path}:{ln}"
        if fmt == "tum":
            if len(nums) != 8:
                raise DataError(f"{where}: a TUM pose line has 8 values (t tx ty tz qx qy qz qw), got {len(nums)}")
            a = np.asarray(nums)
            if not np.all(np.isfinite(a)):
                raise DataError(f"{where}: pose contains NaN or inf")
            q = a[4:8]
            if abs(np.linalg.norm(q) - 1.0) > 1e-3:
                raise DataError(f"{where}: quaternion is not unit length (|q| = {np.linalg.norm(q):.6f})")
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(q).as_matrix()  # scalar-last (x, y, z, w)
            T[:3, 3] = a[1:4]
            times.append(a[0])
        else:
            if len(nums) not in (12, 16):
                raise DataError(f"{where}: a matrix pose line has 16 (or 12) values, got {len(nums)}")
            T = np.eye(4)
            T[: len(nums) // 4] = np.asarray(nums).reshape(-1, 4)
        poses.append(_rigid(T, where))
        names.append(where)
    return poses, (np.asarray(times) if fmt == "tum" else None), names


def _stem_time(p: Path) -> float | None:
    try:
        return float(p.stem)
    except ValueError:
        return None


def _associate(a: np.ndarray, b: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """Index pairs ``(i, j)`` with ``b[j]`` the nearest to ``a[i]`` within ``max_dt`` (each j used once)."""
    order = np.argsort(b)
    bs = b[order]
    pairs, used = [], set()
    for i, t in enumerate(a):
        k = int(np.searchsorted(bs, t))
        best = None
        for c in (k - 1, k):
            if 0 <= c < len(bs) and abs(bs[c] - t) <= max_dt and order[c] not in used:
                if best is None or abs(bs[c] - t) < abs(bs[best] - t):
                    best = c
        if best is not None:
            pairs.append((i, int(order[best])))
            used.add(int(order[best]))
    return pairs


class RGBDFolder:
    """A posed RGB-D sequence in a folder (layout in the module docstring).

    Args:
        root: the sequence folder.
        config: :class:`RGBDFolderConfig`.

    Raises:
        FileNotFoundError / DataError: on opening, for missing folders, unreadable poses or
        intrinsics, or images and poses that cannot be paired (the file and problem named).

    Example:
        >>> seq = RGBDFolder("my_desk", RGBDFolderConfig(depth_scale=1000, stride=2))  # doctest: +SKIP
        >>> for frame in seq: ...  # doctest: +SKIP
    """

    def __init__(self, root: str | Path, config: RGBDFolderConfig | None = None):
        self.root = Path(root)
        self.config = cfg = config or RGBDFolderConfig()
        if not self.root.is_dir():
            raise FileNotFoundError(f"RGB-D folder not found: {self.root}")
        rgb = self._list(self.root / cfg.rgb_dir, _RGB_EXT, "colour")
        depth = self._list(self.root / cfg.depth_dir, _DEPTH_EXT, "depth")
        K, extras = read_intrinsics(self.root / cfg.intrinsics, cfg.pixel_center_offset)
        self.K = K
        self.image_size = (extras.get("width"), extras.get("height"))
        self.depth_scale = float(cfg.depth_scale or extras.get("depth_scale") or 1000.0)
        if self.depth_scale <= 0:
            raise DataError(f"{self.root / cfg.intrinsics}: depth_scale must be positive, got {self.depth_scale}")
        pairs = self._pair_images(rgb, depth)
        poses, ptimes, pnames = read_poses(self.root / cfg.poses, cfg.pose_format)
        self._items = self._pair_poses(pairs, poses, ptimes, pnames)

    # -- pairing ------------------------------------------------------------------------------
    @staticmethod
    def _list(d: Path, exts: tuple[str, ...], what: str) -> list[Path]:
        if not d.is_dir():
            raise FileNotFoundError(f"{what} image folder not found: {d}")
        files = sorted(p for p in d.iterdir() if p.suffix.lower() in exts and not p.name.startswith("."))
        if not files:
            raise DataError(f"{d}: no {what} images ({', '.join(exts)})")
        return files

    def _pair_images(self, rgb: list[Path], depth: list[Path]) -> list[tuple[Path, Path]]:
        dstem = {p.stem: p for p in depth}
        rstems = {p.stem for p in rgb}
        if rstems == set(dstem):
            return [(p, dstem[p.stem]) for p in rgb]
        if rstems & set(dstem):  # same naming scheme, some files missing on one side
            missing = sorted(rstems ^ set(dstem))
            raise DataError(f"{self.root}: {len(rgb)} colour but {len(depth)} depth images; frames without a "
                            f"partner (missing files): {missing[:10]}{' ...' if len(missing) > 10 else ''}")
        if len(rgb) == len(depth):
            return list(zip(rgb, depth))
        ta, tb = [_stem_time(p) for p in rgb], [_stem_time(p) for p in depth]
        if None in ta or None in tb:
            missing = sorted({p.stem for p in rgb} ^ {p.stem for p in depth})[:5]
            raise DataError(f"{self.root}: {len(rgb)} colour but {len(depth)} depth images and the names are "
                            f"not timestamps to associate; unmatched: {missing}")
        pairs = _associate(np.asarray(ta), np.asarray(tb), self.config.max_time_diff)
        if not pairs:
            raise DataError(f"{self.root}: no colour/depth timestamps within {self.config.max_time_diff} s")
        return [(rgb[i], depth[j]) for i, j in pairs]

    def _pair_poses(self, pairs, poses, ptimes, pnames) -> list[tuple[Path, Path, np.ndarray, str]]:
        if ptimes is None and len(pnames) == len(poses) and Path(pnames[0]).is_file():
            by_stem = {Path(n).stem: (T, n) for T, n in zip(poses, pnames)}
            if all(r.stem in by_stem for r, _ in pairs):
                return [(r, d, *by_stem[r.stem]) for r, d in pairs]
        if len(poses) == len(pairs):
            return [(r, d, T, n) for (r, d), T, n in zip(pairs, poses, pnames)]
        ft = [_stem_time(r) for r, _ in pairs]
        if ptimes is None or None in ft:
            raise DataError(f"{self.root / self.config.poses}: {len(poses)} poses for {len(pairs)} frames; "
                            f"poses are paired by order unless TUM timestamps and timestamp file names allow "
                            f"association")
        idx = _associate(np.asarray(ft), ptimes, self.config.max_time_diff)
        if not idx:
            raise DataError(f"{self.root / self.config.poses}: no pose within {self.config.max_time_diff} s of any "
                            f"frame timestamp")
        return [(pairs[i][0], pairs[i][1], poses[j], pnames[j]) for i, j in idx]

    # -- access -------------------------------------------------------------------------------
    @property
    def indices(self) -> list[int]:
        """Positions (in the paired sequence) of the frames kept by the stride."""
        return list(range(0, len(self._items), int(self.config.stride)))

    def __len__(self) -> int:
        return len(self.indices)

    def frame(self, i: int) -> Frame:
        """The ``i``-th kept frame (after the stride), validated.

        Raises:
            IndexError: out of range.
            FileNotFoundError / DataError: a missing or corrupt image, a depth of the wrong size,
                NaN depth (the file named).
        """
        idx = self.indices
        if not -len(idx) <= i < len(idx):
            raise IndexError(f"frame {i} out of range for {len(idx)} frames in {self.root}")
        k = idx[i]
        rgb_path, depth_path, T, pose_name = self._items[k]
        rgb = as_rgb(read_image(rgb_path, "colour image"), str(rgb_path))
        depth = read_depth(depth_path, self.depth_scale)
        if depth.shape != rgb.shape[:2]:
            raise DataError(f"{depth_path}: depth image is {depth.shape[1]}x{depth.shape[0]} but its colour image "
                            f"{rgb_path.name} is {rgb.shape[1]}x{rgb.shape[0]}")
        W, H = self.image_size
        if W is not None and H is not None and (rgb.shape[1], rgb.shape[0]) != (int(W), int(H)):
            raise DataError(f"{rgb_path}: image is {rgb.shape[1]}x{rgb.shape[0]} but the intrinsics say {W}x{H}")
        f = Frame(rgb=rgb, depth=depth, K=self.K.copy(), T_wc=T.copy(), index=k,
                  meta={"dataset": "rgbd", "root": str(self.root), "rgb": str(rgb_path), "depth": str(depth_path),
                        "pose": pose_name, "timestamp": _stem_time(rgb_path)})
        try:
            return f.validate(name=str(rgb_path))
        except ValueError as e:
            raise DataError(str(e)) from e

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.frame(i)
