"""Benchmark: fwd+bwd of dsg_env.splat.rasterization, numba CPU backend vs the torch reference.

Random scene in front of the camera: most Gaussians with ~1-3 px footprints, 5% larger ones
(up to ~15-25 px), RGB + 2 extra channels + expected depth (render_mode "RGB+ED"), gradients for
every parameter and the camera pose. Numba compile time is excluded (warm-up call first).

Peak memory: each (backend, size, N) runs one fwd+bwd in a fresh child process; the figure is the
child's peak resident set (``VmHWM``) minus its resident set just before the call (after
imports, kernel cache load and scene creation). That counts torch's CPU allocator, numpy and
numba's NRT alike (tracemalloc sees only numpy's buffers, not torch's or numba's).

Targets: fast CPU backend <= 20 ms fwd+bwd at 160x120 with 20k Gaussians on a quiet machine with
``--threads 2`` (issue 18; it was 60 ms before), and >= 2.5x faster than the torch reference (every row). Shared cores make wall times noisy: the load average is printed,
and the process CPU time per call (all threads) beside each wall time. When other jobs keep the
cores busy, two-thread runs stall in torch's (and numba's) thread pools: at load ~8 on 2 cores,
160x120/20k took ~1.7 s wall with ``--threads 2`` but 0.14 s with ``--threads 1`` (the same code), so
compare against a ``--threads 1`` run before reading a slow table as a regression.

Run: ``python benchmarks/raster.py [--threads 2] [--repeats 5] [--sizes 160x120,320x240] [--ns 5000,20000,50000]
[--no-mem]``
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time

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
    # gradients for the Gaussian parameters and the pose increment (not the intrinsics, as in mapping)
    means, quats, scales, opac, colors = [t.clone().requires_grad_() for t in scene[:5]]
    view, K = scene[5], scene[6]
    xi = torch.zeros(6, requires_grad=True)
    viewmats = apply_pose_delta(view, xi)
    render, alphas, meta = rasterization(means, quats, scales, opac, colors, viewmats, K, width, height,
                                         render_mode="RGB+ED", backend=backend)
    loss = render.square().mean() + alphas.mean()
    loss.backward()
    return meta


TARGET_MS = 20.0  # fast backend, 160x120, 20k Gaussians (issue 18)
TARGET_RATIO = 2.5  # torch reference time / fast backend time


def time_it(scene, width, height, backend, repeats):
    fwd_bwd(scene, width, height, backend)  # warm-up (compile / cache load, allocator)
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        meta = fwd_bwd(scene, width, height, backend)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(times) * 1e3, statistics.median(cpu) * 1e3, meta


def _status_mib(field: str) -> float:
    """``VmRSS`` / ``VmHWM`` (peak RSS of this process image) from /proc/self/status, in MiB.

    (``ru_maxrss`` is no use in a child: it keeps the parent's RSS from before the exec.)
    """
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"{field} not in /proc/self/status")


def peak_child(backend: str, width: int, height: int, n: int, threads: int) -> None:
    """Child process: one fwd+bwd, print the peak resident growth in MiB."""
    torch.set_num_threads(threads)
    if backend == "cpu":
        warmup()
    scene = make_scene(n, width, height)
    before = _status_mib("VmRSS")
    fwd_bwd(scene, width, height, backend)
    print(f"{_status_mib('VmHWM') - before:.2f}")


def peak_mib(backend: str, width: int, height: int, n: int, threads: int) -> float:
    out = subprocess.run([sys.executable, __file__, "--_peak", backend, f"{width}x{height}", str(n),
                          "--threads", str(threads)], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", default="160x120,320x240")
    ap.add_argument("--ns", default="5000,20000,50000")
    ap.add_argument("--no-mem", action="store_true", help="skip the peak-memory child processes")
    ap.add_argument("--_peak", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._peak:
        backend, size, n = args._peak
        width, height = (int(v) for v in size.split("x"))
        peak_child(backend, width, height, int(n), args.threads)
        return
    torch.set_num_threads(args.threads)
    import numba

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    t0 = time.perf_counter()
    warmup()
    print(f"numba warm-up (compile or cache load): {time.perf_counter() - t0:.2f} s, "
          f"threads torch={torch.get_num_threads()} numba={numba.get_num_threads()} "
          f"layer={numba.threading_layer()}; load average {_load()}")
    print(f"{'size':>8} {'N':>6} {'isects':>8} {'cpu ms':>8} {'(proc)':>8} {'torch ms':>9} {'(proc)':>8} "
          f"{'ratio':>6} {'>=2.5x':>6} {'cpu MiB':>8} {'torch MiB':>9} {'load 1m':>7}")
    checks = []
    for size in args.sizes.split(","):
        width, height = (int(s) for s in size.split("x"))
        for n in (int(s) for s in args.ns.split(",")):
            scene = make_scene(n, width, height)
            t_cpu, p_cpu, meta = time_it(scene, width, height, "cpu", args.repeats)
            t_ref, p_ref, _ = time_it(scene, width, height, "torch", max(1, args.repeats // 2))
            if args.no_mem:
                m_cpu = m_ref = float("nan")
            else:
                m_cpu = peak_mib("cpu", width, height, n, args.threads)
                m_ref = peak_mib("torch", width, height, n, args.threads)
            ratio = t_ref / t_cpu
            checks.append(ratio >= TARGET_RATIO)
            if (width, height, n) == (160, 120, 20000):
                checks.append(t_cpu <= TARGET_MS)
                key = f"{t_cpu:.1f} ms vs <= {TARGET_MS:.0f} ms: {'met' if t_cpu <= TARGET_MS else 'MISSED'}"
            print(f"{size:>8} {n:>6} {meta['n_isects']:>8} {t_cpu:>8.1f} {p_cpu:>8.1f} {t_ref:>9.1f} {p_ref:>8.1f} "
                  f"{ratio:>6.2f} {'yes' if ratio >= TARGET_RATIO else 'NO':>6} {m_cpu:>8.1f} {m_ref:>9.1f} "
                  f"{os.getloadavg()[0]:>7.2f}", flush=True)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process max RSS: {rss:.0f} MiB (ms: median wall fwd+bwd incl. projection, pose and loss; (proc): "
          f"median process CPU ms over all threads, less sensitive to other jobs; MiB: peak resident growth of one "
          f"fwd+bwd in a fresh process)")
    if "key" in locals():
        print(f"target 160x120 20k (fast backend): {key}")
    print(f"targets met: {sum(checks)}/{len(checks)} (ratio >= {TARGET_RATIO} on every row, "
          f"<= {TARGET_MS:.0f} ms at 160x120 20k); load average {_load()}")


if __name__ == "__main__":
    main()
