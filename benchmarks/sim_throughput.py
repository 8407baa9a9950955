"""Benchmark: steps/s of ``BuiltinSimulator.step()`` including RGB-D + instance rendering.

One process, one scene of each room kind (kitchen, living room, bedroom, bathroom), at 224x224
and 300x300. Each step is one action from a fixed seeded mix (MoveAhead 40%, RotateLeft/Right 30%,
LookUp/LookDown 30%; failed moves and horizon-limit failures still render, as in AI2-THOR). Scene
generation, compilation and numba compile/cache load are excluded (warm-up steps first). The
table also splits the mean step time into ray casting / shading / the rest, and prints a digest of
all rendered frames, so a renderer speed-up can be checked to leave outputs byte-identical
(same digest before and after).

Each configuration runs with the render cache off (``--caches 0``: every step ray casts) and on
(default size 16: steps that return to a recent camera pose reuse the frame); the digests of the
two must match.

``--facade`` also runs the same steps through the AI2-THOR facade (``dsg_env.sim.controller.Controller``
with depth and instance segmentation, on a simulator of the same settings) in the same process,
once reading only the event's images and once reading ``event.metadata`` every step as well, and
prints each one's steps/s as a ratio of the raw simulator's (target: >= 0.9 at 224x224).

Target: >= 150 steps/s at 224x224 on 2 cores.

Run: ``python benchmarks/sim_throughput.py [--steps 300] [--sizes 224x224,300x300] [--threads 0] [--facade]``
"""

from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import time

import numpy as np

from dsg_env.sim.builtin import renderer as rmod
from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

SCENES = {"kitchen": "FloorPlan1", "living_room": "FloorPlan201", "bedroom": "FloorPlan301",
          "bathroom": "FloorPlan401"}
ACTIONS = ("MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown")
PROBS = (0.4, 0.15, 0.15, 0.15, 0.15)
TARGET_224 = 150.0


