"""The walkthrough map cache: the stage-1 DSG map of a layout, built once, reused by every reset.

A DSG-family graph source maps the walkthrough of a layout before each episode (the cold reset:
4-70 s on 2 cores). That map is a deterministic function of its inputs, so it is saved once with
the map's own :func:`~dsg_env.mapping.io.save_map` beside the walkthrough graph and loaded on every
later reset of the layout (the warm reset). An entry is keyed by :func:`cache_key` of
:func:`cache_inputs`: the full ``DSGConfig`` and relation switch, the scene and layout, a digest of
the scene's objects and of the walkthrough's cameras (poses, intrinsics, size), the simulator's
settings, the map format and cache versions, and a digest of the code that builds the map (editing
the mapping code invalidates the cache instead of serving maps it would no longer build).

An entry is a folder ``<root>/<key>/`` holding ``map/`` (:func:`save_map`), ``graph.json`` (the
walkthrough graph) and ``inputs.json`` (what the key hashes, for people); it is written in a
temporary sibling and renamed into place in one step, so readers see a whole entry or none, and
two workers filling the same entry both succeed. An entry that does not load (corrupt, truncated,
written by other code) is logged in one line, removed and rebuilt.

The root is ``EnvConfig.cache_dir``; its default, :func:`default_cache_dir`, is ``$DSG_CACHE_DIR``
when set (an empty value turns the cache off) and else the user cache folder
(``platformdirs.user_cache_dir("dsg-env")/maps``, ``~/.cache/dsg-env/maps`` without platformdirs).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import secrets
import shutil
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from dsg_env.geometry import TELEPORTED, Frame, intrinsics_from_fov
from dsg_env.io import fsync_dir, jsonable, write_json_atomic

__all__ = ["CACHE_ENV_VAR", "CACHE_VERSION", "MapCache", "Walkthrough", "cache_inputs", "cache_key",
           "default_cache_dir"]

log = logging.getLogger(__name__)

#: Bump when the cached content changes meaning without a change of the code digested below.
CACHE_VERSION = 1
CACHE_ENV_VAR = "DSG_CACHE_DIR"
#: The code a stage-1 map depends on (relative to the ``dsg_env`` package); its digest is in every key.
_CODE = ("geometry.py", "pipeline.py", "mapping", "splat", "perception", "relations", "graph", "sim",
         "envs/map_cache.py", "envs/graph_sources.py")


def default_cache_dir() -> str:
    """``$DSG_CACHE_DIR`` if set ("" = no cache), else the user cache folder's ``maps``."""
    env = os.environ.get(CACHE_ENV_VAR)
    if env is not None:
        return env
    try:
        import platformdirs

        base = platformdirs.user_cache_dir("dsg-env")
    except ImportError:
        base = os.path.join(os.path.expanduser("~"), ".cache", "dsg-env")
    return os.path.join(base, "maps")


class Walkthrough(Sequence):
    """The walkthrough's frames, rendered when first read: its cameras are known without rendering,
    so a warm reset (a cache hit) renders none of them.

    Each frame has ``index`` = its position and ``meta[TELEPORTED]`` set: the tour teleports the camera,
    so the map's pose-jump guard does not apply to it.
    """

    def __init__(self, sim, poses: list[np.ndarray]):
        self.sim = sim
        self.poses = [np.asarray(T, np.float64) for T in poses]
        self._frames: dict[int, Frame] = {}

    def __len__(self) -> int:
        return len(self.poses)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        i = range(len(self))[i]
        if i not in self._frames:
            f = self.sim.render_pose(self.poses[i])
            f.index = i
            f.meta[TELEPORTED] = True
            self._frames[i] = f
        return self._frames[i]

    def digest(self) -> str:
        """SHA-256 of the cameras: poses, intrinsics and image size."""
        h = hashlib.sha256()
        c = self.sim.config
        h.update(np.asarray(intrinsics_from_fov(c.width, c.height, c.fov), np.float64).tobytes())
        h.update(np.array([c.width, c.height], np.int64).tobytes())
        for T in self.poses:
            h.update(T.tobytes())
        return h.hexdigest()


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 over the source files that build a stage-1 map (see ``_CODE``)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for part in _CODE:
        p = root / part
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def scene_digest(sim) -> str:
    """SHA-256 of the scene's objects (id, type, box, parents) as the walkthrough sees them."""
    h = hashlib.sha256()
    for o in sorted(sim.objects(), key=lambda o: o.object_id):
        h.update(f"{o.object_id}|{o.object_type}|{int(o.structural)}|{sorted(o.parent_receptacles)}".encode())
        h.update(np.asarray(o.aabb.min, np.float64).tobytes() + np.asarray(o.aabb.max, np.float64).tobytes())
    return h.hexdigest()


