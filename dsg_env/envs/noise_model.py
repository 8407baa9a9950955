"""The rates of the ``noisy-oracle`` graph source (:class:`NoiseModel`, what each undoes:
:mod:`dsg_env.envs.noisy_graph`): defaults, validation, scaling, files, and the calibration from a
``dsg bench`` ``results.json``, from node counts or from episode-end graphs."""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

__all__ = ["MAX_FRAGMENTS", "NoiseModel"]

_PROBS = ("miss_rate", "label_rate", "box_error_rate", "ghost_rate")
_MEANS = ("duplicate_rate", "spurious_rate", "box_jitter")
MAX_FRAGMENTS = 3  # duplicate fragments per node at most (draws are fixed per instance)
_MISSED = ("never_created", "culled_stable", "taken")  # the lost classes that leave an object without a node


def _jitter_iou_table(n: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Mean IoU of a unit cube and its jittered copy (the rule of ``dsg_env.envs.noisy_graph._jitter``), conditioned on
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
    """Rates of the ``noisy-oracle`` source (what each one undoes: :mod:`dsg_env.envs.noisy_graph`).

    The defaults are the rates measured on the env's own live ``dsg`` graphs at its default settings
    (:func:`agents.evaluate.calibrate_noise`: the planner on ``DSG/MovedObjectSearch-Kitchen-v0``,
    seeds 100-107, each episode-end graph against the ground truth of then; 341 objects, 24 moved;
    ``benchmarks/noisy_oracle_validation.py --calibrate-seeds 100:108``):
    ``noisy-oracle`` is then about as wrong as ``dsg`` in the same env. :meth:`scaled` ``(0)`` is the
    oracle with change tracking; ``NoiseModel.from_results`` reads the rates of a benchmark run.

    Attributes:
        miss_rate: probability that an object instance has no node (while no frame has shown it, when
            ``seen_miss_rate`` is set).
        seen_miss_rate: probability that an object has no node once a walkthrough frame or one of the
            agent's graph-update frames has shown ``seen_pixels`` of it (None: ``miss_rate`` throughout).
            A live map misses what no frame showed well; what the agent walks up to, it maps.
        label_rate: probability that a node carries another category of the room.
        box_error_rate: probability that a node's box is grossly wrong (IoU < 0.3 with the object).
        box_error_mix: relative frequency of ``large`` (x2.5-4 per side), ``small`` (x0.3-0.5) and
            ``offset`` (shifted 0.75-1.25 of its size sideways) box errors.
        box_jitter: std of the centre offset (per axis, times the object's size) and of the
            log-extent of every other box.
        duplicate_rate: mean duplicate fragments per node (Poisson, at most ``MAX_FRAGMENTS``).
        ghost_rate: probability that a moved object's old node stays (MRR).
        spurious_rate: spurious nodes per ground-truth object (Poisson).
        track_changes: know a move only once the agent has seen it (:mod:`dsg_env.envs.noisy_graph`).
        seen_pixels: pixels of an agent frame that show a new place / an old place (the oracle
            detector's ``min_mask_area``, 25).
        calibration: where the rates came from (free-form, recorded with every result).
    """

    # measured (see the class docstring) at 30476c4 (the env's lighter live source): of the 76 objects no
    # frame showed with 25 px all 76 had no node (the oracle detector's minimum mask), of the 254 shown 10
    # (the 2026-12-24 rates, one miss rate for all: miss 0.302, box errors 0.059, duplicates 0.071, ghosts 0.071)
    miss_rate: float = 1.0
    seen_miss_rate: float | None = 0.039
    label_rate: float = 0.0  # oracle perception: no label losses
    box_error_rate: float = 0.078  # 19 of the 244 kept: 1 too large, 17 too small, 1 offset
    box_error_mix: tuple[float, float, float] = (1.0, 17.0, 1.0)
    box_jitter: float = 0.09  # the true positives' mean IoU, 0.641
    duplicate_rate: float = 0.061  # 15 duplicate fragments
    ghost_rate: float = 0.0625  # 1 of the 16 old places the agent looked at kept the old instance
    spurious_rate: float = 0.018  # 4 spurious nodes and 2 mislocated ones no box error explains (of 341 objects)
    track_changes: bool = True
    seen_pixels: int = 25
    calibration: dict = field(default_factory=lambda: {"source": "NoiseModel defaults: the live dsg graphs of "
                                                       "DSG/MovedObjectSearch-Kitchen-v0 seeds 100-107 (planner)"})

    def validate(self) -> NoiseModel:
        for k in _PROBS:
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and 0.0 <= float(v) <= 1.0):
                raise ValueError(f"NoiseModel.{k} must be a probability in [0, 1], got {v!r}")
        v = self.seen_miss_rate
        if v is not None and not (isinstance(v, (int, float)) and 0.0 <= float(v) <= 1.0):
            raise ValueError(f"NoiseModel.seen_miss_rate must be None or a probability in [0, 1], got {v!r}")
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
        if self.seen_miss_rate is not None:
            ch["seen_miss_rate"] = min(1.0, self.seen_miss_rate * k)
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
                    ghost: tuple[int, int] | None = None, seen: tuple[int, int, int, int] | None = None,
                    **overrides) -> NoiseModel:
        """The rates of summed node counts (``tp n_pred n_gt n_missing n_residual``), loss attribution
        counts (``lost``, ``fp``: :mod:`dsg_env.eval.attribution`) and the true positives' IoUs (the rule
        is in :meth:`from_results`); ``ghost``: ``(residual, looked at)`` counts to use for the ghost rate
        instead of ``n_residual / n_missing``; ``seen``: ``(missed, objects)`` among the objects no frame
        showed, then among those one did: ``miss_rate`` and ``seen_miss_rate`` from them."""
        G = int(tot["n_gt"])
        if G <= 0:
            raise ValueError("graph noise: no ground-truth objects to calibrate from")
        missed = sum(lost[c] for c in _MISSED)
        K = max(1, G - missed)
        box = (lost["box_large"], lost["box_small"], lost["box_offset"])
        spur = fp["spurious"] + max(0, fp["mislocated"] - sum(box)) + max(0, fp["mislabelled"] - lost["label"])
        ious = [float(x) for x in ious]
        jitter = 0.0
        if ious:
            sig, mean_iou = _jitter_iou_table()
            jitter = float(sig[int(np.argmin(np.abs(mean_iou - float(np.mean(ious)))))])
        res, looked = ghost if ghost is not None else (tot["n_residual"], tot["n_missing"])
        miss, seen_miss = missed / G, None
        if seen is not None:
            m_out, n_out, m_in, n_in = (int(x) for x in seen)
            miss = m_out / n_out if n_out else miss
            seen_miss = m_in / n_in if n_in else None
        kw = {
            "miss_rate": miss, "seen_miss_rate": seen_miss, "label_rate": lost["label"] / K,
            "box_error_rate": sum(box) / K,
            "box_error_mix": tuple(float(b) for b in box) if sum(box) else (1.0, 1.0, 1.0),
            "box_jitter": jitter, "duplicate_rate": fp["duplicate"] / K,
            "ghost_rate": res / looked if looked else 0.0, "spurious_rate": spur / G,
            "calibration": {**(calibration or {}), "counts": dict(tot), "lost": dict(lost), "fp": dict(fp),
                            "ghost": [int(res), int(looked)], "mean_tp_iou": float(np.mean(ious)) if ious else None,
                            **({"seen": [int(x) for x in seen]} if seen is not None else {})},
        }
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def from_episodes(cls, episodes, calibration: dict | None = None, **overrides) -> NoiseModel:
        """The rates of episode-end graphs against the env's ground truth of then.

        ``episodes``: dicts with ``graph`` (a :class:`SceneGraph`), ``gt`` (the
        :class:`~dsg_env.eval.nodes.GTObject` list of :meth:`DynamicSceneEnv.ground_truth_objects`) and
        optionally ``looked`` (ids of its ``missing`` objects whose old place an agent frame showed):
        then the ghost rate is the share of those still matched (a ghost the agent saw), not the MRR;
        and ``seen`` (ids of the final objects a frame showed, ``seen_pixels`` of them): then the
        misses are counted apart for those (``seen_miss_rate``) and the others (``miss_rate``), leaving
        out the ids in ``skip`` (moved objects no frame showed at their new place).
        Scored as :meth:`DynamicSceneEnv.graph_accuracy` scores (graph boxes, exact labels).
        """
        from dsg_env.eval.attribution import FP_CAUSES, LOST_CAUSES, attribute_nodes
        from dsg_env.eval.nodes import evaluate_nodes, exact_label_similarity, pred_objects_from_graph
        from dsg_env.graph.state import NodeState

        episodes = list(episodes)
        tot = dict.fromkeys(("tp", "n_pred", "n_gt", "n_missing", "n_residual"), 0)
        lost, fp = dict.fromkeys(LOST_CAUSES, 0), dict.fromkeys(FP_CAUSES, 0)
        ious, res, looked, any_looked = [], 0, 0, False
        seen_counts, any_seen = [0, 0, 0, 0], False  # missed / objects: not shown, shown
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
            if ep.get("seen") is not None:
                any_seen = True
                shown, skip = set(ep["seen"]), set(ep.get("skip", ()))
                missed = {str(i) for c in _MISSED for i in a.lost_ids.get(c, ())}
                for g in ep["gt"]:
                    if g.state == NodeState.MISSING or g.id in skip:
                        continue
                    j = 2 if g.id in shown else 0
                    seen_counts[j] += g.id in missed
                    seen_counts[j + 1] += 1
        return cls.from_counts(tot, lost, fp, ious, {**(calibration or {}), "episodes": len(episodes)},
                               ghost=(res, looked) if any_looked else None,
                               seen=tuple(seen_counts) if any_seen else None, **overrides)
