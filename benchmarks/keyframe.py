"""Seconds per keyframe by stage (perception, integrate, optimise, change detection and its parts) on Dyn-THOR.

Each (tree, method, sequence) runs the runner's way (every stage of the sequence, ``--stride``, the
bench's default config) in a fresh single-threaded child process; the table gives wall seconds per
keyframe of every stage, the child's process CPU time per keyframe, the optimal view's share of the
keyframe and, with ``--ref``, the ratio against another source tree (e.g. a ``git worktree`` of the
commit before a change) measured in the same run, interleaved run by run so both see the same load::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/keyframe.py --data /path/to/dynthor_small \\
        --sequences 0000_FloorPlan1 --methods dsg,conceptgraphs [--ref /path/to/other/tree] [--repeats 2]

``pcpu`` is the process CPU time of the detector's calls per keyframe and ``pcpu1`` that of its first call
(which loads the oracle's text model), both measured around ``detect`` by this script, whatever the tree.
``--profile N`` prints the N most expensive functions of the tree's first run (cProfile, cumulative).
``--replay R`` (for loaded machines) times every ``--every``-th keyframe R times from a pickled copy of the
state before it, with the oracle's detections computed beforehand (perception left out): each stage's
figure is the minimum over the R replays, which drops the time the process waited for a core, and the
child also reports whether its final Gaussians equal the other tree's (a digest of the store).
Target (issue 18): DSG keyframe <= 0.35 s at 160x120 on a quiet 2-core machine, optimal view <= 40% of it.
Shared cores make wall times noisy: the load average is printed before and after each run; read the
CPU column and the ratios of one run, not wall seconds across runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

STAGES = ("perception", "integrate", "optimize", "change", "change.current_view", "change.viewpoint_search",
          "change.refine", "change.rerender", "change.optimal_view")
SHORT = {"perception": "percep", "integrate": "integr", "optimize": "optim", "change": "change",
         "change.current_view": "cur", "change.viewpoint_search": "vpsrch", "change.refine": "refine",
         "change.rerender": "rerend", "change.optimal_view": "optview"}


def child(seq_root: str, method: str, stride: int, width: int, height: int, profile: int) -> dict:
    """One task's mapping (no scene graph) in this process; returns per-keyframe seconds by stage."""
    import time

    from dsg_env.bench.runner import BenchConfig
    from dsg_env.bench.workers import worker_threads
    from dsg_env.data.dynthor import DynThorSequence
    from dsg_env.pipeline import DSG

    worker_threads()
    cfg = BenchConfig(stride=stride, width=width, height=height)
    seq = DynThorSequence(seq_root)
    dsg = DSG(cfg.dsg_config(method))
    percep_cpu: list[float] = []  # process CPU seconds of each detect call (the first loads the text model)
    detect = dsg.detector.detect

    def timed_detect(frame):
        c = time.process_time()
        try:
            return detect(frame)
        finally:
            percep_cpu.append(time.process_time() - c)

    dsg.detector.detect = timed_detect
    prof = None
    if profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    n = 0
    for stage in seq.stages:
        n += dsg.run_stage(seq.frames(stage, stride=stride), graph=False).keyframes
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if prof is not None:
        import io
        import pstats

        prof.disable()
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(profile)
        print(s.getvalue(), file=sys.stderr)
    n = max(1, n)
    return {"keyframes": n, "wall": wall / n, "cpu": cpu / n, "load": [load0, os.getloadavg()[0]],
            "percep_cpu": sum(percep_cpu) / n, "percep_cpu_first": percep_cpu[0] if percep_cpu else 0.0,
            **{k: dsg.timings.get(k, 0.0) / n for k in STAGES}}


def replay_child(seq_root: str, method: str, stride: int, width: int, height: int, replays: int, every: int) -> dict:
    """Per-stage seconds per keyframe, each the minimum over ``replays`` runs of the keyframe from the same state."""
    import hashlib
    import pickle
    import time

    from dsg_env.bench.runner import BenchConfig
    from dsg_env.bench.workers import worker_threads
    from dsg_env.data.dynthor import DynThorSequence
    from dsg_env.pipeline import DSG

    worker_threads()
    cfg = BenchConfig(stride=stride, width=width, height=height)
    seq = DynThorSequence(seq_root)
    dsg = DSG(cfg.dsg_config(method))
    load0 = os.getloadavg()[0]
    best: dict = {}
    timed = 0
    for stage in seq.stages:
        if dsg._stages_run or dsg.map.keyframes:
            dsg.begin_stage()
        dsg._stages_run += 1
        for i, frame in enumerate(seq.frames(stage, stride=stride)):
            dets = dsg.detector.detect(frame)
            if i % every:
                dsg.update(frame, detections=dets)
                continue
            state = pickle.dumps((dsg.map, dsg.historical, dsg.relation_memo))
            runs = []
            for _ in range(replays):
                dsg.map, dsg.historical, dsg.relation_memo = pickle.loads(state)
                c0 = time.process_time()
                r = dsg.update(frame, detections=dets)
                runs.append({"cpu": time.process_time() - c0, **r.seconds})
            timed += 1
            for k in {k for r in runs for k in r}:
                best[k] = best.get(k, 0.0) + min(r.get(k, 0.0) for r in runs)
    h = hashlib.sha256()
    for v in dsg.map.store.to_numpy().values():
        h.update(v.tobytes())
    n = max(1, timed)
    return {"keyframes": timed, "wall": best.get("total", 0.0) / n, "cpu": best.get("cpu", 0.0) / n,
            "load": [load0, os.getloadavg()[0]], "digest": h.hexdigest()[:12],
            **{k: best.get(k, 0.0) / n for k in STAGES}}