def cache_inputs(sim, walkthrough: Walkthrough, dsg_config: dict, relations: bool) -> dict:
    """Everything the stage-1 map and the walkthrough graph depend on (what :func:`cache_key` hashes)."""
    from dsg_env import __version__
    from dsg_env.mapping.io import MAP_FORMAT_VERSION

    return {"cache_version": CACHE_VERSION, "map_format_version": MAP_FORMAT_VERSION,
            "package_version": __version__, "code": code_digest(), "dsg": jsonable(dsg_config),
            "relations": bool(relations), "scene": str(sim.scene_name),
            "layout": None if sim.seed is None else int(sim.seed), "objects": scene_digest(sim),
            "simulator": jsonable(asdict(sim.config)), "walkthrough": walkthrough.digest(),
            "n_frames": len(walkthrough)}


def cache_key(inputs: dict) -> str:
    """A stable hex key for ``inputs`` (canonical JSON, SHA-256, 32 hex digits)."""
    text = json.dumps(jsonable(inputs), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:32]


class MapCache:
    """A folder of walkthrough maps, one entry per :func:`cache_key` (see the module docstring)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root).expanduser()

    def entry(self, key: str) -> Path:
        return self.root / key

    def __contains__(self, key: str) -> bool:
        e = self.entry(key)
        return (e / "graph.json").is_file() and (e / "map").is_dir()

    def load(self, key: str, dsg):
        """Put the cached stage-1 map into ``dsg`` (a fresh :class:`~dsg_env.pipeline.DSG`) and return
        the walkthrough graph; None when there is no usable entry (a broken one is removed)."""
        from dsg_env.graph.scene_graph import GraphFormatError, SceneGraph
        from dsg_env.mapping.io import MapFileError, load_map

        e = self.entry(key)
        if not e.exists():
            return None
        try:
            m = load_map(e / "map", device=dsg.config.map.device)
            if m.config.to_dict() != dsg.config.map.to_dict():
                raise MapFileError(f"{e / 'map'}: its MapConfig is not the one its key was made for")
            graph = SceneGraph.load(e / "graph.json")
        except (MapFileError, GraphFormatError, OSError) as err:
            log.warning("walkthrough map cache: rebuilding %s: %s", e, " ".join(str(err).split()))
            self.discard(key)
            return None
        m.config = dsg.config.map  # one config tree: the DSG's
        dsg.map = m
        return graph

    def store(self, key: str, dsg, graph, inputs: dict) -> Path:
        """Write an entry for ``key`` in one step (an entry another process wrote first is kept)."""
        from dsg_env.mapping.io import save_map

        dest = self.entry(key)
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.root / f".{key}.{secrets.token_hex(4)}.tmp"
        tmp.mkdir()
        try:
            save_map(dsg.map, tmp / "map")
            graph.save(tmp / "graph.json")
            write_json_atomic(tmp / "inputs.json", inputs)
            fsync_dir(tmp)
            try:
                os.rename(tmp, dest)
            except OSError:
                if key not in self:  # not a concurrent writer's complete entry: a broken one, replaced
                    self.discard(key)
                    os.rename(tmp, dest)
            fsync_dir(self.root)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        return dest

    def discard(self, key: str) -> None:
        """Remove an entry (renamed aside first, so a concurrent reader never sees half of one)."""
        e = self.entry(key)
        if not e.exists():
            return
        aside = self.root / f".{key}.{secrets.token_hex(4)}.old"
        try:
            os.rename(e, aside)
        except OSError:
            return
        shutil.rmtree(aside, ignore_errors=True)
