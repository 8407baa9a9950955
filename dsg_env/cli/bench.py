"""``dsg bench dynthor``: run methods on a Dyn-THOR folder and print the paper's Tables I and III."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dsg_env.cli.args import add_config_overrides, image_side, non_negative_int, output_dir, positive_int

__all__ = ["add_parser"]


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: the paper's Tables I and III on Dyn-THOR")
    bs = p.add_subparsers(dest="bench_command", metavar="BENCH_COMMAND")
    bs.add_parser("dynthor", help="run methods on a Dyn-THOR dataset, print Tables I and III",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter, arguments=_dynthor_arguments)
    p.set_defaults(func=lambda a: p.print_help() or 0)


def _dynthor_arguments(d: argparse.ArgumentParser) -> None:
    from dsg_env.bench.runner import ALL_METHODS

    d.add_argument("--data", required=True, help="Dyn-THOR dataset folder (see `dsg data dynthor`)")
    d.add_argument("--generate", choices=["small", "full", "realistic"], default=None,
                   help="generate (or resume) this preset into --data first")
    d.add_argument("--methods", default=",".join(ALL_METHODS), help="comma-separated method names")
    d.add_argument("--perception", default="oracle", choices=["oracle", "oracle-noisy", "foundation"])
    d.add_argument("--out", default="bench_out", type=output_dir, help="results folder (cache, results.json, report.md)")
    d.add_argument("--workers", type=positive_int, default=None,
                   help="parallel tasks (processes, or Ray tasks); None: one single-threaded process per usable core")
    d.add_argument("--executor", default="local", choices=["local", "ray"])
    d.add_argument("--stride", type=positive_int, default=1, help="use every k-th keyframe")
    d.add_argument("--split", default=None, choices=["train", "test"], help="only this split's sequences")
    d.add_argument("--sequences", default=None, help="comma-separated sequence names")
    d.add_argument("--width", type=image_side, default=160)
    d.add_argument("--height", type=image_side, default=120)
    d.add_argument("--iterations", type=non_negative_int, default=None, help="map optimisation iterations per keyframe")
    d.add_argument("--no-novisual", action="store_true", help="skip the w/o visual context edge ablation")
    d.add_argument("--seed", type=non_negative_int, default=0)
    d.add_argument("--json", action="store_true", help="print Table I/III as JSON instead of text")
    add_config_overrides(d)
    d.set_defaults(func=_dynthor)


def _dynthor(args) -> int:
    from dsg_env.bench.report import write_report
    from dsg_env.bench.runner import BenchConfig, run_benchmark

    data = Path(args.data)
    cfg = BenchConfig(methods=[m.strip() for m in args.methods.split(",") if m.strip()],
                      perception=args.perception, novisual=not args.no_novisual, stride=args.stride,
                      width=args.width, height=args.height, map_iterations=args.iterations,
                      sequences=[q.strip() for q in args.sequences.split(",") if q.strip()] or None
                      if args.sequences else None, split=args.split,
                      seed=args.seed, overrides=list(args.overrides))
    cfg.validate()  # a ValueError is the CLI's one-line error
    if args.generate:
        from dsg_env.data.dynthor import GenerationError, generate_dataset, preset_config

        try:
            output_dir(args.data)  # a file or a read-only folder fails here, before the generation
        except argparse.ArgumentTypeError as e:
            raise ValueError(f"--data: {e}") from None
        try:
            generate_dataset(data, preset_config(args.generate))
        except GenerationError as e:
            raise SystemExit(str(e)) from e
    if not (data / "manifest.json").is_file():
        print(f"dsg bench dynthor: error: {data / 'manifest.json'} not found: generate a dataset with "
              f"`dsg data dynthor --out {data}` or pass --generate small", file=sys.stderr)
        return 2
    if cfg.sequences:
        from dsg_env.data.dynthor import DynThorDataset

        known = DynThorDataset(data, allow_incomplete=True).names
        unknown = [s for s in cfg.sequences if s not in known]
        if unknown:
            raise ValueError(f"--sequences: {unknown} not in {data}; its sequences: {', '.join(known)}")
    from tqdm.auto import tqdm

    # tqdm.write: a log line above the progress bar, not through it; a damaged or unfinished dataset (DataError,
    # FileNotFoundError, named by the reader) is the CLI's one-line error
    result = run_benchmark(data, args.out, cfg, workers=args.workers, executor=args.executor,
                           log=lambda s: tqdm.write(s, file=sys.stderr))
    rep = write_report(result, args.out)
    if args.json:
        print(json.dumps({"table1": rep["table1"], "table3": rep["table3"]}, indent=1, default=str))
    else:
        print(rep["text"])
        print(f"\nwrote {Path(args.out) / 'results.json'}, report.md, node_metrics.png "
              f"(wall {result['wall_s']:.1f} s)")
    return 0
