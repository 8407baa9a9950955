"""``dsg data ...`` commands: generate the Dyn-THOR benchmark, print dataset statistics."""

from __future__ import annotations

import json

from dsg_env.cli.args import image_size, input_dir, non_negative_int, output_dir, positive_int

__all__ = ["add_parser", "cmd_dynthor", "cmd_stats"]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("data", help="datasets: generate Dyn-THOR, dataset statistics")
    sub = p.add_subparsers(dest="data_command", metavar="DATA_COMMAND")
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])

    g = sub.add_parser("dynthor", help="generate (or resume) the Dyn-THOR benchmark on the built-in simulator")
    g.add_argument("--out", required=True, type=output_dir, help="output folder (resumes when it holds a partial run)")
    g.add_argument("--preset", choices=["full", "small", "realistic"], default="full",
                   help="full: 20 sequences, ~80 keyframes per stage, 640x480 (default); small: 4 sequences, "
                        "20 keyframes per stage, 160x120; realistic: full with stage-2 nuisances")
    g.add_argument("--small", action="store_true", help="shorthand for --preset small")
    g.add_argument("--realistic", action="store_true",
                   help="stage-2 nuisances: lighting, exposure, white balance, depth noise/holes, pose noise, blur")
    g.add_argument("--split", choices=["test", "train"], default="test",
                   help="seed range: test = 0-19 (scenes 1-5 of each kind), train = 20-119 (scenes 6-30)")
    g.add_argument("--seeds", default=None, help="explicit seed range A:B (overrides --split)")
    g.add_argument("--num-sequences", type=positive_int, default=None,
                   help="first N seeds of the split (default: the preset's, 20 full / 4 small)")
    g.add_argument("--keyframes", type=positive_int, default=None, help="keyframes per stage (default: the preset's)")
    g.add_argument("--size", default=None, metavar="WxH", type=image_size,
                   help="image size, e.g. 320x240 (default: the preset's, 640x480 full / 160x120 small)")
    g.add_argument("--seed", type=non_negative_int, default=0, help="base seed mixed into every sequence (default 0)")
    g.add_argument("--workers", type=positive_int, default=1, help="parallel sequence workers (processes)")
    g.add_argument("--no-fsync", action="store_true", help="skip fsync before each rename (faster, less crash safe)")
    g.add_argument("--verify", action="store_true",
                   help="on resume, check every file of a finished sequence against the SHA-256 in its done.json "
                        "(reads every byte; sizes are always checked) and regenerate any that differ")
    g.add_argument("--quiet", action="store_true", help="no progress bars")
    g.set_defaults(func=cmd_dynthor)

    s = sub.add_parser("stats", help="print statistics of a generated Dyn-THOR folder")
    s.add_argument("dir", type=input_dir, help="dataset folder (holds manifest.json)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument("--verify", action="store_true",
                   help="also check every file against the SHA-256 in its done.json (sizes are always checked)")
    s.set_defaults(func=cmd_stats)


def cmd_dynthor(args) -> int:
    from dsg_env.data.dynthor import GenerationError, generate_dataset, preset_config, split_seeds

    preset = "small" if args.small else args.preset
    over = {"seed": int(args.seed), "fsync": not args.no_fsync}
    if args.realistic:
        over["realistic"] = True
    if args.keyframes is not None:
        over["trajectory"] = {"keyframes": int(args.keyframes)}
    if args.num_sequences is not None:
        over["num_sequences"] = int(args.num_sequences)
    if args.size is not None:
        over["width"], over["height"] = args.size
    cfg = preset_config(preset, **over)  # a ValueError is the CLI's one-line error
    seeds = split_seeds(args.split, args.seeds, cfg.num_sequences)
    try:
        res = generate_dataset(args.out, cfg, seeds=seeds, workers=args.workers, progress=not args.quiet,
                               verify=args.verify)
    except GenerationError as e:  # e.g. an image too small to see the relocated objects
        raise SystemExit(f"{e} (try a larger --size or another --seed)") from e
    for name, detail in res["damaged"].items():
        print(f"{name}: damaged ({detail}): regenerated")
    gen = res["generated"]
    for r in gen:
        print(f"{r['name']}: {r['relocated']} relocated, {r['keyframes']} keyframes/stage, "
              f"{r['total_s']:.1f} s, {r['bytes'] / 1e6:.1f} MB")
    print(f"{args.out}: {len(gen)} generated, {len(res['skipped'])} already complete (skipped)")
    return 0


def cmd_stats(args) -> int:
    from dsg_env.data.dynthor import dataset_stats, format_stats

    st = dataset_stats(args.dir, verify=args.verify)  # DataError / FileNotFoundError: the CLI's one-line error
    print(json.dumps(st, indent=1, default=str) if args.json else format_stats(st))
    return 0
