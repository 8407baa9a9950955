"""Saving and loading the semantic Gaussian map, and export as a standard 3DGS PLY.

A saved map is a folder: ``gaussians.npz`` (raw parameters + object ids), ``keyframes.npz``
(the keyframes kept for window optimisation), ``map.json`` (config, objects, stage, removal
history, best-view keyframes, the window's random state, and the size and SHA-256 of both ``.npz``
files). ``gaussians.npz`` also holds the node supports, the best-view masks and the association
clouds, so a loaded map continues exactly as the saved one would have (the env's walkthrough map
cache relies on it).

:func:`save_map` writes the folder as one unit: every file goes into a temporary sibling folder,
is fsynced, and the folder is renamed into place (exchanged atomically with an existing map where
the system allows, else the old one is renamed aside first), so a kill during a save leaves either
the old map or the new one, never a new ``gaussians.npz`` beside an old ``map.json``.
:func:`load_map` checks the digests, shapes, lengths, ids, finiteness and keyframe count, and
raises :class:`MapFileError` naming the file and the field for anything else.
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
import zipfile
import zlib
from pathlib import Path

import numpy as np

from dsg_env.io import atomic_path, fsync_dir, write_json_atomic
from dsg_env.mapping.config import MapConfig
from dsg_env.mapping.gaussians import PARAM_NAMES, GaussianStore
from dsg_env.mapping.objects import BestView, MapObject
from dsg_env.mapping.semantic_map import Keyframe, SemanticGaussianMap
from dsg_env.mapping.support import Support

__all__ = ["export_ply", "load_map", "MAP_FILES", "MAP_FORMAT_VERSION", "MapFileError", "read_ply", "save_map",
           "SH_C0"]

MAP_FORMAT_VERSION = 1
SH_C0 = 0.28209479177387814  # zeroth spherical-harmonic constant: rgb = 0.5 + C0 * f_dc (3DGS)
MAP_FILES = ("gaussians.npz", "keyframes.npz", "map.json")
_KF_FIELDS = ("rgb", "depth", "K", "T", "labels", "meta")


class MapFileError(ValueError):
    """A saved map that cannot be loaded (or a folder that cannot take one); names the file and field."""


def _atomic(path: Path, write) -> None:
    with atomic_path(path) as tmp:
        write(tmp)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_npz(path: Path, arrays: dict) -> dict:
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    return {"bytes": path.stat().st_size, "sha256": _sha256(path)}


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError, TypeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EXDEV, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(a))


def _check_replaceable(folder: Path) -> None:
    """A target that is absent, empty or a saved map (never another folder: it would be replaced)."""
    if not folder.exists():
        return
    if not folder.is_dir():
        raise MapFileError(f"{folder}: exists and is not a folder; choose another map folder")
    other = sorted(p.name for p in folder.iterdir()
                   if p.name not in MAP_FILES and not (p.name.startswith(".") and p.name.endswith(".tmp")))
    if other:
        raise MapFileError(f"{folder}: exists and is not a saved map (holds {other[:3]}); choose another map folder")


def _cat_ids(sup: list, name: str) -> np.ndarray:
    """The owner id of each row of the concatenated support arrays ``name``."""
    return np.concatenate([np.full(len(getattr(s, name)), i, np.int64) for i, s in sup]) if sup \
        else np.zeros(0, np.int64)


def save_map(m: SemanticGaussianMap, folder: str | Path) -> Path:
    """Write the whole map (Gaussians, objects, features, keyframes, history) to ``folder`` as one unit.

    Raises:
        MapFileError: ``folder`` exists and is not a saved map (it is never replaced then).
        ValueError: the map holds NaN / inf where ``map.json`` needs a number.
    """
    folder = Path(folder)
    _check_replaceable(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_hex(4)
    tmp = folder.parent / f".{folder.name}.{token}.saving"
    tmp.mkdir()
    try:
        sup = [(o.obj_id, o.support) for o in m.objects_by_id.values() if o.support is not None]

        def cat(name, empty):
            return np.concatenate([getattr(s, name) for _, s in sup]) if sup else empty

        bvs = [(o.obj_id, o.best_view) for o in m.objects_by_id.values() if o.best_view is not None]
        clouds = [(o.obj_id, o.cloud) for o in m.objects_by_id.values() if o.cloud is not None]
        arrays = {**m.store.to_numpy(),  # node supports (mapping.support) beside the Gaussians
                  "support_points": cat("points", np.zeros((0, 3))),
                  "support_ids": _cat_ids(sup, "points"),
                  "vote_keys": cat("vote_keys", np.zeros(0, np.int64)),
                  "vote_counts": cat("vote_counts", np.zeros(0, np.int64)),
                  "vote_ids": _cat_ids(sup, "vote_keys"),
                  # best-view masks as seeded (a detection mask, not its keyframe's label image)
                  "best_view_ids": np.array([i for i, _ in bvs], np.int64),
                  "best_view_masks": np.stack([b.mask for _, b in bvs]) if bvs
                  else np.zeros((0, m.config.height, m.config.width), bool),
                  # ConceptGraphs-style association clouds
                  "cloud_points": np.concatenate([c for _, c in clouds]) if clouds else np.zeros((0, 3)),
                  "cloud_ids": np.concatenate([np.full(len(c), i, np.int64) for i, c in clouds]) if clouds
                  else np.zeros(0, np.int64)}
        files = {"gaussians.npz": _write_npz(tmp / "gaussians.npz", arrays)}
        kf_arrays = {}
        for i, kf in enumerate(m.keyframes):
            kf_arrays.update({f"{i}_rgb": kf.rgb, f"{i}_depth": kf.depth, f"{i}_K": kf.K, f"{i}_T": kf.T_wc,
                              f"{i}_labels": kf.labels, f"{i}_meta": np.array([kf.index, kf.stage])})
        files["keyframes.npz"] = _write_npz(tmp / "keyframes.npz", kf_arrays)
        meta = {
            "format_version": MAP_FORMAT_VERSION,
            "config": m.config.to_dict(),
            "stage": m.stage,
            "next_id": m._next_id,
            "n_keyframes": len(m.keyframes),
            "objects": [
                {**o.to_dict(), "best_view": None if o.best_view is None else
                 {"keyframe": o.best_view.keyframe, "area": o.best_view.area}}
                for o in m.objects_by_id.values()
            ],
            "removed": m.removed,
            "merged": m.merged,
            "transitions": m.transitions,
            "stage_start": m._stage_start,
            "rng_state": m._rng.bit_generator.state,  # the window's keyframe draws go on where they were
            "backend_used": m.backend_used,
            "files": files,
        }
        write_json_atomic(tmp / "map.json", meta, sort_keys=False)
        fsync_dir(tmp)
        if not folder.exists():
            os.rename(tmp, folder)
        elif _exchange(tmp, folder):
            shutil.rmtree(tmp)  # the old map, now under the temporary name
        else:
            old = folder.parent / f".{folder.name}.{token}.old"
            os.rename(folder, old)
            try:
                os.rename(tmp, folder)
            except BaseException:
                os.rename(old, folder)
                raise
            shutil.rmtree(old)
        fsync_dir(folder.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


# -- loading ------------------------------------------------------------------------------------
def _read_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as e:
        raise MapFileError(f"{path}: not a readable .npz archive ({type(e).__name__}: {e})") from e


def _int_field(d: dict, key: str, where: Path, lo: int = 0) -> int:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise MapFileError(f"{where}: {key} must be an integer >= {lo}, got {v!r}")
    return v


def _array(arrays: dict, key: str, where: Path, shape: tuple, kind: str, finite: bool = True) -> np.ndarray:
    """``arrays[key]`` checked for shape (None = any length) and dtype kind (``f`` float, ``i`` integer, ``u1``)."""
    if key not in arrays:
        raise MapFileError(f"{where}: {key} is missing")
    a = arrays[key]
    ok_kind = {"f": a.dtype.kind in "fiu" and a.dtype != bool, "i": a.dtype.kind in "iu",
               "u1": a.dtype == np.uint8}[kind]
    if not ok_kind:
        raise MapFileError(f"{where}: {key} has dtype {a.dtype}")
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "x".join("N" if s is None else str(s) for s in shape)
        raise MapFileError(f"{where}: {key} has shape {list(a.shape)}, expected [{want}]")
    if finite and kind == "f" and not np.all(np.isfinite(a)):
        raise MapFileError(f"{where}: {key} has {int((~np.isfinite(a)).sum())} non-finite values")
    return a


def _leftovers(folder: Path) -> str:
    found = sorted(p.name for p in folder.parent.glob(f".{folder.name}.*") if p.is_dir()) if folder.parent.is_dir() else []
    return f" (an interrupted save left {found}: rename the complete one to {folder.name})" if found else ""


def _load_meta(folder: Path) -> dict:
    p = folder / "map.json"
    try:
        meta = json.loads(p.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise MapFileError(f"{p}: corrupt JSON ({e})") from e
    if not isinstance(meta, dict):
        raise MapFileError(f"{p}: must be a JSON object, got {type(meta).__name__}")
    if meta.get("format_version") != MAP_FORMAT_VERSION:
        raise MapFileError(f"{p}: format_version {meta.get('format_version')!r} is not {MAP_FORMAT_VERSION}")
    files = meta.get("files")
    if files is not None:  # written by a save that recorded the archives' digests
        if not isinstance(files, dict):
            raise MapFileError(f"{p}: files must be an object")
        for name in ("gaussians.npz", "keyframes.npz"):
            rec, f = files.get(name), folder / name
            if not isinstance(rec, dict):
                raise MapFileError(f"{p}: files.{name} is missing")
            if f.stat().st_size != rec.get("bytes") or _sha256(f) != rec.get("sha256"):
                raise MapFileError(f"{f}: does not match its size / sha256 in map.json (files.{name}): "
                                   "the file was changed or replaced after the save")
    for key in ("objects", "removed"):
        if not isinstance(meta.get(key), list):
            raise MapFileError(f"{p}: {key} must be a list, got {type(meta.get(key)).__name__}")
    if not isinstance(meta.get("config"), dict):
        raise MapFileError(f"{p}: config must be an object")
    return meta


def _load_keyframes(path: Path, n: int) -> list[Keyframe]:
    z = _read_npz(path)
    pat = re.compile(r"(\d+)_(" + "|".join(_KF_FIELDS) + r")")
    idx = set()
    for k in z:
        mt = pat.fullmatch(k)
        if mt is None:
            raise MapFileError(f"{path}: unexpected array {k!r}")
        idx.add(int(mt.group(1)))
    if idx != set(range(n)):
        raise MapFileError(f"{path}: holds {len(idx)} keyframes, map.json n_keyframes says {n}")
    out = []
    for i in range(n):
        rgb = _array(z, f"{i}_rgb", path, (None, None, 3), "u1")
        hw = rgb.shape[:2]
        depth = _array(z, f"{i}_depth", path, hw, "f")
        K = _array(z, f"{i}_K", path, (3, 3), "f")
        T = _array(z, f"{i}_T", path, (4, 4), "f")
        labels = _array(z, f"{i}_labels", path, hw, "i")
        meta = _array(z, f"{i}_meta", path, (2,), "i")
        out.append(Keyframe(int(meta[0]), rgb, depth, K, T, labels, int(meta[1])))
    return out


def load_map(folder: str | Path, device: str | None = None) -> SemanticGaussianMap:
    """Load a map written by :func:`save_map`.

    Raises:
        MapFileError: (a ``ValueError``) naming the file and the field: a missing file, corrupt JSON
            or archive, a file that does not match the digest ``map.json`` records, an array of the
            wrong shape, length or dtype, non-finite values, unknown object ids, or a keyframe count
            other than ``map.json`` says.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MapFileError(f"{folder}: no saved map there{_leftovers(folder)}")
    for name in MAP_FILES:
        if not (folder / name).is_file():
            raise MapFileError(f"{folder / name}: missing: {folder} is not a complete saved map")
    meta = _load_meta(folder)
    mj = folder / "map.json"
    try:
        cfg = MapConfig.from_dict(meta["config"])
    except (TypeError, ValueError, AttributeError) as e:
        raise MapFileError(f"{mj}: config: {e}") from e
    if device:
        cfg.device = device
    stage, next_id = _int_field(meta, "stage", mj), _int_field(meta, "next_id", mj, lo=1)
    n_kf = _int_field(meta, "n_keyframes", mj)
    objects = []
    for j, od in enumerate(meta["objects"]):
        where = f"objects[{j}]"
        try:
            o = MapObject.from_dict(od)
        except (TypeError, ValueError, KeyError, AttributeError) as e:
            raise MapFileError(f"{mj}: {where}: {type(e).__name__}: {e}") from e
        if not 1 <= o.obj_id < next_id:
            raise MapFileError(f"{mj}: {where}.obj_id {o.obj_id} is not in [1, next_id={next_id})")
        if o.feature.ndim != 1 or not np.all(np.isfinite(o.feature)):
            raise MapFileError(f"{mj}: {where}.feature must be a finite vector")
        bv = od.get("best_view")
        if bv is not None and not (isinstance(bv, dict) and isinstance(bv.get("keyframe"), int)
                                   and isinstance(bv.get("area"), int)):
            raise MapFileError(f"{mj}: {where}.best_view must be null or {{keyframe: int, area: int}}")
        objects.append((o, bv))
    ids = [o.obj_id for o, _ in objects]
    if len(set(ids)) != len(ids):
        raise MapFileError(f"{mj}: objects: duplicate obj_id {sorted({i for i in ids if ids.count(i) > 1})}")

    gp = folder / "gaussians.npz"
    g = _read_npz(gp)
    means = _array(g, "means", gp, (None, 3), "f")
    n = len(means)
    shapes = {"log_scales": (n, 3), "quats": (n, 4), "opacity_logits": (n,), "color_logits": (n, 3)}
    for name in PARAM_NAMES[1:]:
        _array(g, name, gp, shapes[name], "f")
    oid = _array(g, "obj_ids", gp, (n,), "i")
    unknown = sorted(set(np.unique(oid).tolist()) - {0} - set(ids))
    if unknown:
        raise MapFileError(f"{gp}: obj_ids {unknown[:5]} are not objects of map.json")
    supports: dict[int, Support] = {}
    if "support_points" in g:  # maps saved before node supports have none
        sp = _array(g, "support_points", gp, (None, 3), "f")
        si = _array(g, "support_ids", gp, (len(sp),), "i")
        vk = _array(g, "vote_keys", gp, (None,), "i")
        vc = _array(g, "vote_counts", gp, (len(vk),), "i")
        vi = _array(g, "vote_ids", gp, (len(vk),), "i")
        bad = sorted((set(np.unique(si).tolist()) | set(np.unique(vi).tolist())) - set(ids))
        if bad:
            raise MapFileError(f"{gp}: support_ids / vote_ids {bad[:5]} are not objects of map.json")
        for k in sorted(set(np.unique(si).tolist()) | set(np.unique(vi).tolist())):
            supports[int(k)] = Support(cfg.support_voxel, cfg.support_vote_voxel, sp[si == k].astype(np.float64),
                                       vk[vi == k].astype(np.int64), vc[vi == k].astype(np.int64))
    masks: dict[int, np.ndarray] = {}
    if "best_view_masks" in g:  # maps saved before kept none: the keyframe's label image stands in
        bm = g["best_view_masks"]
        bi = _array(g, "best_view_ids", gp, (len(bm),), "i")
        if bm.dtype != bool or bm.ndim != 3:
            raise MapFileError(f"{gp}: best_view_masks must be [N, H, W] bool, got {bm.dtype} {list(bm.shape)}")
        masks = {int(k): bm[j] for j, k in enumerate(bi)}
    clouds: dict[int, np.ndarray] = {}
    if "cloud_points" in g:
        cp = _array(g, "cloud_points", gp, (None, 3), "f")
        ci = _array(g, "cloud_ids", gp, (len(cp),), "i")
        bad = sorted(set(np.unique(ci).tolist()) - set(ids))
        if bad:
            raise MapFileError(f"{gp}: cloud_ids {bad[:5]} are not objects of map.json")
        clouds = {int(k): cp[ci == k].astype(np.float64) for k in np.unique(ci)}
    keyframes = _load_keyframes(folder / "keyframes.npz", n_kf)

    m = SemanticGaussianMap(cfg)
    m.store = GaussianStore.from_numpy(g, cfg.device)
    m.keyframes.extend(keyframes)
    by_index = {kf.index: kf for kf in m.keyframes}
    for o, bv in objects:
        if bv and bv["keyframe"] in by_index:
            kf = by_index[bv["keyframe"]]
            mask = masks.get(o.obj_id)
            if mask is None or mask.shape != kf.labels.shape:
                mask = kf.labels == o.obj_id
            o.best_view = BestView(kf.index, int(bv["area"]), kf.rgb, mask, kf.labels)
        o.support = supports.get(o.obj_id)
        o.cloud = clouds.get(o.obj_id)
        m.objects_by_id[o.obj_id] = o
    m.stage = stage
    m._next_id = next_id
    m.removed = list(meta["removed"])
    m.merged = list(meta.get("merged", []))
    m.transitions = list(meta.get("transitions", []))
    m._stage_start = _int_field(meta, "stage_start", mj) if "stage_start" in meta else 0
    if meta.get("rng_state") is not None:
        try:
            m._rng.bit_generator.state = meta["rng_state"]
        except (TypeError, ValueError, KeyError) as e:
            raise MapFileError(f"{mj}: rng_state: {e}") from e
    m.backend_used = meta.get("backend_used")
    return m