def run_child(tree: str, seq_root: str, method: str, a) -> dict:
    env = {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "NUMBA_NUM_THREADS": "1", "DSG_BENCH_THREADS": "1"}
    cmd = [sys.executable, os.path.abspath(__file__), "--child", seq_root, method, str(a.stride), str(a.width),
           str(a.height), str(a.profile)]
    if a.replay:
        cmd = [sys.executable, os.path.abspath(__file__), "--replay-child", seq_root, method, str(a.stride),
               str(a.width), str(a.height), str(a.replay), str(a.every)]
    out = subprocess.run(cmd, env=env, check=True, stdout=subprocess.PIPE, text=True, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        seq_root, method, stride, w, h, prof = sys.argv[2:8]
        print(json.dumps(child(seq_root, method, int(stride), int(w), int(h), int(prof))))
        return
    if len(sys.argv) > 1 and sys.argv[1] == "--replay-child":
        seq_root, method, stride, w, h, replays, every = sys.argv[2:9]
        print(json.dumps(replay_child(seq_root, method, int(stride), int(w), int(h), int(replays), int(every))))
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--sequences", default=None, help="comma-separated names (default: the first sequence)")
    ap.add_argument("--methods", default="dsg,conceptgraphs")
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=120)
    ap.add_argument("--ref", default=None, help="another source tree to time in the same run (the reference)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--profile", type=int, default=0, help="print this many cProfile rows (first run per tree)")
    ap.add_argument("--replay", type=int, default=0,
                    help="time each --every-th keyframe this many times from the same state (minimum; no perception)")
    ap.add_argument("--every", type=int, default=3, help="with --replay: the keyframes timed")
    a = ap.parse_args()
    from dsg_env.data.dynthor import DynThorDataset

    ds = DynThorDataset(a.data)
    names = a.sequences.split(",") if a.sequences else ds.names[:1]
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    trees = [("this", here)] + ([("ref", os.path.abspath(a.ref))] if a.ref else [])
    print(f"load average {os.getloadavg()[0]:.1f}; {a.width}x{a.height}; stride {a.stride}; 1 thread per child; "
          f"this = {here}" + (f", ref = {a.ref}" if a.ref else ""))
    head = f"{'sequence':<18}{'method':<14}{'tree':<5}{'kf':>4}{'wall':>7}{'cpu':>7}" + \
        "".join(f"{SHORT[k]:>8}" for k in STAGES) + f"{'pcpu':>7}{'pcpu1':>7}{'ov%':>6}{'load':>10}"
    print(head)
    print("-" * len(head))
    rows: dict = {}
    for n in names:
        for m in a.methods.split(","):
            for rep in range(a.repeats):
                for label, tree in (trees if rep % 2 == 0 else trees[::-1]):  # interleaved: both see the same load
                    a_prof = a.profile if rep == 0 else 0
                    r = run_child(tree, os.path.join(a.data, n), m,
                                  argparse.Namespace(**{**vars(a), "profile": a_prof}))
                    rows.setdefault((n, m, label), []).append(r)
                    ov = 100 * r["change.optimal_view"] / r["wall"] if r["wall"] else 0.0
                    print(f"{n:<18}{m:<14}{label:<5}{r['keyframes']:4d}{r['wall']:7.3f}{r['cpu']:7.3f}"
                          + "".join(f"{r[k]:8.3f}" for k in STAGES)
                          + f"{r.get('percep_cpu', 0.0):7.3f}{r.get('percep_cpu_first', 0.0):7.2f}"
                          + f"{ov:6.1f}{r['load'][0]:5.1f}{r['load'][1]:5.1f}"
                          + (f"  store {r['digest']}" if "digest" in r else ""), flush=True)
    if a.ref:
        print("\nratio this / ref (mean over repeats; < 1 is faster)")
        print(f"{'sequence':<18}{'method':<14}{'wall':>7}{'cpu':>7}" + "".join(f"{SHORT[k]:>8}" for k in STAGES)
              + f"{'pcpu':>7}")
        for n in names:
            for m in a.methods.split(","):
                t, r = rows[(n, m, "this")], rows[(n, m, "ref")]

                def mean(rs, k):
                    return sum(x.get(k, 0.0) for x in rs) / len(rs)

                def ratio(k, t=t, r=r):
                    d = mean(r, k)
                    return f"{mean(t, k) / d:8.2f}" if d > 1e-6 else f"{'-':>8}"
                print(f"{n:<18}{m:<14}{ratio('wall')[1:]}{ratio('cpu')[1:]}" + "".join(ratio(k) for k in STAGES)
                      + ratio("percep_cpu")[1:])


if __name__ == "__main__":
    main()
