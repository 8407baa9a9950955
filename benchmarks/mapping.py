"""Semantic Gaussian map on Dyn-THOR stage 1: seconds per keyframe, Gaussians, held-out PSNR, node P/R/F1.

The even keyframes of stage 1 build the map (association + optimisation, oracle perception); the odd
ones are held out and rendered from the map to measure PSNR. Node metrics are against stage 1's
ground truth (objects seen in the stage). Run with the oracle and the noisy oracle side by side::

    .venv/bin/python benchmarks/mapping.py --data /path/to/dynthor_small [--sequences 0000_FloorPlan1]

Target (issue): <= 1.0 s mapping per keyframe at 160x120 on 2 cores.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def run(seq, perception: str, width: int, height: int, iterations: int | None) -> dict:
    from dsg_env.eval.nodes import evaluate_nodes, gt_objects_from_graph, pred_objects_from_graph
    from dsg_env.mapping.keyframes import resize_frame
    from dsg_env.pipeline import DSG, DSGConfig

    cfg = DSGConfig(method="dsg", perception=perception)
    cfg.map.width, cfg.map.height = width, height
    if iterations is not None:
        cfg.map.optim.iterations = iterations
    dsg = DSG(cfg)
    frames = list(seq.frames(0))
    train, held = frames[0::2], frames[1::2]
    run = dsg.run_stage(train, relations=False)
    sec = run.seconds / len(train)
    ps = []
    with torch.no_grad():
        for f in held:
            r = resize_frame(f, width, height)
            img = dsg.map.render(r.K, r.T_wc, width, height).rgb.clamp(0, 1).numpy()
            ps.append(psnr(img, r.rgb / 255.0))
    g = run.graph
    gt = seq.gt_graph(0, observed_only=True)
    nm = evaluate_nodes(pred_objects_from_graph(g, points=dsg.points_by_node()), gt_objects_from_graph(gt))
    comp = {k: v / len(train) for k, v in dsg.timings.items() if k in ("perception", "integrate", "optimize")}
    return {"s_per_kf": sec, "gaussians": len(dsg.map.store), "objects": len(dsg.map.objects_by_id),
            "psnr": float(np.mean(ps)), "P": nm.precision, "R": nm.recall, "F1": nm.f1, **comp}


def main() -> None:
    from dsg_env.data.dynthor import DynThorDataset

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--sequences", default=None)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=120)
    ap.add_argument("--iterations", type=int, default=None)
    a = ap.parse_args()
    ds = DynThorDataset(a.data)
    names = a.sequences.split(",") if a.sequences else ds.names
    print(f"load average {os.getloadavg()[0]:.1f}; {a.width}x{a.height}; torch threads {torch.get_num_threads()}")
    head = f"{'sequence':<18}{'perception':<14}{'s/kf':>7}{'optim':>7}{'#gauss':>8}{'#obj':>6}{'PSNR':>7}" \
           f"{'P':>6}{'R':>6}{'F1':>6}"
    print(head)
    print("-" * len(head))
    rows = []
    for n in names:
        for p in ("oracle", "oracle-noisy"):
            r = run(ds[n], p, a.width, a.height, a.iterations)
            rows.append(r)
            print(f"{n:<18}{p:<14}{r['s_per_kf']:7.2f}{r.get('optimize', float('nan')):7.2f}{r['gaussians']:8d}"
                  f"{r['objects']:6d}{r['psnr']:7.2f}{r['P']:6.2f}{r['R']:6.2f}{r['F1']:6.2f}", flush=True)
    s = np.mean([r["s_per_kf"] for r in rows])
    print(f"mean s/keyframe {s:.2f} (target 1.0: ratio {s / 1.0:.2f}x)")


if __name__ == "__main__":
    main()