def export_ply(store: GaussianStore, path: str | Path) -> Path:
    """Binary little-endian PLY in the layout 3DGS viewers read, with ``object_id`` as an extra property.

    Properties: ``x y z nx ny nz f_dc_0..2 opacity scale_0..2 rot_0..3 object_id``; opacity is the
    logit, scales are logs, rot is wxyz, as in the reference 3DGS exporter.
    """
    path = Path(path)
    g = store.to_numpy()
    n = len(g["means"])
    rgb = 1.0 / (1.0 + np.exp(-g["color_logits"]))
    f_dc = (rgb - 0.5) / SH_C0
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
             "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    dtype = [(k, "<f4") for k in names] + [("object_id", "<i4")]
    arr = np.empty(n, dtype=dtype)
    cols = [g["means"], np.zeros((n, 3)), f_dc, g["opacity_logits"][:, None], g["log_scales"], g["quats"]]
    flat = np.concatenate(cols, axis=1).astype(np.float32) if n else np.zeros((0, 17), np.float32)
    for j, k in enumerate(names):
        arr[k] = flat[:, j]
    arr["object_id"] = g["obj_ids"].astype(np.int32)
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property float {k}\n" for k in names) + "property int object_id\nend_header\n"

    def _w(tmp):
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(arr.tobytes())

    _atomic(path, _w)
    return path


def read_ply(path: str | Path) -> dict[str, np.ndarray]:
    """Read a PLY written by :func:`export_ply` back into named arrays (round-trip tests, tools)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    if header[0] != "ply" or "binary_little_endian" not in header[1]:
        raise ValueError(f"{path}: not a binary little-endian PLY")
    n = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    props = [(h.split()[2], "<f4" if h.split()[1] == "float" else "<i4") for h in header if h.startswith("property")]
    arr = np.frombuffer(data[end:], dtype=props, count=n)
    return {k: arr[k] for k, _ in props}
