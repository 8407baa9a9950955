"""The ``noisy-oracle`` graph source: the ground truth, made as wrong as a mapping method's graph.

The oracle graph (:func:`~dsg_env.envs.graph_sources.ground_truth_graph`) corrupted at the rates of
a :class:`NoiseModel`, so an agent trains at oracle speed on a graph about as wrong as the live DSG
one. Each rate undoes one term of the node metrics (:mod:`dsg_env.eval.nodes`), the classes of
:mod:`dsg_env.eval.attribution`:

- ``miss_rate``: an object has no node (lost: ``never_created``, ``culled_stable``, ``taken``).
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
and the loss attribution of one method, summed over its sequences).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zlib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from dsg_env.envs.graph_sources import GraphSource, ground_truth_graph
from dsg_env.geometry import AABB, Frame, project
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState

__all__ = ["NoiseModel", "NoisyOracleSource", "episode_rng", "place_seen"]

_PROBS = ("miss_rate", "label_rate", "box_error_rate", "ghost_rate")
_MEANS = ("duplicate_rate", "spurious_rate", "box_jitter")
_BOX_KINDS = ("large", "small", "offset")
MAX_FRAGMENTS = 3  # duplicate fragments per node at most (draws are fixed per instance)
_NU = 9 + 4 * MAX_FRAGMENTS  # uniforms per instance: miss, label (2), box error (4), duplicates, ghost, fragments
_NZ = 6  # normals per instance (box jitter)


def _jitter_iou_table(n: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Mean IoU of a unit cube and its jittered copy (the rule of :func:`_jitter`), conditioned on
    IoU >= 0.3 (a true positive), over a grid of jitter stds: the table that inverts ``box_jitter``."""
    rng = np.random.default_rng(0)
    z = rng.standard_normal((n, 6))
    sig = np.linspace(0.0, 0.5, 201)
    out = []
    for s in sig:
        c, e = z[:, :3] * s, np.exp(z[:, 3:] * s)
        lo, hi = np.maximum(-0.5, c - e / 2), np.minimum(0.5, c + e / 2)
        inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
        iou = inter / (1.0 + np.prod(e, axis=1) - inter)
        ok = iou >= 0.3
        out.append(float(iou[ok].mean()) if ok.any() else 0.0)
    return sig, np.array(out)


