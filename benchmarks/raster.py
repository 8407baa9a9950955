"""Benchmark: fwd+bwd of dsg_env.splat.rasterization, numba CPU backend vs the torch reference.

Random scene in front of the camera: most Gaussians with ~1-3 px footprints, 5% larger ones
(up to ~15-25 px), RGB + 2 extra channels + expected depth (render_mode "RGB+ED"), gradients for
every parameter and the camera pose. Numba compile time is excluded (warm-up call first). Peak
memory is the tracemalloc peak of Python-level allocations (numpy/torch CPU buffers) during one
fwd+bwd, plus the process max RSS at the end.

Run: ``python benchmarks/raster.py [--threads 2] [--repeats 5] [--sizes 160x120,320x240] [--ns 5000,20000,50000]``
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
import tracemalloc

import torch

from dsg_env.splat import apply_pose_delta, rasterization
from dsg_env.splat._cpu import warmup


def make_scene(n: int, width: int, height: int, seed: int = 0):
    """Random Gaussians inside the frustum of an identity camera (fx = fy = width)."""
    g = torch.Generator().manual_seed(seed)
    f = float(width)
    z = 2.0 + 4.0 * torch.rand(n, generator=g)
    u = torch.rand(n, generator=g) * width
    v = torch.rand(n, generator=g) * height
    means = torch.stack([(u - width / 2) * z / f, (v - height / 2) * z / f, z], -1)
    # pixel std ~ scale * f / z: 0.3-1 px for most (1-3 px footprints), 5% at 3-8 px
    px_std = 0.3 + 0.7 * torch.rand(n, generator=g)
    big = torch.rand(n, generator=g) < 0.05
    px_std[big] = 3.0 + 5.0 * torch.rand(int(big.sum()), generator=g)
    scales = (px_std * z / f)[:, None] * (0.5 + torch.rand(n, 3, generator=g))
    quats = torch.randn(n, 4, generator=g)
    opac = 0.1 + 0.85 * torch.rand(n, generator=g)
    colors = torch.rand(n, 5, generator=g)
    K = torch.tensor([[[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]]])
    return means, quats, scales, opac, colors, torch.eye(4)[None], K


def fwd_bwd(scene, width, height, backend):
    means, quats, scales, opac, colors, view, K = [t.clone().requires_grad_(t.is_floating_point())
                                                   for t in scene]
    xi = torch.zeros(6, requires_grad=True)
    viewmats = apply_pose_delta(view, xi)
    render, alphas, meta = rasterization(means, quats, scales, opac, colors, viewmats, K, width, height,
                                         render_mode="RGB+ED", backend=backend)
    loss = render.square().mean() + alphas.mean()
    loss.backward()
    return meta


def time_it(scene, width, height, backend, repeats):
    fwd_bwd(scene, width, height, backend)  # warm-up (compile / cache load, allocator)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        meta = fwd_bwd(scene, width, height, backend)
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fwd_bwd(scene, width, height, backend)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return statistics.median(times) * 1e3, peak / 2**20, meta


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", default="160x120,320x240")
    ap.add_argument("--ns", default="5000,20000,50000")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    import numba

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    t0 = time.perf_counter()
    warmup()
    print(f"numba warm-up (compile or cache load): {time.perf_counter() - t0:.2f} s, "
          f"threads torch={torch.get_num_threads()} numba={numba.get_num_threads()}")
    print(f"{'size':>8} {'N':>6} {'isects':>8} {'cpu ms':>8} {'torch ms':>9} {'ratio':>6} "
          f"{'cpu MiB':>8} {'torch MiB':>9}")
    for size in args.sizes.split(","):
        width, height = (int(s) for s in size.split("x"))
        for n in (int(s) for s in args.ns.split(",")):
            scene = make_scene(n, width, height)
            t_cpu, m_cpu, meta = time_it(scene, width, height, "cpu", args.repeats)
            t_ref, m_ref, _ = time_it(scene, width, height, "torch", max(1, args.repeats // 2))
            print(f"{size:>8} {n:>6} {meta['n_isects']:>8} {t_cpu:>8.1f} {t_ref:>9.1f} "
                  f"{t_ref / t_cpu:>6.2f} {m_cpu:>8.1f} {m_ref:>9.1f}", flush=True)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process max RSS: {rss:.0f} MiB (times: median fwd+bwd incl. projection, pose and loss)")


if __name__ == "__main__":
    main()