def action_sequence(n: int, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    return [ACTIONS[i] for i in rng.choice(len(ACTIONS), size=n, p=PROBS)]


class _Timer:
    """Accumulates wall time of a wrapped callable (to split a step into its parts)."""

    def __init__(self, fn):
        self.fn, self.total = fn, 0.0

    def __call__(self, *a, **k):
        t0 = time.perf_counter()
        try:
            return self.fn(*a, **k)
        finally:
            self.total += time.perf_counter() - t0


class _Caster:
    """Stands in for the open3d RaycastingScene, timing ``cast_rays``."""

    def __init__(self, inner, timed_cast):
        self._inner, self.cast_rays = inner, timed_cast

    def __getattr__(self, name):
        return getattr(self._inner, name)


def run_scene(scene: str, width: int, height: int, steps: int, threads: int, cache: int, digest) -> dict:
    cfg = BuiltinConfig(width=width, height=height, nthreads=threads)
    if hasattr(cfg, "render_cache"):
        cfg.render_cache = cache
    sim = BuiltinSimulator(cfg, scene=scene)
    for a in action_sequence(10, seed=99):  # warm-up: compile cache, allocator, ray-caster BVH
        sim.step(a)
    sim.reset(scene)
    h0, m0 = getattr(sim, "render_cache_hits", 0), getattr(sim, "render_cache_misses", 0)
    seq = action_sequence(steps, seed=1)
    cs = sim._compiled_scene()
    cast = _Timer(cs.raycaster.cast_rays)
    cs.raycaster = _Caster(cs.raycaster, cast)  # open3d methods are read-only: wrap the object
    shade_fn = "_shade_into" if hasattr(sim.renderer, "_shade_into") else "_shade"  # older renderer: _shade
    shade = _Timer(getattr(sim.renderer, shade_fn))
    setattr(sim.renderer, shade_fn, shade)
    times, n_ok = [], 0
    t_all, c_all = time.perf_counter(), time.process_time()
    for a in seq:
        t0 = time.perf_counter()
        r = sim.step(a)
        times.append(time.perf_counter() - t0)
        n_ok += r.success
        f = r.frame
        digest.update(f.rgb.tobytes())
        digest.update(f.depth.tobytes())
        digest.update(f.instance.tobytes())
    wall = time.perf_counter() - t_all
    cpu = time.process_time() - c_all  # all threads of the process (open3d casts on both cores)
    step_s = sum(times)
    hits = getattr(sim, "render_cache_hits", 0) - h0
    misses = getattr(sim, "render_cache_misses", 0) - m0
    return {"sps": steps / step_s, "median_ms": statistics.median(times) * 1e3, "ok": n_ok / steps,
            "cast_ms": cast.total / steps * 1e3, "shade_ms": shade.total / steps * 1e3,
            "step_ms": step_s / steps * 1e3, "wall": wall, "cpu_ms": cpu / steps * 1e3,
            "hit": hits / max(1, hits + misses)}


def run_facade(scene: str, width: int, height: int, steps: int, threads: int, cache: int,
               read_metadata: bool) -> float:
    """Steps/s of the same action sequence through the AI2-THOR facade (depth + instances)."""
    from dsg_env.sim.controller import Controller

    c = Controller(scene=scene, width=width, height=height, renderDepthImage=True, renderInstanceSegmentation=True)
    c.simulator = c.simulator.with_config(nthreads=threads, render_cache=cache)  # the raw run's settings
    for a in action_sequence(10, seed=99):
        c.step(action=a)
    c.simulator.reset(scene)
    t0 = time.perf_counter()
    for a in action_sequence(steps, seed=1):
        ev = c.step(action=a)
        ev.frame, ev.depth_frame  # noqa: B018 - what a navigation loop reads
        if read_metadata:
            ev.metadata["lastActionSuccess"]  # noqa: B018 - builds the whole metadata dict
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--sizes", default="224x224,300x300")
    ap.add_argument("--threads", type=int, default=0, help="open3d ray-casting threads (0 = all cores)")
    ap.add_argument("--caches", default="0,16",
                    help="BuiltinConfig.render_cache sizes to run (0 = every step ray casts)")
    ap.add_argument("--facade", action="store_true",
                    help="also time the AI2-THOR facade (images only / with metadata) against the raw simulator")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rmod.textures()
    print(f"textures: {time.perf_counter() - t0:.2f} s; cores={os.cpu_count()} "
          f"load average={' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'size':>8} {'cache':>5} {'kind':>12} {'steps/s':>8} {'target':>7} {'ratio':>6} {'med ms':>7} "
          f"{'cast ms':>8} {'shade ms':>9} {'other ms':>9} {'cpu ms':>7} {'ok':>5} {'hits':>5}")
    digests = {}
    for size in args.sizes.split(","):
        width, height = (int(s) for s in size.split("x"))
        # the 150 steps/s target is stated at 224x224; other sizes scale it by the pixel count
        target = TARGET_224 * (224 * 224) / (width * height)
        for cache in (int(c) for c in args.caches.split(",")):
            per, cpus, fac = [], [], {False: [], True: []}
            digest = digests.setdefault(cache, hashlib.sha256())
            for kind, scene in SCENES.items():
                r = run_scene(scene, width, height, args.steps, args.threads, cache, digest)
                if args.facade:  # right after the raw run of the same scene: the same load on the cores
                    for read_md in (False, True):
                        fac[read_md].append(run_facade(scene, width, height, args.steps, args.threads, cache, read_md))
                per.append(r["sps"])
                cpus.append(r["cpu_ms"])
                other = r["step_ms"] - r["cast_ms"] - r["shade_ms"]
                print(f"{size:>8} {cache:>5} {kind:>12} {r['sps']:>8.1f} {target:>7.0f} {r['sps'] / target:>6.2f} "
                      f"{r['median_ms']:>7.2f} {r['cast_ms']:>8.2f} {r['shade_ms']:>9.2f} {other:>9.2f} {r['cpu_ms']:>7.2f} "
                      f"{r['ok']:>5.2f} {r['hit']:>5.2f}", flush=True)
            hm = len(per) / sum(1.0 / s for s in per)
            print(f"{size:>8} {cache:>5} {'all (hmean)':>12} {hm:>8.1f} {target:>7.0f} {hm / target:>6.2f} "
                  f"{'':>7} {'':>8} {'':>9} {'':>9} {statistics.mean(cpus):>7.2f}", flush=True)
            if args.facade:
                for read_md, sps in fac.items():
                    fm = len(sps) / sum(1.0 / s for s in sps)
                    label = "facade+md" if read_md else "facade"
                    print(f"{size:>8} {cache:>5} {label:>12} {fm:>8.1f} {'':>7} {'':>6}  facade/raw {fm / hm:.2f} "
                          f"(per kind: {' '.join(f'{f / r:.2f}' for f, r in zip(sps, per))})", flush=True)
    for cache, digest in digests.items():
        print(f"frames digest, cache={cache} (sha256 of all rgb/depth/instance): {digest.hexdigest()[:16]}")
    print(f"cast/shade ms: mean wall per step inside open3d cast_rays / the shading kernel; cpu ms: process CPU "
          f"time per step (less sensitive to other jobs on the cores); hits: render-cache hit rate; "
          f"load average after={' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("target: >= 150 steps/s at 224x224 on 2 cores (300x300 row: same per-pixel rate, 150*224^2/300^2)")


if __name__ == "__main__":
    main()
