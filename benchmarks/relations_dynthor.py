"""Spatial relations on Dyn-THOR: ground-truth objects vs map objects (issue 7, measurement part).

For every sequence and every stage (0 = before the relocation, 1 = after) the relation stage
(:func:`dsg_env.relations.reason_relations`: candidate pairs -> rule descriptions -> geometric
reasoner) runs twice and is scored with the paper's edge metrics (:func:`dsg_env.eval.edges.evaluate_edges`,
Table III: PE, Evaluable, CM, FM) against that stage's ground-truth graph (``observed_only``, as the
benchmark runner does):

- ``gt``: ground-truth objects, built by :func:`dsg_env.relations.objects.objects_from_simulator`
  from the built-in simulator restored to the stage's layout (stage 1: the recorded relocations are
  re-applied and every box is checked against the annotations), their best views chosen among the
  stage's keyframes. GT objects are matched to themselves (identity); the node evaluation's own
  matching is reported next to it as a sanity check.
- ``map``: the objects of the DSG map (``method="dsg"``, oracle perception, the benchmark runner's
  settings: stride 2, 160x120) after the stage, matched by :func:`dsg_env.eval.nodes.evaluate_nodes`.

Run::

    .venv/bin/python benchmarks/relations_dynthor.py --data /work/bench/data_small --out relations.json

``--overlap-distance / --box-margin / --min-overlap`` change the candidate stage of both sources
(e.g. ``--overlap-distance 1.0 --box-margin 0.5 --min-overlap 1e-6``: every pair whose boxes are
within 1 m, the recall ceiling of the reasoner itself: with the defaults no ``above``/``below``
pair, vertical gap > 4 cm, can become a candidate).

Everything is seeded: a rerun gives the same counts (timings vary).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from dsg_env import __version__  # noqa: E402
from dsg_env.bench.runner import BenchConfig, edge_triples, json_safe  # noqa: E402
from dsg_env.data.dynthor import DynThorDataset, DynThorSequence  # noqa: E402
from dsg_env.eval.edges import evaluate_edges  # noqa: E402
from dsg_env.eval.nodes import PredObject, evaluate_nodes, gt_objects_from_graph, pred_objects_from_graph  # noqa: E402
from dsg_env.graph.state import NodeState  # noqa: E402
from dsg_env.pipeline import DSG, METHODS  # noqa: E402
from dsg_env.relations.candidates import CandidateConfig  # noqa: E402
from dsg_env.relations.describe import RuleDescriber  # noqa: E402
from dsg_env.relations.objects import objects_from_simulator  # noqa: E402
from dsg_env.relations.reason import GeometricReasoner, RelationConfig, reason_relations  # noqa: E402

BOX_TOL = 1e-4  # annotations store boxes rounded to 6 decimals


def stage_simulator(seq: DynThorSequence, stage: int, width: int, height: int):
    """The built-in simulator in the layout of ``stage`` (stage 1: the recorded relocations applied).

    Raises:
        RuntimeError: when a restored object box differs from the sequence's annotation (the layout
            could not be reproduced, so the GT objects would not be the annotated ones).
    """
    from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

    ann = seq.annotations
    sim = BuiltinSimulator(BuiltinConfig(width=width, height=height))
    sim.reset(seq.scene, ann["layout_seed"])
    if stage >= 1:
        sc = sim.scene
        for r in seq.relocations:
            o = sc.get(r["objectId"])
            o.set_pose(o.pos, float(r["newYaw"]))
            o.set_pose(o.pos + (np.asarray(r["newPosition"], np.float64) - o.center()), float(r["newYaw"]))
            o.parent, o.parent_inside = r["toReceptacle"], bool(r["inside"])
        sc.version += 1
    boxes = {o.object_id: o.aabb for o in sim.objects()}
    for g in seq.objects(stage):
        if g.state == NodeState.MISSING:
            continue
        b = boxes.get(g.id)
        if b is None:
            raise RuntimeError(f"{seq.name} stage {stage}: annotated object {g.id} is not in the restored scene")
        err = max(float(np.abs(b.min - g.box.min).max()), float(np.abs(b.max - g.box.max).max()))
        if err > BOX_TOL:
            raise RuntimeError(f"{seq.name} stage {stage}: restored box of {g.id} differs from the annotation "
                               f"by {err:.2e} m")
    return sim


class _FilteredSim:
    """A simulator view whose ``objects()`` keeps only the given ids (the evaluated GT nodes)."""

    def __init__(self, sim, keep: set[str]):
        self._sim, self._keep = sim, keep

    def objects(self):
        return [o for o in self._sim.objects() if o.object_id in self._keep]

    def object_points(self, object_id, n=256, seed=0):
        return self._sim.object_points(object_id, n, seed)


def _row(seq, stage, source, n_objects, report, em, n_matched, t_objects, extra=None) -> dict:
    t = report.timings
    d = {"sequence": seq.name, "stage": stage, "source": source, "objects": n_objects,
         "candidates": report.n_candidates, "relations": report.n_relations, "predicates": dict(report.predicates),
         "nodes_matched": n_matched, "edges": em.to_dict(details=True),
         "timing_s": {"objects": t_objects, "candidates": t["candidates"], "describe": t["describe"],
                      "reason": t["reason"], "relations_total": t["total"], "scene_total": t_objects + t["total"]},
         "reasoner": report.reasoner, "describer": report.describer, "failures": len(report.failures)}
    d.update(extra or {})
    return d


def run_gt(seq: DynThorSequence, stage: int, frames, gt, rcfg: RelationConfig, eval_cfg, width, height) -> dict:
    t0 = time.perf_counter()
    sim = stage_simulator(seq, stage, width, height)
    keep = {n.id for n in gt.nodes() if n.state != NodeState.MISSING}
    objs = objects_from_simulator(_FilteredSim(sim, keep), frames, seed=0)
    t_obj = time.perf_counter() - t0
    rels, rep = reason_relations(objs, GeometricReasoner(), RuleDescriber(), rcfg)
    ids = {o.object_id for o in objs}
    em = evaluate_edges([r.triple() for r in rels], edge_triples(gt), {i: i for i in ids}, eval_cfg)
    # sanity: the node evaluation's own matching of the GT objects (their surface points) to the GT graph
    nm = evaluate_nodes([PredObject(o.object_id, o.label, points=o.points) for o in objs],
                        gt_objects_from_graph(gt), eval_cfg)
    identity = sum(1 for p, g in nm.pred_to_gt.items() if p == g)
    # the geometric reasoner without visual context (no describer): descriptions only touch confidences
    rels_nv, _ = reason_relations(objs, GeometricReasoner(), None, rcfg)
    same = sorted(r.triple() for r in rels) == sorted(r.triple() for r in rels_nv)
    return _row(seq, stage, "gt", len(objs), rep, em, len(ids),
                t_obj, {"eval_nodes_tp": nm.tp, "eval_nodes_identity": identity,
                        "with_view": sum(o.view is not None for o in objs), "novisual_same_edges": same})


def run_map(dsg: DSG, graph, seq: DynThorSequence, stage: int, gt, eval_cfg, t_mapping: float) -> dict:
    rep = dsg.last_relation_report
    keep_flagged = not METHODS[dsg.config.method].remove
    preds = pred_objects_from_graph(graph, points=dsg.points_by_node(), include_missing=keep_flagged)
    nm = evaluate_nodes(preds, gt_objects_from_graph(gt), eval_cfg)
    em = evaluate_edges(edge_triples(graph), edge_triples(gt), nm, eval_cfg)
    return _row(seq, stage, "map", rep.n_objects, rep, em, nm.tp, t_mapping,
                {"map_nodes": len(graph), "eval_nodes": nm.to_dict() if hasattr(nm, "to_dict") else None})


def _fmt(x, nd=2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


COLS = ("sequence", "stage", "source", "objects", "matched", "cands", "PE", "GT edges", "Eval", "CM", "FM",
        "CM/Eval", "FM/Eval", "FM/GT", "t obj s", "t cand s", "t desc s", "t reason s", "t scene s")


def _cells(r: dict) -> list:
    e, t = r["edges"], r["timing_s"]
    return [r["sequence"], r["stage"], r["source"], r["objects"], r["nodes_matched"], r["candidates"], e["pe"],
            e["n_gt"], e["evaluable"], e["coarse"], e["fine"], e["coarse_rate"], e["fine_rate"],
            e["fine"] / e["n_gt"] if e["n_gt"] else math.nan, t["objects"], t["candidates"], t["describe"],
            t["reason"], t["scene_total"]]


def table(rows: list[dict]) -> str:
    out = ["| " + " | ".join(COLS) + " |", "|" + "---|" * len(COLS)]
    for r in rows:
        out.append("| " + " | ".join(_fmt(c, 3 if isinstance(c, float) and c < 1 else 2) for c in _cells(r)) + " |")
    for src in ("gt", "map"):
        rs = [r for r in rows if r["source"] == src]
        if not rs:
            continue
        num = np.array([[float(c) for c in _cells(r)[3:]] for r in rs])
        mean = list(np.nanmean(num, axis=0))
        ev, cm, fm, ngt = (sum(r["edges"][k] for r in rs) for k in ("evaluable", "coarse", "fine", "n_gt"))
        # rates pooled as in Table III: total CM (FM) / total Evaluable
        mean[8], mean[9], mean[10] = cm / ev if ev else math.nan, fm / ev if ev else math.nan, fm / ngt
        out.append("| **mean** | | " + src + " | " + " | ".join(_fmt(float(c), 3 if c < 1 else 2) for c in mean) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/work/bench/data_small", help="Dyn-THOR dataset folder")
    ap.add_argument("--out", required=True, help="JSON results file")
    ap.add_argument("--sequences", default=None, help="comma-separated sequence names (default: all)")
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=120)
    ap.add_argument("--perception", default="oracle")
    ap.add_argument("--seed", type=int, default=0)
    cd = CandidateConfig()
    ap.add_argument("--overlap-distance", type=float, default=cd.overlap_distance,
                    help="candidate point-overlap distance d (m), both sources")
    ap.add_argument("--box-margin", type=float, default=cd.box_margin, help="candidate box margin (m); default d/2")
    ap.add_argument("--min-overlap", type=float, default=cd.min_overlap, help="candidate minimum overlap ratio")
    a = ap.parse_args(argv)
    ccfg = CandidateConfig(overlap_distance=a.overlap_distance, box_margin=a.box_margin, min_overlap=a.min_overlap)

    import torch
    from tqdm.auto import tqdm

    torch.set_num_threads(1)
    torch.manual_seed(a.seed)
    bcfg = BenchConfig(methods=["dsg"], perception=a.perception, novisual=False, stride=a.stride, width=a.width,
                       height=a.height, seed=a.seed).validate()
    ds = DynThorDataset(a.data)
    seqs = list(ds)
    if a.sequences:
        want = a.sequences.split(",")
        seqs = [s for s in seqs if s.name in want]
        if len(seqs) != len(want):
            raise SystemExit(f"error: sequences {sorted(set(want) - {s.name for s in seqs})} not in {a.data}")
    rows, run_info = [], None
    t_all = time.perf_counter()
    bar = tqdm(total=len(seqs) * 2, desc="relations", unit="stage")
    for seq in seqs:
        dcfg = bcfg.dsg_config("dsg")
        dcfg.relations = RelationConfig(candidates=ccfg)
        dsg = DSG(dcfg)
        rcfg = dsg.config.relations
        for k, stage in enumerate(seq.stages):
            bar.set_postfix_str(f"{seq.name} {stage}")
            gt = seq.gt_graph(k, observed_only=bcfg.observed_only)
            frames = list(seq.frames(k, stride=bcfg.stride))
            run = dsg.run_stage(frames)
            rows.append(run_gt(seq, k, frames, gt, rcfg, bcfg.eval, a.width, a.height))
            rows.append(run_map(dsg, run.graph, seq, k, gt, bcfg.eval, run.seconds))
            bar.update(1)
        run_info = dsg.run_info()
    bar.close()
    wall = time.perf_counter() - t_all
    text = table(rows)
    print(text)
    print(f"\nwall {wall:.1f} s; 't obj' = GT: restore layout + sample points + pick views; map: mapping the stage")
    res = {"rows": rows, "table": text, "wall_s": wall, "bench_config": bcfg.to_dict(),
           "relation_config": asdict(RelationConfig(candidates=ccfg)), "run_info": run_info,
           "gt_objects": {"builder": "objects_from_simulator", "spacing": 0.02, "observed_only": bcfg.observed_only},
           "package_version": __version__, "python": platform.python_version(), "torch": torch.__version__,
           "dataset": {"root": str(Path(a.data).resolve()), "sequences": [s.name for s in seqs]}}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(json_safe(res), indent=1, default=str))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
