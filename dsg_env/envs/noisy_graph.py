"""The ``noisy-oracle`` graph source: the ground truth, made as wrong as a mapping method's graph.

The oracle graph (:func:`~dsg_env.envs.graph_sources.ground_truth_graph`) corrupted at the rates of
a :class:`NoiseModel`, so an agent trains at oracle speed on a graph about as wrong as the live DSG
one. Each rate undoes one term of the node metrics (:mod:`dsg_env.eval.nodes`), the classes of
:mod:`dsg_env.eval.attribution`:

- ``miss_rate``: an object has no node (lost: ``never_created``, ``culled_stable``, ``taken``);
  ``seen_miss_rate`` instead once a frame has shown ``seen_pixels`` of it: one of the walkthrough's
  (the prior map's, for the objects and the old places of moved ones) or one of the agent's
  graph-update frames. A live map misses what no frame showed well and maps what the agent walks up to.
- ``label_rate``: a node carries another category of the room (lost ``label`` + FP ``mislabelled``).
- ``box_error_rate``: a node's box is grossly wrong, IoU with the object < 0.3 (lost ``box_large`` /
  ``box_small`` / ``box_offset`` in the proportions ``box_error_mix``, + FP ``mislocated``).
- ``box_jitter``: every other box is jittered (centre offset and log-extent, Gaussian, this std
  relative to the object's size): the IoU of the true positives.
- ``duplicate_rate``: mean number of duplicate fragments (a part of the object's box, same label)
  per node (FP ``duplicate``).
- ``ghost_rate``: the share of moved objects whose old node stays at the old place (FP ``ghost``,
  the MRR).
- ``spurious_rate``: spurious nodes per ground-truth object (FP ``spurious``).

``track_changes`` (default True) makes the source know a change only once the agent has seen it,
as a live map does: the new node of a moved object enters the graph (state ``appeared``) when one
of the agent's graph-update frames shows at least ``seen_pixels`` pixels of it, and its old node
(state ``stable``, the walkthrough's) leaves when such a frame shows the old place unoccluded,
unless it is one of the ghosts. False: the new place is known at once and the ghosts are there from
the start.

Randomness: at ``begin_episode`` one seed is drawn from the source's ``rng`` (the env sets it from
its own seeded generator, :func:`episode_rng`); every object instance then gets its own draws from
``(that seed, its id)``, a fixed number of them whatever the rates. Equal seeds give equal graphs,
and at a larger scale of the same model (:meth:`NoiseModel.scaled`) a node that was dropped stays
dropped: the noise levels of a sweep are nested.

:meth:`NoiseModel.from_results` reads the rates from a ``dsg bench`` ``results.json`` (the node counts
and the loss attribution of one method, summed over its sequences). :class:`NoiseModel` and its
calibration live in :mod:`dsg_env.envs.noise_model` (re-exported here).
"""


from __future__ import annotations

import hashlib
import math
import zlib
from dataclasses import dataclass

import numpy as np

from dsg_env.envs.graph_sources import GraphSource, ground_truth_graph
from dsg_env.envs.noise_model import MAX_FRAGMENTS, NoiseModel
from dsg_env.geometry import AABB, Frame, project
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState

__all__ = ["NoiseModel", "NoisyOracleSource", "episode_rng", "frame_shows", "place_seen"]

_BOX_KINDS = ("large", "small", "offset")
_NU = 9 + 4 * MAX_FRAGMENTS  # uniforms per instance: miss, label (2), box error (4), duplicates, ghost, fragments
_NZ = 6  # normals per instance (box jitter)
_WALK_SHOWN: dict[tuple, frozenset] = {}  # (cameras + objects digest, seen_pixels) -> ids a walkthrough shows


def episode_rng(np_random: np.random.Generator) -> np.random.Generator:
    """A generator derived from the env's ``np_random`` without drawing from it (a hash of its state),
    so a source's noise never shifts the scene, relocation and goal draws of the same seed."""
    h = hashlib.sha256(repr(np_random.bit_generator.state).encode()).digest()
    return np.random.default_rng(int.from_bytes(h[:16], "little"))


# ------------------------------------------------------------------------------------------------
def _poisson_inv(u: float, mu: float) -> int:
    """Inverse CDF of Poisson(mu) at ``u`` (monotone in ``mu``: larger rates never give fewer)."""
    if mu <= 0:
        return 0
    mu = min(mu, 500.0)
    k, p = 0, math.exp(-mu)
    c = p
    while u > c and k < 10_000:
        k += 1
        p *= mu / k
        c += p
    return k


