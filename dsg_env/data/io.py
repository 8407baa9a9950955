"""File helpers of the data layer: atomic writes (temp file + rename) and checked reads.

Every writer goes through :mod:`dsg_env.io`: the bytes go into a temporary file in the target's
folder, flushed and fsynced, then ``os.replace``-d onto the target, so a reader (or a resumed
generation) never sees a half written file; files get the usual umask-respecting mode. Encoders are
deterministic: the same array gives byte-identical files.

Every reader raises :class:`DataError` (a ``ValueError``) or ``FileNotFoundError`` whose message
names the file and the problem.

Image conventions: RGB ``[H, W, 3]`` uint8 (RGB order, not OpenCV's BGR); depth ``[H, W]`` float32
metres with 0 where invalid, stored as 16-bit PNG of ``round(depth * scale)`` (scale 1000 = mm).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dsg_env import io as _io
from dsg_env.io import write_bytes_atomic, write_text_atomic

__all__ = [
    "DataError",
    "as_rgb",
    "decode_image",
    "depth_from_array",
    "encode_png",
    "parse_json_bytes",
    "read_depth",
    "read_image",
    "read_json",
    "read_npy",
    "save_npy_atomic",
    "write_bytes_atomic",
    "write_depth_png_atomic",
    "write_json_atomic",
    "write_png_atomic",
    "write_text_atomic",
]


class DataError(ValueError):
    """Bad input data; the message names the file and the problem."""


PathLike = str | os.PathLike


# ---------------------------------------------------------------------------------------------
# Atomic writes (the project's one writer, :mod:`dsg_env.io`)
# ---------------------------------------------------------------------------------------------
def write_json_atomic(path: PathLike, obj: Any, indent: int | None = 1, sort_keys: bool = True,
                      fsync: bool = True) -> Path:
    """:func:`dsg_env.io.write_json_atomic`, raising :class:`DataError` for NaN / inf.

    NaN and inf are refused (``allow_nan=False``): they are not JSON and would not read back.
    Keys are sorted by default so the same content gives the same bytes.
    """
    try:
        return _io.write_json_atomic(path, obj, indent=indent, sort_keys=sort_keys, fsync=fsync)
    except ValueError as e:
        raise DataError(str(e)) from e


def save_npy_atomic(path: PathLike, array: np.ndarray, fsync: bool = True) -> Path:
    """``np.save`` through a temp file and a rename (no pickled objects)."""
    import io

    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    return write_bytes_atomic(path, buf.getvalue(), fsync=fsync)


def encode_png(image: np.ndarray, compression: int = 3) -> bytes:
    """PNG bytes of ``[H, W, 3]`` uint8 RGB, ``[H, W]`` uint8 or ``[H, W]`` uint16 (deterministic)."""
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG needs uint8 or uint16 pixels, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA)
    elif img.ndim != 2:
        raise ValueError(f"PNG needs [H, W], [H, W, 3] or [H, W, 4], got shape {img.shape}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def write_png_atomic(path: PathLike, image: np.ndarray, compression: int = 3, fsync: bool = True) -> Path:
    """Write an RGB / gray / 16-bit image as PNG atomically (see :func:`encode_png`)."""
    return write_bytes_atomic(path, encode_png(image, compression), fsync=fsync)


def write_depth_png_atomic(path: PathLike, depth: np.ndarray, scale: float = 1000.0, fsync: bool = True) -> Path:
    """Store ``[H, W]`` float metres as 16-bit PNG of ``round(depth * scale)`` (0 = invalid).

    Raises:
        DataError: NaN in the depth, negative depth, or depth beyond ``65535 / scale`` metres.
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise DataError(f"{path}: depth must be [H, W], got shape {d.shape}")
    if np.isnan(d).any():
        raise DataError(f"{path}: depth contains NaN (use 0 for invalid pixels)")
    d = np.where(np.isfinite(d), d, 0.0)
    if (d < 0).any():
        raise DataError(f"{path}: depth has negative values (min {d.min():.4f} m)")
    q = np.rint(d * scale)
    if q.max(initial=0) > 65535:
        raise DataError(f"{path}: depth {d.max():.3f} m does not fit 16 bits at scale {scale} "
                        f"(max {65535 / scale:.3f} m)")
    return write_png_atomic(path, q.astype(np.uint16), fsync=fsync)


