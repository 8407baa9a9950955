"""Dyn-THOR generation cost: time per keyframe, size on disk, read time, for the small and full presets.

The full preset (20 sequences) takes long on a shared machine, so by default only ``--full-seqs``
of its sequences (seeds 0 and 3: a kitchen and a bathroom) are generated and the totals are
extrapolated to 20 sequences (printed as such). ``--full-seqs 20`` measures the whole benchmark.

Usage::

    .venv/bin/python benchmarks/dynthor_gen.py [--out /tmp/dynthor_bench] [--full-seqs 2] [--workers 1]
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from dsg_env.data.dynthor import (
    DynThorDataset,
    dataset_stats,
    format_stats,
    generate_dataset,
    preset_config,
    split_seeds,
)


def _du(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())


def _run(name: str, out: Path, cfg, seeds, workers: int) -> dict:
    if out.exists():
        shutil.rmtree(out)
    t0 = time.perf_counter()
    res = generate_dataset(out, cfg, seeds=seeds, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    gen = res["generated"]
    kf = sum(2 * r["keyframes"] for r in gen)
    ds = DynThorDataset(out)
    t1 = time.perf_counter()
    seq = ds[0]
    n = 0
    for s in seq.stages:
        for f in seq.frames(s):
            n += f.rgb.shape[0] > 0
    read = time.perf_counter() - t1
    return {"name": name, "seqs": len(gen), "keyframes": kf, "wall": wall,
            "plan": sum(r["plan_s"] for r in gen), "write": sum(r["write_s"] for r in gen),
            "bytes": _du(out), "read_seq": read, "read_frames": n, "out": out,
            "attempts": sum(r["attempts"] for r in gen)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/dynthor_bench"))
    ap.add_argument("--full-seqs", type=int, default=2, help="full-preset sequences to generate (20 = all)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--skip-full", action="store_true")
    args = ap.parse_args(argv)

    rows = []
    small = preset_config("small")
    rows.append(_run("small (4 seq, 20 kf/stage, 160x120)", args.out / "small", small,
                     split_seeds("test", num_sequences=small.num_sequences), args.workers))
    if not args.skip_full:
        full = preset_config("full")
        seeds = [0, 3] if args.full_seqs == 2 else split_seeds("test", num_sequences=args.full_seqs)
        rows.append(_run(f"full ({len(seeds)} of 20 seq, 80 kf/stage, 640x480)", args.out / "full", full, seeds,
                         args.workers))

    base = rows[0]["wall"] / rows[0]["keyframes"]
    print(f"\n{'preset':<40} {'seqs':>4} {'keyframes':>9} {'wall s':>8} {'plan s':>7} {'write s':>8} "
          f"{'ms/kf':>7} {'x small':>7} {'MB':>8} {'KB/kf':>7} {'read seq s':>10} {'attempts':>8}")
    for r in rows:
        per = r["wall"] / r["keyframes"]
        print(f"{r['name']:<40} {r['seqs']:>4} {r['keyframes']:>9} {r['wall']:>8.1f} {r['plan']:>7.1f} "
              f"{r['write']:>8.1f} {1000 * per:>7.1f} {per / base:>7.2f} {r['bytes'] / 1e6:>8.1f} "
              f"{r['bytes'] / r['keyframes'] / 1e3:>7.1f} {r['read_seq']:>10.2f} {r['attempts']:>8}")
    if not args.skip_full and rows[1]["seqs"] < 20:
        r = rows[1]
        f = 20 / r["seqs"]
        print(f"\nfull preset extrapolated to 20 sequences (x{f:.0f}, one worker): ~{r['wall'] * f / 60:.1f} min, "
              f"~{r['bytes'] * f / 1e9:.2f} GB, ~{r['keyframes'] * f:.0f} keyframes")
    print("\n`dsg data stats` of the small set:\n")
    print(format_stats(dataset_stats(rows[0]["out"])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
