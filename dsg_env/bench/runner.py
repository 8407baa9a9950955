"""The Dyn-THOR benchmark runner: every method on every sequence, evaluated, cached, resumable.

One task = one (sequence, method): stage 1 then stage 2 on the same map (``DSG.begin_stage()``
between them), then the final scene graph is evaluated against the last stage's ground truth:
node P/R/F1/MRR (:mod:`dsg_env.eval.nodes`) and edge PE/Eval/CM/FM (:mod:`dsg_env.eval.edges`).
For ``dsg`` the relations are reasoned a second time without visual context on the same map: the
paper's Table III row "Ours w/o Visual Context" (method key ``dsg-novisual``), so the ablation
differs from the full method in nothing but the descriptions.

Ground truth is the sequence's last-stage graph restricted to objects seen in at least one keyframe
of the stage (``observed_only``): a method cannot map what the camera never saw.

Each finished task is written atomically to ``OUT/cache/<sequence>/<method>.json`` together with the
hash of the configuration that produced it and the content identity of the sequence it ran on (the
digest of its ``done.json`` file index, :attr:`DynThorSequence.digest`); a rerun with the same
configuration on the same data skips it, so an interrupted run resumes where it stopped, while a
regenerated dataset with the same sequence names is run again. Tasks run in this process, in
``--workers`` processes, or on a Ray cluster (``executor="ray"``, the ``distributed`` extra).

This module sits above :mod:`dsg_env.pipeline` (it drives ``DSG``), which is why it is not in
``eval/``: ``eval/`` holds the metrics, below the pipeline.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field
from pathlib import Path

from dsg_env import __version__
from dsg_env import config as _config
from dsg_env.bench.ceiling import CEILING_METHODS, ORACLE_MAP, oracle_map
from dsg_env.bench.workers import (
    default_workers,
    load_average,
    process_pool,
    run_ray,
    ticks,
    usable_cores,
    worker_threads,
)
from dsg_env.data.dynthor import DynThorDataset, DynThorSequence
from dsg_env.data.io import read_json, write_json_atomic
from dsg_env.eval.attribution import attribute_nodes
from dsg_env.eval.config import EvalConfig
from dsg_env.eval.edges import evaluate_edges
from dsg_env.eval.nodes import evaluate_nodes, gt_objects_from_graph, pred_objects_from_graph
from dsg_env.graph.state import NodeState
from dsg_env.perception import make_detector
from dsg_env.pipeline import DSG, METHODS, DSGConfig

__all__ = ["ALL_METHODS", "BenchConfig", "edge_triples", "estimate_seconds", "evaluate_graph", "json_safe",
           "load_cached", "NOVISUAL", "REFERENCE_S_PER_KEYFRAME", "relocation_audit", "run_benchmark",
           "run_ceiling", "run_task", "task_keyframes", "task_summary"]

#: The paper's five rows, then the ``oracle-map`` ceiling (an upper bound printed beside them).
ALL_METHODS: tuple[str, ...] = ("conceptgraphs", "dynamicgsg", "dsg-noremove", "dsg-single", "dsg", ORACLE_MAP)
NOVISUAL = "dsg-novisual"


@dataclass
class BenchConfig:
    """What a benchmark run does; recorded in ``results.json`` and hashed for the cache.

    Attributes:
        methods: method names of :data:`dsg_env.pipeline.METHODS`.
        perception: ``oracle`` | ``oracle-noisy`` | ``foundation`` (every method gets the same).
        novisual: also score ``dsg`` relations without visual context (Table III's ablation row).
        stride: use every ``stride``-th keyframe of each stage.
        width, height: mapping resolution (the CPU default 160x120).
        map_iterations: optimisation iterations per keyframe (None: the map's default).
        observed_only: ground truth restricted to objects seen in the stage.
        sequences: sequence names to run (None: all of the dataset / split).
        split: ``train`` | ``test`` | None (all).
        seed: seed of every random choice (perception noise, the map).
        eval: thresholds of the metrics (the paper's defaults).
        overrides: ``dotted.path=VALUE`` assignments to every method's ``DSGConfig``, applied last
            (:func:`dsg_env.config.override`; the CLI's ``--set``).
    """

    methods: list[str] = field(default_factory=lambda: list(ALL_METHODS))
    perception: str = "oracle"
    novisual: bool = True
    stride: int = 1
    width: int = 160
    height: int = 120
    map_iterations: int | None = None
    observed_only: bool = True
    sequences: list[str] | None = None
    split: str | None = None
    seed: int = 0
    eval: EvalConfig = field(default_factory=EvalConfig)
    overrides: list[str] = field(default_factory=list)

    def validate(self) -> BenchConfig:
        unknown = [m for m in self.methods if m not in METHODS and m not in CEILING_METHODS]
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; choose from {sorted(METHODS) + list(CEILING_METHODS)}")
        if not self.methods:
            raise ValueError("no methods to run")
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        if self.map_iterations is not None and int(self.map_iterations) < 0:
            raise ValueError(f"map iterations per keyframe (--iterations) must be >= 0, got {self.map_iterations}")
        if any(str(a).partition("=")[0].strip() == "method" for a in self.overrides):
            raise ValueError("--set method=...: the benchmark sets each task's method; choose them with --methods")
        for m in self.methods:  # a bad assignment names its field here, before any task runs
            if m in METHODS:
                self.dsg_config(m)
        return self

    def to_dict(self) -> dict:
        return _config.to_dict(self)

    def dsg_config(self, method: str) -> DSGConfig:
        cfg = DSGConfig(method=method, perception=self.perception, seed=self.seed)
        cfg.map.width, cfg.map.height = self.width, self.height
        if self.map_iterations is not None:
            cfg.map.optim.iterations = int(self.map_iterations)
        return _config.override(cfg, self.overrides) if self.overrides else cfg

    def task_hash(self, method: str) -> str:
        """Hash of everything that determines one task's result (not the method list or the workers)."""
        d = self.to_dict()
        for k in ("methods", "sequences", "split", "overrides"):  # overrides: their effect is in d["dsg"]
            d.pop(k)
        # with the seeds each consumer draws from; the ceiling runs on the dsg method's perception and map settings
        d["dsg"] = self.dsg_config("dsg" if method in CEILING_METHODS else method).resolved().to_dict()
        d["method"] = method
        d["version"] = __version__
        return hashlib.sha1(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def edge_triples(graph) -> list[tuple[str, str, str]]:
    return [tuple(t) for t in graph.edges()]


def evaluate_graph(pred_graph, points: dict, seq: DynThorSequence, cfg: BenchConfig,
                   culled_ids: Sequence[str] = ()) -> tuple[dict, dict, object]:
    """Node and edge metrics of one final scene graph against the sequence's last stage; the node dict
    carries the loss attribution (:mod:`dsg_env.eval.attribution`) under ``"attribution"``."""
    gt = seq.gt_graph(-1, observed_only=cfg.observed_only)
    # a method that culls nothing keeps the objects it flagged Missing in its map: they count as predictions
    method = pred_graph.meta.get("method", "dsg")
    keep_flagged = method in METHODS and not METHODS[method].remove
    preds = pred_objects_from_graph(pred_graph, points=points, include_missing=keep_flagged)
    gts = gt_objects_from_graph(gt)
    nm = evaluate_nodes(preds, gts, cfg.eval)
    em = evaluate_edges(edge_triples(pred_graph), edge_triples(gt), nm, cfg.eval)
    nodes = nm.to_dict()
    nodes["attribution"] = attribute_nodes(preds, gts, nm, cfg.eval, culled_ids=culled_ids).to_dict()
    return nodes, em.to_dict(), nm


def run_ceiling(seq_root: str, method: str, cfg: BenchConfig) -> dict:
    """The ``oracle-map`` ceiling on one sequence (:mod:`dsg_env.bench.ceiling`), scored like a method."""
    from dsg_env.relations.config import make_describer, make_reasoner
    from dsg_env.relations.objects import RelationObject
    from dsg_env.relations.reason import reason_relations

    seq = DynThorSequence(seq_root)
    dcfg = cfg.dsg_config("dsg").resolved()  # the seeds and settings dsg's own task runs with
    t0 = time.perf_counter()
    graph, points, n = oracle_map(seq, dcfg.perception.kind, cfg.stride, cfg.width, cfg.height,
                                  detector=make_detector(dcfg.perception), map_config=dcfg.map)
    t_map = time.perf_counter() - t0
    # the methods' reasoner (default: geometric) on perfect nodes: Table III's ceiling
    objs = [RelationObject(nd.id, nd.label, points[nd.id], nd.box, None) for nd in graph.nodes()]
    rels, report = reason_relations(objs, make_reasoner(dcfg.reasoner), make_describer(dcfg.describer),
                                    dcfg.relations)
    for r in rels:
        graph.add_edge(r.subject, r.predicate, r.object, confidence=r.confidence, source=r.source)
    nodes, edges, _ = evaluate_graph(graph, points, seq, cfg)
    return {"sequence": seq.name, "kind": seq.kind, "scene": seq.scene, "method": method,
            "nodes": nodes, "edges": edges, "changes": {"removed": [], "checks": {}, "audit": None},
            "timing": {"mapping_s": t_map, "relations_s": time.perf_counter() - t0 - t_map, "stages": [],
                       "keyframes": n, "per_keyframe_s": t_map / max(1, n), "components_s": {}},
            "relations": {"n_candidates": report.n_candidates, "n_relations": report.n_relations,
                          "predicates": dict(report.predicates)},
            "run_info": {"package_version": __version__, "method": method, "config": dcfg.resolved().record(),
                         "perception": dcfg.perception.kind, "rasterizer_backend": None,
                         "reasoner": dcfg.reasoner.kind, "describer": dcfg.describer.kind},
            "graph": graph.to_json()}


def run_task(seq_root: str, method: str, cfg: BenchConfig,
             on_keyframe: Callable[[], None] | None = None) -> dict:
    """Run one method on one sequence (both stages) and evaluate it; returns the task record.

    ``on_keyframe`` is called after every keyframe (the runner's progress bar).
    """
    worker_threads()
    if method in CEILING_METHODS:
        rec = run_ceiling(seq_root, method, cfg)
        if on_keyframe is not None:
            for _ in range(rec["timing"].get("keyframes") or 0):
                on_keyframe()
        return rec
    seq = DynThorSequence(seq_root)
    dsg = DSG(cfg.dsg_config(method))
    t0 = time.perf_counter()
    per_stage = []
    for stage in seq.stages:
        tick = None if on_keyframe is None else (lambda f, rep: on_keyframe())
        run = dsg.run_stage(seq.frames(stage, stride=cfg.stride), graph=False, on_update=tick)  # graph once, at the end
        per_stage.append({"stage": stage, "keyframes": run.keyframes, "seconds": run.seconds})
    t_map = time.perf_counter() - t0
    graph = dsg.scene_graph(relations=True)
    rel_report = dsg.last_relation_report
    t_rel = time.perf_counter() - t0 - t_map
    points = dsg.points_by_node()
    audit = relocation_audit(dsg, seq)
    nodes, edges, nm = evaluate_graph(graph, points, seq, cfg,
                                      culled_ids=(audit or {}).get("stable_culled_ids", ()))
    record = {
        "sequence": seq.name, "kind": seq.kind, "scene": seq.scene, "method": method,
        "nodes": nodes, "edges": edges,
        "changes": {**_change_summary(dsg), "audit": audit},
        "timing": {"mapping_s": t_map, "relations_s": t_rel, "stages": per_stage,
                   "keyframes": sum(s["keyframes"] for s in per_stage),
                   "per_keyframe_s": t_map / max(1, sum(s["keyframes"] for s in per_stage)),
                   "components_s": dict(dsg.timings)},
        "relations": {"n_candidates": rel_report.n_candidates, "n_relations": rel_report.n_relations,
                      "predicates": dict(rel_report.predicates)} if rel_report else None,
        "run_info": dsg.run_info(),
        "graph": graph.to_json(),
    }
    if method == "dsg" and cfg.novisual:
        dsg.config.visual_context = False
        g2 = dsg.scene_graph(relations=True)
        _, edges2, _ = evaluate_graph(g2, points, seq, cfg, culled_ids=(audit or {}).get("stable_culled_ids", ()))
        record["edges_novisual"] = edges2
        record["graph_novisual"] = g2.to_json()
    return record


def relocation_audit(dsg: DSG, seq: DynThorSequence) -> dict | None:
    """Which map objects change detection culled, traced to ground truth through the detections' source ids.

    A stage-1 map object belongs to the ground-truth object that most of its detections came from
    (oracle perception records the instance id; a detector without source ids gives ``None``).
    ``relocated_mapped``: relocated objects with an old (stage-1) map instance; ``relocated_culled``:
    those with an old instance removed (or flagged Missing by a method that removes nothing).
    ``stable_culled``: unmoved objects with a stage-1 instance culled; ``stable_lost``: unmoved objects
    left with no map object at all because of it (over-segmented fragments culled while the object
    survives count only in ``stable_culled``). An instance removed while stage 1 itself was mapped (a
    fragment whose Gaussians were all pruned before any relocation: 26 of them on the full test split,
    in every method, ConceptGraphs included) is neither mapped nor culled here: no change had happened.
    """
    inst = seq.instance_ids

    def owner(source_ids) -> str | None:
        if not source_ids:
            return None
        sid = max(source_ids.items(), key=lambda kv: kv[1])[0]
        if isinstance(sid, str) and not sid.lstrip("-").isdigit():
            return sid  # the oracle records objectIds
        return inst.get(int(sid))

    moved = {r["objectId"] for r in seq.relocations}
    old: dict[str, list[bool]] = {}  # gt id -> culled flag of each stage-1 instance
    kept_any: set[str] = set()
    for o in dsg.map.objects_by_id.values():
        g = owner(dict(o.source_ids))
        if g is None:
            continue
        kept_any.add(g)
        if o.stage_created == 0:
            old.setdefault(g, []).append(o.state == NodeState.MISSING)
    for r in dsg.map.removed:
        g = owner(r.get("source_ids"))
        if g is not None and r.get("stage_created", 0) == 0 and r.get("stage", 1) != 0:
            old.setdefault(g, []).append(True)
    if not old:
        return None
    culled = {g for g, flags in old.items() if any(flags)}
    return {"relocated": len(moved), "relocated_mapped": len(moved & set(old)),
            "relocated_culled": len(moved & culled), "stable_mapped": len(set(old) - moved),
            "stable_culled": len(culled - moved),
            "stable_lost": len({g for g in culled - moved if g not in kept_any}),
            "stable_culled_ids": sorted(culled - moved)}


def _change_summary(dsg: DSG) -> dict:
    """Removed objects and per-keyframe change-check counts of the run."""
    checks: dict[str, int] = {}
    for r in dsg.reports:
        if r.change is None:
            continue
        for c in r.change.checks.values():
            key = c.state or "skipped"
            checks[key] = checks.get(key, 0) + 1
        checks["optimal_view"] = checks.get("optimal_view", 0) + len(r.change.optimal)
    return {"removed": [{k: v for k, v in r.items() if k != "box"} for r in dsg.map.removed], "checks": checks}


# ------------------------------------------------------------------------------------------------
def _cache_path(out: Path, seq_name: str, method: str) -> Path:
    return out / "cache" / seq_name / f"{method}.json"


def load_cached(out: Path, seq: DynThorSequence, method: str, cfg: BenchConfig) -> dict | None:
    """The cached record of a task when the same configuration produced it on the same data, else None.

    The data is identified by its content (``seq.digest``), not its name: a regenerated dataset with
    the same sequence names misses the cache. An entry that is corrupt, not a record (``[]``,
    ``null``) or lacks the metrics is recomputed, never trusted.
    """
    p = _cache_path(out, seq.name, method)
    if not p.exists():
        return None
    try:
        rec = read_json(p, "cached benchmark result")
    except Exception:
        return None
    if not (isinstance(rec, dict) and isinstance(rec.get("nodes"), dict) and isinstance(rec.get("edges"), dict)
            and rec.get("sequence") == seq.name and rec.get("method") == method):
        return None
    ok = rec.get("config_hash") == cfg.task_hash(method) and rec.get("data_digest") == seq.digest
    return rec if ok else None


def json_safe(x):
    """``x`` with NaN / inf floats as None (JSON has no NaN: a rate over an empty set is null)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def _worker(args):
    seq_root, method, cfg = args
    q = ticks()
    return run_task(seq_root, method, cfg, on_keyframe=None if q is None else (lambda: q.put(1)))


#: Seconds per keyframe of one single-threaded worker at 160x120 (the default: two workers on two cores),
#: the runner's timing table of the full test split (`dsg data dynthor --preset full`, 20 sequences,
#: `dsg bench dynthor --stride 2`, 1600 keyframes a method, 2026-12-25 at 8fb1dc8, load average 3.3: 2958 s
#: wall, against the 115 min the table before (2026-12-16, the small split) estimated; this one gives 46 min).
#: The estimate printed before a run scales them by the pixels, and prefers the times of tasks cached in the
#: same output folder.
REFERENCE_S_PER_KEYFRAME: dict[str, float] = {
    "dsg": 0.71, "dsg-single": 0.52, "dsg-noremove": 1.01, "dynamicgsg": 0.55, "conceptgraphs": 0.64,
    ORACLE_MAP: 0.05,
}


def task_keyframes(seq: DynThorSequence, cfg: BenchConfig) -> int:
    """Keyframes one task maps (every stage, with the stride)."""
    return sum(-(-seq.num_keyframes(st) // cfg.stride) for st in seq.stages)


def estimate_seconds(tasks: Sequence[tuple[DynThorSequence, str]], cfg: BenchConfig, workers: int,
                     measured: dict[str, float] | None = None) -> float:
    """Wall-time estimate of ``tasks`` on ``workers`` processes: keyframes x seconds per keyframe / workers.

    ``measured``: seconds per keyframe by method (e.g. from cached tasks), used before the reference table.
    """
    scale = cfg.width * cfg.height / (160 * 120)
    total = 0.0
    for seq, m in tasks:
        ref = REFERENCE_S_PER_KEYFRAME.get(m, max(REFERENCE_S_PER_KEYFRAME.values())) * scale
        total += task_keyframes(seq, cfg) * (measured or {}).get(m, ref)
    return total / max(1, min(workers, len(tasks)))


def task_summary(rec: dict) -> str:
    """The one line logged when a task finishes."""
    n, t = rec.get("nodes") or {}, rec.get("timing") or {}

    def pct(x):
        return "n/a" if x is None else f"{100 * x:.1f}"

    return (f"{rec['sequence']} {rec['method']}: {t.get('keyframes', '?')} keyframes in "
            f"{t.get('mapping_s', float('nan')):.0f} s ({t.get('per_keyframe_s', float('nan')):.2f} s/kf), "
            f"nodes P {pct(n.get('precision'))} R {pct(n.get('recall'))} F1 {pct(n.get('f1'))} "
            f"MRR {pct(n.get('mrr'))} (Missing Residual Rate, lower is better)")


def run_benchmark(
    data: str | os.PathLike,
    out: str | os.PathLike,
    config: BenchConfig | None = None,
    workers: int | None = None,
    executor: str = "local",
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run (or resume) every task; returns ``{"records": [...], "config": ..., ...}``.

    Args:
        data: a Dyn-THOR dataset folder (``manifest.json`` + sequences).
        out: results folder (the cache lives in ``out/cache``).
        config: what to run; :class:`BenchConfig` defaults when None.
        workers: processes on this machine (``executor="local"``) or concurrent Ray tasks; None:
            :func:`default_workers` (one single-threaded process per usable core).
        executor: ``"local"`` or ``"ray"``.
        progress: a progress bar over keyframes, with its ETA.
        log: receives the estimate before the run and one line per finished task.
    """
    cfg = (config or BenchConfig()).validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = DynThorDataset(data)
    seqs = ds.split(cfg.split) if cfg.split else list(ds)
    if cfg.sequences:
        names = set(cfg.sequences)
        missing = names - {s.name for s in seqs}
        if missing:
            raise ValueError(f"sequences not in {data}: {sorted(missing)}")
        seqs = [s for s in seqs if s.name in names]
    if not seqs:
        raise ValueError(f"no sequences to run in {data} (split={cfg.split!r})")
    tasks, records, todo = [], [], []
    for s in seqs:
        for m in cfg.methods:
            rec = load_cached(out, s, m, cfg)
            if rec is None:
                tasks.append((str(s.root), m, cfg))
                todo.append((s, m))
            else:
                records.append(rec)
    if workers is None:
        workers = default_workers(len(tasks)) if executor == "local" else usable_cores()
    say = log or (lambda s: None)
    n_kf = sum(task_keyframes(s, cfg) for s, _ in todo)
    measured: dict[str, list[float]] = {}
    for r in records:
        t = (r.get("timing") or {}).get("per_keyframe_s")
        if t:
            measured.setdefault(r["method"], []).append(float(t))
    eta = estimate_seconds(todo, cfg, workers, {m: sum(v) / len(v) for m, v in measured.items()})
    say(f"{len(records)} cached, {len(tasks)} to run ({len(seqs)} sequences x {len(cfg.methods)} methods): "
        f"{n_kf} keyframes on {min(workers, max(1, len(tasks)))} worker(s), estimated "
        f"{f'{eta / 60:.0f} min' if eta >= 120 else f'{eta:.0f} s'} "
        f"(load average {load_average() or 0:.1f})")

    digests = {s.name: s.digest for s in seqs}
    loads = [x for x in (load_average(),) if x is not None]

    def done(rec):
        rec = json_safe(rec)
        rec["config_hash"] = cfg.task_hash(rec["method"])
        rec["data_digest"] = digests[rec["sequence"]]
        write_json_atomic(_cache_path(out, rec["sequence"], rec["method"]), rec)
        records.append(rec)
        loads.extend(x for x in (load_average(),) if x is not None)
        say(task_summary(rec))

    bar = None
    if progress and tasks:
        from tqdm.auto import tqdm

        # one bar over every keyframe of the run, so its ETA is the run's; no bar in a log file
        bar = tqdm(total=n_kf, desc="benchmark", unit="kf", disable=None)

    def tick(n: int = 1) -> None:
        if bar is not None:
            bar.update(n)

    t0 = time.perf_counter()
    if executor == "ray":
        for rec in run_ray(tasks, workers, _worker):
            done(rec)
            tick((rec.get("timing") or {}).get("keyframes") or 0)
    elif executor != "local":
        raise ValueError(f"unknown executor {executor!r} (local | ray)")
    elif workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            if bar is not None:
                bar.set_postfix_str(f"{Path(t[0]).name} {t[1]}")
            done(run_task(*t, on_keyframe=tick))
    else:
        # one thread per worker: processes x threads never exceed the cores (no oversubscription)
        os.environ["DSG_BENCH_THREADS"] = str(max(1, usable_cores() // workers))
        # the keyframe queue needs a manager process: started only when a bar reads it
        manager = multiprocessing.get_context("spawn").Manager() if bar is not None else contextlib.nullcontext()
        with manager:
            queue = manager.Queue() if bar is not None else None
            with process_pool(workers, queue) as pool:
                pending = {pool.submit(_worker, t) for t in tasks}
                while pending:
                    finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                    while queue is not None and not queue.empty():
                        queue.get_nowait()
                        tick()
                    for fu in finished:
                        done(fu.result())
    if bar is not None:
        bar.close()
    order = {(s.name, m): i for i, (s, m) in enumerate((s, m) for s in seqs for m in cfg.methods)}
    records.sort(key=lambda r: order.get((r["sequence"], r["method"]), 1 << 30))
    # the config with the full DSG tree each method ran (seeds and the method's overrides applied)
    full = {**cfg.to_dict(), "dsg": {m: cfg.dsg_config(m).resolved().record() for m in cfg.methods if m in METHODS}}
    return {"config": full, "records": records, "wall_s": time.perf_counter() - t0,
            "workers": workers, "executor": executor,
            "load_average": {"start": loads[0], "max": max(loads), "end": loads[-1]} if loads else None,
            "dataset": {"root": str(Path(data).resolve()), "manifest": ds.manifest if hasattr(ds, "manifest") else None},
            "package_version": __version__}