# ---------------------------------------------------------------------------------------------
# Checked reads
# ---------------------------------------------------------------------------------------------
def _require_file(path: Path, what: str) -> Path:
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    return path


def read_json(path: PathLike, what: str = "JSON file") -> Any:
    """Parse a JSON file.

    Raises:
        FileNotFoundError: naming the file.
        DataError: corrupt JSON, with the parser's position.
    """
    path = _require_file(Path(path), what)
    return parse_json_bytes(path.read_bytes(), str(path))


def parse_json_bytes(data: bytes, name: str) -> Any:
    """Parse JSON bytes; errors name ``name`` (a file or archive member)."""
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise DataError(f"{name}: corrupt JSON (not UTF-8 text: {e.reason})") from e
    except json.JSONDecodeError as e:
        raise DataError(f"{name}: corrupt JSON ({e.msg} at line {e.lineno}, column {e.colno})") from e


def decode_image(data: bytes, name: str, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Decode image bytes with OpenCV; 3-channel results are converted to RGB.

    Raises:
        DataError: the bytes are not a readable image.
    """
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if arr is None:
        raise DataError(f"{name}: not a readable image (corrupt or unsupported format)")
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGRA2RGB)
    return arr


def read_image(path: PathLike, what: str = "image") -> np.ndarray:
    """Read an image file as stored (RGB order for colour; 16-bit kept)."""
    path = _require_file(Path(path), what)
    return decode_image(path.read_bytes(), str(path))


def as_rgb(img: np.ndarray, name: str) -> np.ndarray:
    """``[H, W, 3]`` uint8 from a gray or colour 8-bit image."""
    if img.dtype != np.uint8:
        raise DataError(f"{name}: colour image must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise DataError(f"{name}: colour image must be [H, W, 3], got shape {img.shape}")
    return np.ascontiguousarray(img)


def depth_from_array(raw: np.ndarray, scale: float, name: str) -> np.ndarray:
    """Metres ``raw / scale`` from a stored depth array; NaN is refused, inf and negatives become 0.

    Raises:
        DataError: wrong dimensionality, NaN values or a non-positive scale.
    """
    if scale <= 0:
        raise DataError(f"{name}: depth scale must be positive, got {scale}")
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[:, :, 0]
    if raw.ndim != 2:
        raise DataError(f"{name}: depth must be a single-channel [H, W] image, got shape {raw.shape}")
    if np.issubdtype(raw.dtype, np.floating) and np.isnan(raw).any():
        raise DataError(f"{name}: depth contains NaN ({int(np.isnan(raw).sum())} pixels)")
    d = raw.astype(np.float32) / np.float32(scale)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def read_depth(path: PathLike, scale: float = 1000.0) -> np.ndarray:
    """Depth in metres from a 16-bit PNG/PGM (``value / scale``) or a ``.npy`` (``value / scale``).

    For ``.npy`` files holding metres already, pass ``scale=1``.
    """
    path = Path(path)
    if path.suffix.lower() == ".npy":
        raw = read_npy(path, what="depth file")
    else:
        raw = read_image(path, what="depth image")
        if raw.dtype not in (np.uint16, np.uint8, np.float32):
            raise DataError(f"{path}: depth image must be 16-bit, got {raw.dtype}")
    return depth_from_array(raw, scale, str(path))


def read_npy(path: PathLike, what: str = ".npy file") -> np.ndarray:
    """``np.load`` without pickles; errors name the file."""
    path = _require_file(Path(path), what)
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise DataError(f"{path}: corrupt .npy file ({e})") from e
