"""Timing of candidate generation + geometric reasoning on random furnished rooms.

Run: ``python benchmarks/relations_candidates.py [--objects 30 100] [--points 500] [--repeats 5]``.

Prints one row per scene size: candidate pairs, relations, the median time of the candidate stage
and of the geometric reasoner, and, as the reference measured in the same run, the naive approach
the IoU pre-filter avoids: the FAISS overlap ratio of every pair of objects.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from dsg_env.geometry import box_iou_matrix
from dsg_env.relations.candidates import CandidateConfig, overlap_ratio
from dsg_env.relations.reason import GeometricReasoner, RelationConfig, reason_relations
from dsg_env.relations.synthetic import random_scene


def _all_pairs_overlap(objects, cfg: CandidateConfig) -> int:
    """Reference: the overlap ratio of every pair (no box pre-filter, no cuts); returns passing pairs."""
    import faiss

    prev = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        idx = []
        for o in objects:
            ix = faiss.IndexFlatL2(3)
            ix.add(np.ascontiguousarray(o.points, dtype=np.float32))
            idx.append(ix)
        n = 0
        for i in range(len(objects)):
            for j in range(i + 1, len(objects)):
                s, b = (i, j) if objects[i].box.volume <= objects[j].box.volume else (j, i)
                if overlap_ratio(objects[s].points, None, cfg.overlap_distance, idx[b]) >= cfg.min_overlap:
                    n += 1
        return n
    finally:
        faiss.omp_set_num_threads(prev)


def run(sizes=(30, 100), points=500, repeats=5, seed=0) -> list[dict]:
    """Measure each scene size; returns the rows that :func:`main` prints."""
    rows = []
    cfg = RelationConfig()
    for n in sizes:
        objs = random_scene(n, points, seed=seed)
        m = cfg.candidates.margin
        mins = np.stack([o.box.min for o in objs]) - m
        maxs = np.stack([o.box.max for o in objs]) + m
        n_iou = int(np.triu(box_iou_matrix(mins, maxs, mins, maxs) > 0, 1).sum())
        reason_relations(objs, GeometricReasoner(), None, cfg)  # warm-up (imports, FAISS init)
        cand, reas, tot = [], [], []
        for _ in range(repeats):
            rels, rep = reason_relations(objs, GeometricReasoner(), None, cfg)
            cand.append(rep.timings["candidates"])
            reas.append(rep.timings["reason"])
            tot.append(rep.timings["total"])
        ref = []
        n_ref = 0
        for _ in range(max(1, repeats // 2)):
            t0 = time.perf_counter()
            n_ref = _all_pairs_overlap(objs, cfg.candidates)
            ref.append(time.perf_counter() - t0)
        rows.append({
            "objects": n, "points": points, "pairs": n * (n - 1) // 2, "iou>0": n_iou,
            "candidates": rep.n_candidates, "relations": rep.n_relations, "ref_candidates": n_ref,
            "cand_ms": 1e3 * statistics.median(cand), "reason_ms": 1e3 * statistics.median(reas),
            "total_ms": 1e3 * statistics.median(tot), "ref_ms": 1e3 * statistics.median(ref),
        })
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, nargs="+", default=[30, 100])
    ap.add_argument("--points", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    rows = run(a.objects, a.points, a.repeats, a.seed)
    head = (f"{'objects':>7} {'points':>6} {'pairs':>6} {'iou>0':>6} {'cands':>6} {'rels':>5} "
            f"{'cand ms':>8} {'reason ms':>9} {'total ms':>9} {'all-pairs ms':>12} {'speed-up':>8}")
    print(head)
    for r in rows:
        print(f"{r['objects']:>7} {r['points']:>6} {r['pairs']:>6} {r['iou>0']:>6} {r['candidates']:>6} "
              f"{r['relations']:>5} {r['cand_ms']:>8.1f} {r['reason_ms']:>9.1f} {r['total_ms']:>9.1f} "
              f"{r['ref_ms']:>12.1f} {r['ref_ms'] / max(r['cand_ms'], 1e-9):>7.1f}x")
        if r["ref_candidates"] != r["candidates"]:
            print(f"  note: the all-pairs reference finds {r['ref_candidates']} pairs (subsampling differs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