def _jitter(box: AABB, z: np.ndarray, s: float) -> AABB:
    if s <= 0:
        return box
    size = np.maximum(box.size, 0.05)
    return AABB.from_center_size(box.center + z[:3] * s * size, box.size * np.exp(z[3:6] * s))


def _box_error(box: AABB, u_kind: float, u_par: float, u_axis: float, mix) -> AABB:
    """A box with IoU < 0.3 with ``box``: too large, too small or offset (``mix`` weights)."""
    w = np.cumsum(np.asarray(mix, np.float64) / float(np.sum(mix)))
    kind = _BOX_KINDS[int(np.searchsorted(w, u_kind, side="right").clip(0, 2))]
    c, s = box.center, box.size
    if kind == "large":
        return AABB.from_center_size(c, s * (2.5 + 1.5 * u_par))
    if kind == "small":
        return AABB.from_center_size(c, s * (0.3 + 0.2 * u_par))
    axis = 0 if u_axis < 0.5 else 1
    sign = 1.0 if (u_axis * 2.0) % 1.0 < 0.5 else -1.0
    d = np.zeros(3)
    d[axis] = sign * (0.75 + 0.5 * u_par) * max(float(s[axis]), 0.05)
    return AABB.from_center_size(c + d, s)


def _fragment(box: AABB, u: np.ndarray) -> AABB:
    """A part of ``box``: 25-60 % of each side, anywhere inside it."""
    frac = 0.25 + 0.35 * u[:3]
    size = box.size * frac
    lo = box.min + (box.size - size) * np.array([u[3], (u[3] * 7.0) % 1.0, (u[3] * 13.0) % 1.0])
    return AABB(lo, lo + size)


@dataclass
class _Inst:
    """One object instance the source may show: the true box now, its label, its fixed draws."""

    key: str
    label: str
    box: AABB
    u: np.ndarray
    z: np.ndarray


