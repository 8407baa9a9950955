"""Saving and loading the semantic Gaussian map, and export as a standard 3DGS PLY.

A saved map is a folder: ``gaussians.npz`` (raw parameters + object ids), ``keyframes.npz``
(the keyframes kept for window optimisation), ``map.json`` (config, objects, stage, removal
history, best-view keyframes). Each file is written to a temporary name and renamed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dsg_env.io import atomic_path
from dsg_env.mapping.config import MapConfig
from dsg_env.mapping.gaussians import GaussianStore
from dsg_env.mapping.objects import BestView, MapObject
from dsg_env.mapping.semantic_map import Keyframe, SemanticGaussianMap

MAP_FORMAT_VERSION = 1
SH_C0 = 0.28209479177387814  # zeroth spherical-harmonic constant: rgb = 0.5 + C0 * f_dc (3DGS)


def _atomic(path: Path, write) -> None:
    with atomic_path(path) as tmp:
        write(tmp)


def save_map(m: SemanticGaussianMap, folder: str | Path) -> Path:
    """Write the whole map (Gaussians, objects, features, keyframes, history) to ``folder``."""
    folder = Path(folder)
    g = m.store.to_numpy()

    def w_npz(arrays):
        def _w(tmp):
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        return _w

    _atomic(folder / "gaussians.npz", w_npz(g))
    kf_arrays = {}
    for i, kf in enumerate(m.keyframes):
        kf_arrays.update({f"{i}_rgb": kf.rgb, f"{i}_depth": kf.depth, f"{i}_K": kf.K, f"{i}_T": kf.T_wc,
                          f"{i}_labels": kf.labels, f"{i}_meta": np.array([kf.index, kf.stage])})
    _atomic(folder / "keyframes.npz", w_npz(kf_arrays))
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
    }
    _atomic(folder / "map.json", lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=1)))
    return folder


def load_map(folder: str | Path, device: str | None = None) -> SemanticGaussianMap:
    """Load a map written by :func:`save_map`; raises naming the missing or corrupt file."""
    folder = Path(folder)
    for name in ("map.json", "gaussians.npz", "keyframes.npz"):
        if not (folder / name).exists():
            raise FileNotFoundError(f"saved map {folder} has no {name}")
    try:
        meta = json.loads((folder / "map.json").read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{folder / 'map.json'}: corrupt JSON ({e})") from e
    if meta.get("format_version") != MAP_FORMAT_VERSION:
        raise ValueError(f"{folder / 'map.json'}: format_version {meta.get('format_version')} "
                         f"is not {MAP_FORMAT_VERSION}")
    cfg = MapConfig.from_dict(meta["config"])
    if device:
        cfg.device = device
    m = SemanticGaussianMap(cfg)
    with np.load(folder / "gaussians.npz") as z:
        m.store = GaussianStore.from_numpy(dict(z), cfg.device)
    with np.load(folder / "keyframes.npz") as z:
        for i in range(int(meta["n_keyframes"])):
            idx, stage = z[f"{i}_meta"].tolist()
            m.keyframes.append(Keyframe(int(idx), z[f"{i}_rgb"], z[f"{i}_depth"], z[f"{i}_K"], z[f"{i}_T"],
                                        z[f"{i}_labels"], int(stage)))
    by_index = {kf.index: kf for kf in m.keyframes}
    for od in meta["objects"]:
        o = MapObject.from_dict(od)
        bv = od.get("best_view")
        if bv and bv["keyframe"] in by_index:
            kf = by_index[bv["keyframe"]]
            o.best_view = BestView(kf.index, int(bv["area"]), kf.rgb, kf.labels == o.obj_id, kf.labels)
        m.objects_by_id[o.obj_id] = o
    m.stage = int(meta["stage"])
    m._next_id = int(meta["next_id"])
    m.removed = list(meta["removed"])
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
