"""Does the ``noisy-oracle`` graph stand in for the live DSG graph? The planner's success on both.

    .venv/bin/python benchmarks/noisy_oracle_validation.py --noise bench_out/results.json \\
        --sources dsg,noisy-oracle,oracle,stale --episodes 10 --out results/noisy_validation.jsonl

:class:`agents.planner.GraphPlannerAgent` on ``--task`` (default ``DSG/MovedObjectSearch-Kitchen-v0``)
over the seeds ``--seed .. --seed + --episodes - 1`` for every source (the same scenes, relocations,
goals and starts). Every finished episode is appended to ``--out`` (JSON lines), so an interrupted
run resumes where it stopped; the table at the end gives success, SPL and the node F1 / MRR of the
episode-end graph per source, and the success gap of ``noisy-oracle`` to ``dsg`` (the target is
|gap| <= 0.1). The noise model is calibrated from ``--noise`` (a ``dsg bench dynthor`` results.json
or a saved NoiseModel; say in the report which run it came from), or measured first on the live
``dsg`` graphs of other seeds (``--calibrate-seeds``, :func:`agents.evaluate.calibrate_noise`),
``NoiseModel()`` when neither is given.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

# One intra-op thread per library (set before they load): on a shared 2-core machine more threads
# only contend (a DSG keyframe took ~1 s with the defaults and ~0.25 s with one thread each).
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.evaluate import calibrate_noise, run_episodes  # noqa: E402
from dsg_env.envs.noisy_graph import NoiseModel  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="DSG/MovedObjectSearch-Kitchen-v0")
    p.add_argument("--sources", default="dsg,noisy-oracle,oracle,stale")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", default=None, help="dsg bench results.json to calibrate the noisy-oracle from")
    p.add_argument("--noise-method", default="dsg")
    p.add_argument("--out", required=True, help="JSON-lines file of finished episodes (resumed)")
    p.add_argument("--calibrate-seeds", default=None, metavar="A:B",
                   help="first measure a NoiseModel on the live dsg graphs of seeds A..B-1 (not the reported ones) "
                        "and use it; it is saved to --calibrate-out")
    p.add_argument("--calibrate-out", default=None, help="where the measured NoiseModel is saved (JSON)")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if args.calibrate_seeds:
        a, b = (int(x) for x in args.calibrate_seeds.split(":"))
        if set(range(a, b)) & set(range(args.seed, args.seed + args.episodes)):
            raise SystemExit("--calibrate-seeds overlap the reported seeds: calibrate on other episodes")
        t0 = time.perf_counter()
        noise = calibrate_noise(args.task, range(a, b), "dsg", progress=True)
        print(f"calibrated on the live dsg graphs of seeds {a}..{b - 1} in {time.perf_counter() - t0:.0f} s "
              f"(load {os.getloadavg()[0]:.1f}): " + json.dumps({k: v for k, v in noise.to_dict().items()
                                                                   if k != "calibration"}), flush=True)
        if args.calibrate_out:
            noise.save(args.calibrate_out)
    else:
        noise = NoiseModel.load(args.noise, args.noise_method) if args.noise else NoiseModel()
    out = Path(args.out)
    done = {}
    if out.exists():
        for line in out.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[(r["source"], r["seed"])] = r
    sources = [s for s in args.sources.split(",") if s]
    seeds = range(args.seed, args.seed + args.episodes)
    for s in sources:
        for k in seeds:
            if (s, k) in done:
                continue
            kw = {"graph_noise": noise.to_dict()} if s == "noisy-oracle" else {}
            t0 = time.perf_counter()
            (rec,) = run_episodes(args.task, s, [k], "planner", env_kwargs=kw)
            rec.update(source=s, wall_s=time.perf_counter() - t0, load=os.getloadavg()[0])
            done[(s, k)] = rec
            with out.open("a") as f:  # one line per finished episode: the resumable log
                f.write(json.dumps(rec, default=float) + "\n")
            print(f"{s:<13} seed {k:>3}: success {rec['success']:.0f} spl {rec['spl']:.2f} len {rec['length']:>3} "
                  f"F1 {rec['node_f1']:.3f} MRR {rec['mrr']:.2f}  {rec['wall_s']:.0f} s (load {rec['load']:.1f})",
                  flush=True)
    cal = noise.calibration
    where = (cal["results"] if "results" in cal else f"calibrated on the live {cal['graph_source']} graphs of seeds "
             f"{cal['seeds'][0]}..{cal['seeds'][-1]}" if "seeds" in cal else cal.get("source", "NoiseModel() defaults"))
    print(f"\n{args.task}, planner, seeds {args.seed}..{args.seed + args.episodes - 1}; noise: {where}")
    print(f"{'source':<13} {'episodes':>8} {'success':>8} {'SPL':>6} {'node F1':>8} {'MRR':>6} {'s/ep':>6}")
    mean = {}
    for s in sources:
        rs = [done[(s, k)] for k in seeds if (s, k) in done]
        if not rs:
            continue
        mean[s] = float(np.mean([r["success"] for r in rs]))
        mrr = [r["mrr"] for r in rs if r["mrr"] is not None and np.isfinite(r["mrr"])]
        print(f"{s:<13} {len(rs):>8} {mean[s]:>8.3f} {np.mean([r['spl'] for r in rs]):>6.3f} "
              f"{np.mean([r['node_f1'] for r in rs]):>8.3f} {np.mean(mrr) if mrr else float('nan'):>6.3f} "
              f"{np.mean([r['wall_s'] for r in rs]):>6.1f}")
    if "dsg" in mean and "noisy-oracle" in mean:
        print(f"success gap noisy-oracle - dsg: {mean['noisy-oracle'] - mean['dsg']:+.3f} (target |gap| <= 0.1)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