class NoisyOracleSource(GraphSource):
    """The ground truth corrupted by a :class:`NoiseModel` (see the module docstring)."""

    name = "noisy-oracle"
    renders_walkthrough = True  # which objects it shows (once per scene and process: _WALK_SHOWN)

    def __init__(self, noise: NoiseModel | dict | str | None = None):
        super().__init__()
        self.noise = NoiseModel.coerce(noise)
        self.rng = np.random.default_rng(0)  # the env replaces it every reset (episode_rng)
        self._prior: dict = {}
        self._seed = 0

    # -- the GraphSource calls -------------------------------------------------------------------
    def start(self, sim, walkthrough_frames) -> None:
        objs = [o for o in sim.objects() if not o.structural]
        self._prior = {o.object_id: (o.object_type, o.aabb) for o in objs}
        self._cur_boxes = dict((k, b) for k, (_, b) in self._prior.items())
        self.walkthrough_shown = self._walkthrough_shown(objs, walkthrough_frames)
        self._graph = SceneGraph(name=self.name, meta={"source": self.name})

    def begin_episode(self, sim, moved_ids=()) -> None:
        self._seed = int(self.rng.integers(0, 2**63 - 1))
        self._moved: dict[str, AABB] = {}  # moved id -> its old (walkthrough) box
        self._seen_new: set[str] = set()
        self._seen_old: set[str] = set()
        self._seen_objs = set(self.walkthrough_shown)  # objects a frame showed (seen_miss_rate applies)
        self._u0: dict[str, float] = {}
        self._labels = sorted({t for t, _ in self._prior.values()} | {o.object_type for o in sim.objects()
                                                                        if not o.structural})
        self._sim = sim
        self._objects_now(sim)
        self._add_moved(moved_ids)
        self._rebuild()

    def set_moved(self, sim, moved_ids) -> None:
        self._objects_now(sim)
        self._add_moved(moved_ids)
        self._rebuild()

    def observe(self, sim, frame: Frame) -> None:
        shown = frame_shows(frame, self._instance_ids, self.noise.seen_pixels)  # one count of the mask a frame
        newly = self._look_objects(shown)
        if (self.noise.track_changes and self._moved and self._look(frame, shown)) or newly or self._stale_version(sim):
            self._rebuild()

    # -- internals ---------------------------------------------------------------------------------
    def _objects_now(self, sim) -> None:
        self._sim_objects = [o for o in sim.objects() if not o.structural]
        self._instance_ids = {o.instance_id: o.object_id for o in self._sim_objects}

    def _add_moved(self, moved_ids) -> None:
        now = {o.object_id: o.aabb for o in self._sim_objects}
        for m in moved_ids:
            old = self._cur_boxes.get(m)  # its box before this relocation
            if m in self._moved:  # moved again: its new place must be seen again; the old place stays
                if old is not None and m in now and not np.allclose(now[m].min, old.min):
                    self._seen_new.discard(m)
            elif m in self._prior and old is not None:
                self._moved[m] = old

    def _stale_version(self, sim) -> bool:
        v = sim.scene_version
        return v is None or v != getattr(self, "_version", None)

    def _draws(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        g = np.random.default_rng([self._seed & 0xFFFFFFFF, self._seed >> 32, zlib.crc32(key.encode())])
        return g.random(_NU), g.standard_normal(_NZ)

    def _walkthrough_shown(self, objs, frames) -> frozenset:
        """Ids of the objects a walkthrough frame shows with ``seen_pixels`` pixels (cached per process
        by the cameras and the scene's objects, so a warm reset renders nothing)."""
        if self.noise.seen_miss_rate is None or not len(frames):
            return frozenset()
        if not hasattr(frames, "digest"):  # plain frames (tests, callers' own): nothing to key a cache on
            ids = {o.instance_id: o.object_id for o in objs}
            return frozenset().union(*(frame_shows(f, ids, self.noise.seen_pixels) for f in frames))
        h = hashlib.sha256(frames.digest().encode())
        for o in sorted(objs, key=lambda o: o.object_id):
            h.update(f"{o.object_id}|{o.instance_id}|".encode() + np.asarray([o.aabb.min, o.aabb.max]).tobytes())
        key = (h.hexdigest(), int(self.noise.seen_pixels))
        if key not in _WALK_SHOWN:
            ids = {o.instance_id: o.object_id for o in objs}
            if len(_WALK_SHOWN) >= 1024:  # random layouts: a new scene every episode
                _WALK_SHOWN.clear()
            _WALK_SHOWN[key] = frozenset().union(*(frame_shows(f, ids, self.noise.seen_pixels) for f in frames))
        return _WALK_SHOWN[key]

    def _miss_rate(self, seen: bool) -> float:
        nm = self.noise
        return nm.seen_miss_rate if nm.seen_miss_rate is not None and seen else nm.miss_rate

    def _look_objects(self, shown: set) -> bool:
        """Add the objects a frame shows (``shown``: :func:`frame_shows`) to the seen set; True when that
        gives one of them a node it did not have (or takes one away: ``seen_miss_rate`` > ``miss_rate``)."""
        nm = self.noise
        if nm.seen_miss_rate is None:
            return False
        lo, hi = sorted((nm.miss_rate, nm.seen_miss_rate))
        changed = False
        for k in shown - self._seen_objs:
            self._seen_objs.add(k)
            u0 = self._u0.get(k)
            if u0 is None:
                u0 = self._u0[k] = float(self._draws(k)[0][0])
            changed |= lo <= u0 < hi
        return changed

    def _look(self, frame: Frame, shown: set) -> bool:
        """Mark the moved objects' new places (``shown``: the objects ``frame`` shows) and old places
        this frame shows; True when anything changed."""
        new = (set(self._moved) & shown) - self._seen_new
        self._seen_new |= new
        changed = bool(new)
        for m, box in self._moved.items():
            if m not in self._seen_old and place_seen(box, frame, self.noise.seen_pixels):
                self._seen_old.add(m)
                changed = True
        return changed

    def _node(self, g: SceneGraph, inst: _Inst, state: str, tag: str, seen: bool) -> bool:
        """Add ``inst`` corrupted by its draws (or nothing when missed; ``seen``: a frame showed it);
        True when it got a node."""
        nm, u, z = self.noise, inst.u, inst.z
        if u[0] < self._miss_rate(seen):
            return False
        label = inst.label
        if u[1] < nm.label_rate:
            others = [x for x in self._labels if x != label]
            if others:
                label = others[min(len(others) - 1, int(u[2] * len(others)))]
                tag += "+label"
        if u[3] < nm.box_error_rate:
            box = _box_error(inst.box, u[4], u[5], u[6], nm.box_error_mix)
            tag += "+box"
        else:
            box = _jitter(inst.box, z, nm.box_jitter)
        g.add_node(inst.key, label, state=state, box=box, n_obs=1, attrs={"noise": tag})
        for f in range(min(MAX_FRAGMENTS, _poisson_inv(float(u[7]), nm.duplicate_rate))):
            g.add_node(f"{inst.key}#dup{f}", label, state=state, box=_fragment(inst.box, u[9 + 4 * f: 13 + 4 * f]),
                       n_obs=1, attrs={"noise": "duplicate"})
        return True

    def _rebuild(self) -> None:
        sim, nm = self._sim, self.noise
        self._version = sim.scene_version
        gt = ground_truth_graph(sim, tuple(self._moved), self.name)
        self._cur_boxes = {n.id: n.box for n in gt.nodes()}
        g = SceneGraph(name=self.name, meta={"source": self.name})
        shown = set()
        for n in sorted(gt.nodes(), key=lambda n: n.id):
            moved = n.id in self._moved
            if moved and nm.track_changes and n.id not in self._seen_new:
                continue  # the agent has not seen it at its new place yet
            u, z = self._draws(n.id)
            if self._node(g, _Inst(n.id, n.label, n.box, u, z), NodeState.APPEARED if moved else NodeState.STABLE,
                          "moved" if moved else "object", n.id in self._seen_objs):
                shown.add(n.id)
        for m in sorted(self._moved):
            u, z = self._draws(m + "#old")
            ghost = bool(u[8] < nm.ghost_rate)
            if ghost or (nm.track_changes and m not in self._seen_old):
                self._node(g, _Inst(f"{m}#old", self._prior[m][0], self._moved[m], u, z), NodeState.STABLE,
                           "ghost" if ghost else "old", m in self.walkthrough_shown)
        self._spurious(g, gt)
        for s, p, o in gt.edges():
            if s in shown and o in shown:
                g.add_edge(s, p, o, source="gt")
        self._graph = g

    def _spurious(self, g: SceneGraph, gt: SceneGraph) -> None:
        nm = self.noise
        objs = gt.nodes()
        if nm.spurious_rate <= 0 or not objs:
            return
        u0 = self._draws("#spurious")[0]
        n = _poisson_inv(float(u0[0]), nm.spurious_rate * len(objs))
        lo = np.min([o.box.min for o in objs], axis=0)
        hi = np.max([o.box.max for o in objs], axis=0)
        for i in range(n):
            u, _ = self._draws(f"#spurious{i}")
            tmpl = objs[min(len(objs) - 1, int(u[0] * len(objs)))]
            label = self._labels[min(len(self._labels) - 1, int(u[1] * len(self._labels)))]
            c = tmpl.box.center.copy()
            c[:2] = lo[:2] + u[2:4] * (hi[:2] - lo[:2])
            g.add_node(f"spurious#{i}", label, state=NodeState.STABLE, box=AABB.from_center_size(c, tmpl.box.size), n_obs=1,
                       attrs={"noise": "spurious"})


def frame_shows(frame: Frame, ids: dict, min_pixels: int) -> set:
    """Ids of the objects (``ids``: instance id -> object id) with at least ``min_pixels`` pixels in
    ``frame``'s instance mask (none without a mask)."""
    if frame.instance is None:
        return set()
    counts = np.bincount(np.asarray(frame.instance).ravel())
    return {ids[i] for i in np.flatnonzero(counts >= min_pixels) if i in ids}


def place_seen(box: AABB, frame: Frame, min_pixels: int, tol: float = 0.15) -> bool:
    """Whether ``frame`` shows ``box``'s place: its projection covers at least ``min_pixels`` pixels
    of the image and its centre (or a corner pulled a fifth towards it) is not behind the observed
    depth (what the old place of a moved object needs for change detection to look at it)."""
    pts = np.concatenate([box.center[None], 0.8 * box.corners() + 0.2 * box.center], axis=0)
    uv, zc = project(pts, frame.K, frame.T_wc)
    front = zc > 0.05
    if not front.any():
        return False
    H, W = frame.depth.shape[:2]
    u, v = uv[front, 0], uv[front, 1]
    area = (np.clip(u.max(), 0, W) - np.clip(u.min(), 0, W)) * (np.clip(v.max(), 0, H) - np.clip(v.min(), 0, H))
    if area < min_pixels:
        return False
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    if not inside.any():
        return False
    px = uv[inside].astype(np.int64)
    seen = np.asarray(frame.depth)[px[:, 1], px[:, 0]]
    return bool(np.any((seen <= 0) | (seen >= zc[inside] - tol)))