@dataclass
class NoiseModel:
    """Rates of the ``noisy-oracle`` source (see the module docstring for what each one undoes).

    The defaults are the rates measured on the env's own live ``dsg`` graphs at its default settings
    (:func:`agents.evaluate.calibrate_noise`: the planner on ``DSG/MovedObjectSearch-Kitchen-v0``,
    seeds 100-107, each episode-end graph against the ground truth of then; 341 objects, 24 moved):
    ``noisy-oracle`` is then about as wrong as ``dsg`` in the same env. :meth:`scaled` ``(0)`` is the
    oracle with change tracking; ``NoiseModel.from_results`` reads the rates of a benchmark run.

    Attributes:
        miss_rate: probability that an object instance has no node.
        label_rate: probability that a node carries another category of the room.
        box_error_rate: probability that a node's box is grossly wrong (IoU < 0.3 with the object).
        box_error_mix: relative frequency of ``large`` (x2.5-4 per side), ``small`` (x0.3-0.5) and
            ``offset`` (shifted 0.75-1.25 of its size sideways) box errors.
        box_jitter: std of the centre offset (per axis, times the object's size) and of the
            log-extent of every other box.
        duplicate_rate: mean duplicate fragments per node (Poisson, at most ``MAX_FRAGMENTS``).
        ghost_rate: probability that a moved object's old node stays (MRR).
        spurious_rate: spurious nodes per ground-truth object (Poisson).
        track_changes: know a move only once the agent has seen it (see the module docstring).
        seen_pixels: pixels of an agent frame that show a new place / an old place (the oracle
            detector's ``min_mask_area``, 25).
        calibration: where the rates came from (free-form, recorded with every result).
    """

    # measured (see the class docstring): 117 of 341 objects never mapped, 1 taken
    miss_rate: float = 0.346
    label_rate: float = 0.0  # oracle perception: no label losses
    box_error_rate: float = 0.067  # 15 of the 223 kept: 3 too large, 12 too small
    box_error_mix: tuple[float, float, float] = (3.0, 12.0, 0.0)
    box_jitter: float = 0.085  # the true positives' mean IoU, 0.657
    duplicate_rate: float = 0.063  # 14 duplicate fragments
    ghost_rate: float = 0.556  # 5 of the 9 old places the agent looked at kept the old instance
    spurious_rate: float = 0.015  # 5 spurious nodes
    track_changes: bool = True
    seen_pixels: int = 25
    calibration: dict = field(default_factory=lambda: {"source": "NoiseModel defaults: the live dsg graphs of "
                                                       "DSG/MovedObjectSearch-Kitchen-v0 seeds 100-107 (planner)"})

    def validate(self) -> NoiseModel:
        for k in _PROBS:
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and 0.0 <= float(v) <= 1.0):
                raise ValueError(f"NoiseModel.{k} must be a probability in [0, 1], got {v!r}")
        for k in _MEANS:
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(float(v)) and float(v) >= 0.0):
                raise ValueError(f"NoiseModel.{k} must be a finite number >= 0, got {v!r}")
        mix = tuple(float(x) for x in self.box_error_mix)
        if len(mix) != 3 or any(not math.isfinite(x) or x < 0 for x in mix) or sum(mix) <= 0:
            raise ValueError(f"NoiseModel.box_error_mix must be 3 weights >= 0 (large, small, offset) with a "
                             f"positive sum, got {self.box_error_mix!r}")
        self.box_error_mix = mix
        if int(self.seen_pixels) < 1:
            raise ValueError(f"NoiseModel.seen_pixels must be >= 1, got {self.seen_pixels}")
        if not isinstance(self.calibration, dict):
            raise ValueError(f"NoiseModel.calibration must be a dict, got {type(self.calibration).__name__}")
        return self

    def __post_init__(self):
        self.validate()

    # -- conversions ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = asdict(self)
        d["box_error_mix"] = list(self.box_error_mix)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> NoiseModel:
        """From :meth:`to_dict`'s output (absent keys take the defaults); unknown keys are refused by name."""
        if not isinstance(d, dict):
            raise ValueError(f"a noise model must be a dict, got {type(d).__name__}")
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"unknown NoiseModel field(s) {bad}; known: {sorted(names)}")
        d = dict(d)
        if "box_error_mix" in d:
            d["box_error_mix"] = tuple(d["box_error_mix"])
        return cls(**d)

    @classmethod
    def coerce(cls, value) -> NoiseModel:
        """A :class:`NoiseModel` from what ``EnvConfig.graph_noise`` accepts: None (the defaults), a
        NoiseModel, its dict, a path to a ``dsg bench`` ``results.json`` (method ``dsg``), or
        ``{"results": PATH, "method": M, "scale": K}`` (calibrated, then :meth:`scaled`); a path may
        also be a noise model saved by :meth:`save` (see :meth:`load`)."""
        if value is None:
            return cls()
        if isinstance(value, NoiseModel):
            return value.validate()
        if isinstance(value, (str, os.PathLike)):
            return cls.load(value)
        if isinstance(value, dict) and "results" in value:
            extra = sorted(set(value) - {"results", "method", "scale"})
            if extra:
                raise ValueError(f"graph_noise: unknown key(s) {extra} beside 'results' (method, scale)")
            m = cls.load(value["results"], method=value.get("method", "dsg"))
            return m.scaled(float(value.get("scale", 1.0)))
        if isinstance(value, dict):
            return cls.from_dict(value)
        raise ValueError(f"graph_noise must be None, a NoiseModel, a dict or a results.json path, got "
                         f"{type(value).__name__}")

    def scaled(self, k: float) -> NoiseModel:
        """Every rate times ``k`` (probabilities clipped to 1); ``k = 0``: the oracle (with
        ``track_changes`` kept)."""
        k = float(k)
        if not (math.isfinite(k) and k >= 0):
            raise ValueError(f"noise scale must be a finite number >= 0, got {k}")
        ch = {n: min(1.0, getattr(self, n) * k) for n in _PROBS}
        ch.update({n: getattr(self, n) * k for n in _MEANS})
        return replace(self, **ch, calibration={**self.calibration, "scale": k * self.calibration.get("scale", 1.0)})

    def save(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_dict` as JSON (atomically); :meth:`load` reads it back."""
        from dsg_env.io import write_text_atomic

        return Path(write_text_atomic(path, json.dumps(self.to_dict(), indent=1, default=str) + "\n"))

    @classmethod
    def load(cls, path: str | os.PathLike, method: str = "dsg") -> NoiseModel:
        """A ``dsg bench`` results.json (calibrated from ``method``'s records, :meth:`from_results`) or a
        noise model written by :meth:`save`."""
        p = Path(path)
        if p.is_file():
            try:
                data = json.loads(p.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
                raise ValueError(f"graph noise: {p} is not a JSON file: {e}") from None
            if isinstance(data, dict) and "records" not in data and "miss_rate" in data:
                try:
                    return cls.from_dict(data)
                except (TypeError, ValueError) as e:
                    raise ValueError(f"graph noise: {p}: {e}") from None
        return cls.from_results(p, method=method)

    # -- calibration ---------------------------------------------------------------------------
    @classmethod
    def from_results(cls, path: str | os.PathLike, method: str = "dsg", **overrides) -> NoiseModel:
        """The rates of ``method`` in a ``dsg bench dynthor`` ``results.json`` (summed over its sequences).

        With ``G`` final ground-truth objects, ``TP`` verified matches and the loss attribution's counts:
        miss = (never_created + culled_stable + taken) / G; of the ``K = G - missed`` kept ones,
        label = lost label / K, box error = (box_large + box_small + box_offset) / K (mix = those three);
        duplicate = FP duplicate / K; ghost = residual / missing (micro MRR); spurious = (FP spurious +
        the mislocated / mislabelled FPs beyond the box / label losses that explain them) / G;
        box_jitter: the std whose true positives have the run's mean IoU.

        Raises:
            FileNotFoundError / ValueError: naming the file and what is wrong with it.
        """
        from dsg_env.eval.attribution import FP_CAUSES, LOST_CAUSES

        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"graph noise: {p} is not a file (a `dsg bench dynthor` results.json)")
        try:
            data = json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"graph noise: {p} is not a JSON file: {e}") from None
        recs = data.get("records") if isinstance(data, dict) else None
        if not isinstance(recs, list):
            raise ValueError(f"graph noise: {p} has no 'records' list (not a `dsg bench` results.json)")
        mine = [r for r in recs if isinstance(r, dict) and r.get("method") == method]
        if not mine:
            have = sorted({str(r.get("method")) for r in recs if isinstance(r, dict)})
            raise ValueError(f"graph noise: {p} has no records of method {method!r}; it has {have}")
        lost = dict.fromkeys(LOST_CAUSES, 0)
        fp = dict.fromkeys(FP_CAUSES, 0)
        tot = {"tp": 0, "n_pred": 0, "n_gt": 0, "n_missing": 0, "n_residual": 0}
        ious = []
        for r in mine:
            n = r.get("nodes")
            a = n.get("attribution") if isinstance(n, dict) else None
            if not isinstance(a, dict):
                raise ValueError(f"graph noise: {p}: record {r.get('sequence')!r} of {method} has no node "
                                 "attribution (rerun `dsg bench dynthor` with this version)")
            for k in tot:
                tot[k] += int(n.get(k, 0))
            for k in LOST_CAUSES:
                lost[k] += int(a["lost"].get(k, 0))
            for k in FP_CAUSES:
                fp[k] += int(a["fp"].get(k, 0))
            ious += [float(m["iou"]) for m in n.get("matches", []) if "iou" in m]
        if tot["n_gt"] <= 0:
            raise ValueError(f"graph noise: {p}: method {method} has no ground-truth objects")
        return cls.from_counts(tot, lost, fp, ious, {"results": str(p.resolve()), "method": method,
                                                     "sequences": len(mine), "config": data.get("config")},
                               **overrides)

    @classmethod
    def from_counts(cls, tot: dict, lost: dict, fp: dict, ious, calibration: dict | None = None,
                    ghost: tuple[int, int] | None = None, **overrides) -> NoiseModel:
        """The rates of summed node counts (``tp n_pred n_gt n_missing n_residual``), loss attribution
        counts (``lost``, ``fp``: :mod:`dsg_env.eval.attribution`) and the true positives' IoUs (the rule
        is in :meth:`from_results`); ``ghost``: ``(residual, looked at)`` counts to use for the ghost rate
        instead of ``n_residual / n_missing``."""
        G = int(tot["n_gt"])
        if G <= 0:
            raise ValueError("graph noise: no ground-truth objects to calibrate from")
        missed = lost["never_created"] + lost["culled_stable"] + lost["taken"]
        K = max(1, G - missed)
        box = (lost["box_large"], lost["box_small"], lost["box_offset"])
        spur = fp["spurious"] + max(0, fp["mislocated"] - sum(box)) + max(0, fp["mislabelled"] - lost["label"])
        ious = [float(x) for x in ious]
        jitter = 0.0
        if ious:
            sig, mean_iou = _jitter_iou_table()
            jitter = float(sig[int(np.argmin(np.abs(mean_iou - float(np.mean(ious)))))])
        res, seen = ghost if ghost is not None else (tot["n_residual"], tot["n_missing"])
        kw = {
            "miss_rate": missed / G, "label_rate": lost["label"] / K, "box_error_rate": sum(box) / K,
            "box_error_mix": tuple(float(b) for b in box) if sum(box) else (1.0, 1.0, 1.0),
            "box_jitter": jitter, "duplicate_rate": fp["duplicate"] / K,
            "ghost_rate": res / seen if seen else 0.0, "spurious_rate": spur / G,
            "calibration": {**(calibration or {}), "counts": dict(tot), "lost": dict(lost), "fp": dict(fp),
                            "ghost": [int(res), int(seen)], "mean_tp_iou": float(np.mean(ious)) if ious else None},
        }
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def from_episodes(cls, episodes, calibration: dict | None = None, **overrides) -> NoiseModel:
        """The rates of episode-end graphs against the env's ground truth of then.

        ``episodes``: dicts with ``graph`` (a :class:`SceneGraph`), ``gt`` (the
        :class:`~dsg_env.eval.nodes.GTObject` list of :meth:`DynamicSceneEnv.ground_truth_objects`) and
        optionally ``looked`` (ids of its ``missing`` objects whose old place an agent frame showed):
        then the ghost rate is the share of those still matched (a ghost the agent saw), not the MRR.
        Scored as :meth:`DynamicSceneEnv.graph_accuracy` scores (graph boxes, exact labels).
        """
        from dsg_env.eval.attribution import FP_CAUSES, LOST_CAUSES, attribute_nodes
        from dsg_env.eval.nodes import evaluate_nodes, exact_label_similarity, pred_objects_from_graph

        episodes = list(episodes)
        tot = dict.fromkeys(("tp", "n_pred", "n_gt", "n_missing", "n_residual"), 0)
        lost, fp = dict.fromkeys(LOST_CAUSES, 0), dict.fromkeys(FP_CAUSES, 0)
        ious, res, looked, any_looked = [], 0, 0, False
        for ep in episodes:
            preds = pred_objects_from_graph(ep["graph"])
            m = evaluate_nodes(preds, ep["gt"], label_sim=exact_label_similarity)
            a = attribute_nodes(preds, ep["gt"], m, label_sim=exact_label_similarity)
            for k in tot:
                tot[k] += int(getattr(m, k))
            for k in LOST_CAUSES:
                lost[k] += int(a.lost.get(k, 0))
            for k in FP_CAUSES:
                fp[k] += int(a.fp.get(k, 0))
            ious += [x.iou for x in m.matches]
            if ep.get("looked") is not None:
                any_looked = True
                seen = set(ep["looked"])
                looked += len(seen)
                res += len(seen & {r.gt_id for r in m.residuals})
        return cls.from_counts(tot, lost, fp, ious, {**(calibration or {}), "episodes": len(episodes)},
                               ghost=(res, looked) if any_looked else None, **overrides)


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

    def __init__(self, noise: NoiseModel | dict | str | None = None):
        super().__init__()
        self.noise = NoiseModel.coerce(noise)
        self.rng = np.random.default_rng(0)  # the env replaces it every reset (episode_rng)
        self._prior: dict = {}
        self._seed = 0

    # -- the GraphSource calls -------------------------------------------------------------------
    def start(self, sim, walkthrough_frames) -> None:
        self._prior = {o.object_id: (o.object_type, o.aabb) for o in sim.objects() if not o.structural}
        self._cur_boxes = dict((k, b) for k, (_, b) in self._prior.items())
        self._graph = SceneGraph(name=self.name, meta={"source": self.name})

    def begin_episode(self, sim, moved_ids=()) -> None:
        self._seed = int(self.rng.integers(0, 2**63 - 1))
        self._moved: dict[str, AABB] = {}  # moved id -> its old (walkthrough) box
        self._seen_new: set[str] = set()
        self._seen_old: set[str] = set()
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
        if (self.noise.track_changes and self._moved and self._look(sim, frame)) or self._stale_version(sim):
            self._rebuild()

    # -- internals ---------------------------------------------------------------------------------
    def _objects_now(self, sim) -> None:
        self._sim_objects = [o for o in sim.objects() if not o.structural]
        self._instance = {o.object_id: o.instance_id for o in self._sim_objects}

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
        v = getattr(getattr(sim, "scene", None), "version", None)
        return v is None or v != getattr(self, "_version", None)

    def _draws(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        g = np.random.default_rng([self._seed & 0xFFFFFFFF, self._seed >> 32, zlib.crc32(key.encode())])
        return g.random(_NU), g.standard_normal(_NZ)

    def _look(self, sim, frame: Frame) -> bool:
        """Mark the moved objects' new / old places this frame shows; True when anything changed."""
        changed = False
        if frame.instance is not None and any(m not in self._seen_new for m in self._moved):
            counts = np.bincount(np.asarray(frame.instance).ravel())
            for m in self._moved:
                i = self._instance.get(m)
                if m not in self._seen_new and i is not None and i < len(counts) \
                        and counts[i] >= self.noise.seen_pixels:
                    self._seen_new.add(m)
                    changed = True
        for m, box in self._moved.items():
            if m not in self._seen_old and place_seen(box, frame, self.noise.seen_pixels):
                self._seen_old.add(m)
                changed = True
        return changed

    def _node(self, g: SceneGraph, inst: _Inst, state: str, tag: str) -> bool:
        """Add ``inst`` corrupted by its draws (or nothing when missed); True when it got a node."""
        nm, u, z = self.noise, inst.u, inst.z
        if u[0] < nm.miss_rate:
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
        self._version = getattr(getattr(sim, "scene", None), "version", None)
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
                          "moved" if moved else "object"):
                shown.add(n.id)
        for m in sorted(self._moved):
            u, z = self._draws(m + "#old")
            ghost = bool(u[8] < nm.ghost_rate)
            if ghost or (nm.track_changes and m not in self._seen_old):
                self._node(g, _Inst(f"{m}#old", self._prior[m][0], self._moved[m], u, z), NodeState.STABLE,
                           "ghost" if ghost else "old")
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
