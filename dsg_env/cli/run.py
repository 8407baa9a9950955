"""``dsg run``: any method on any reader's sequence; writes each stage's scene graph, the changes and the map.

This is how a user brings their own RGB-D data::

    dsg run --format rgbd --data visit1/ --data visit2/ --method dsg --perception foundation --out out/
    dsg run --format dynthor --data dynthor/0000_FloorPlan1 --method dsg --out out/
    dsg run --format 3rscan --data 3RScan/ --rescan <scan id> --method dsg --perception foundation --out out/

Every ``--data`` of ``rgbd`` is one stage (a visit); Dyn-THOR sequences and 3RScan pairs bring their
own two stages. ``--resume-map DIR`` starts from a map saved by an earlier run (e.g. stage 1 saved
days ago) and runs the given data as the next stage.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from dsg_env.cli.args import add_config_overrides, image_side, input_dir, output_dir, positive_int

__all__ = ["add_parser", "ground_truth_of", "node_metrics_line", "run_sequence", "SizedFrames", "stages_of"]

if TYPE_CHECKING:
    from dsg_env.geometry import Frame


def add_parser(sub) -> None:
    sub.add_parser("run", help="run a method on a sequence (dynthor | 3rscan | rgbd), write graphs and map",
                   formatter_class=argparse.ArgumentDefaultsHelpFormatter, arguments=_arguments)


def _arguments(p: argparse.ArgumentParser) -> None:
    from dsg_env.pipeline import METHODS

    p.add_argument("--data", required=True, action="append",
                   help="sequence folder (dynthor), dataset root (3rscan), or one folder per stage (rgbd; repeat)")
    p.add_argument("--format", required=True, choices=["dynthor", "3rscan", "rgbd"])
    p.add_argument("--method", default="dsg", choices=sorted(METHODS))
    p.add_argument("--perception", default="oracle", choices=["oracle", "oracle-noisy", "foundation"],
                   help="oracle needs instance images (Dyn-THOR); real data needs foundation")
    p.add_argument("--out", required=True, type=output_dir, help="output folder")
    p.add_argument("--rescan", default=None, help="3RScan rescan id (its reference is stage 1)")
    p.add_argument("--stride", type=positive_int, default=1, help="use every k-th frame")
    p.add_argument("--width", type=image_side, default=160)
    p.add_argument("--height", type=image_side, default=120)
    p.add_argument("--resume-map", default=None, type=input_dir, help="a map folder saved by an earlier run: continue from it")
    p.add_argument("--no-relations", action="store_true", help="skip relation reasoning")
    add_config_overrides(p)
    p.set_defaults(func=_run)


class SizedFrames:
    """An iterable of frames that knows how many it yields (the progress bars' total)."""

    def __init__(self, frames: Iterable[Frame], total: int):
        self.frames, self.total = frames, int(total)

    def __iter__(self) -> Iterator[Frame]:
        return iter(self.frames)

    def __len__(self) -> int:
        return self.total


def stages_of(fmt: str, data: list[str], rescan: str | None = None, stride: int = 1) -> list[tuple[str, Iterable[Frame]]]:
    """``[(stage name, frames)]`` of a dataset in one of the reader formats (``len(frames)`` is the
    stage's frame count after the stride)."""
    if fmt == "dynthor":
        from dsg_env.data.dynthor import DynThorSequence

        if len(data) != 1:
            raise ValueError("--format dynthor takes one --data (a sequence folder)")
        seq = DynThorSequence(data[0])
        return [(s, SizedFrames(seq.frames(s, stride=stride), -(-seq.num_keyframes(s) // stride)))
                for s in seq.stages]
    if fmt == "3rscan":
        from dsg_env.data.threerscan import ThreeRScan, ThreeRScanConfig

        if len(data) != 1 or not rescan:
            raise ValueError("--format 3rscan takes one --data (the dataset root) and --rescan SCAN_ID")
        pair = ThreeRScan(data[0], ThreeRScanConfig(stride=stride)).pair(rescan)
        return [(name, SizedFrames(scan.frames(), -(-len(scan) // stride)))
                for name, scan in (("reference", pair.reference), ("rescan", pair.rescan))]
    if fmt == "rgbd":
        from dsg_env.data.rgbd import RGBDFolder, RGBDFolderConfig

        return [(Path(d).name, RGBDFolder(d, RGBDFolderConfig(stride=stride))) for d in data]
    raise ValueError(f"unknown format {fmt!r} (dynthor | 3rscan | rgbd)")


def ground_truth_of(fmt: str, data: list[str]):
    """A callable ``(final graph, points by node) -> node metrics dict`` scoring a run as ``dsg bench``
    does, when the sequence has ground truth (Dyn-THOR); else None."""
    if fmt != "dynthor":
        return None
    from dsg_env.bench.runner import BenchConfig, evaluate_graph
    from dsg_env.data.dynthor import DynThorSequence

    seq, cfg = DynThorSequence(data[0]), BenchConfig()
    return lambda graph, points: evaluate_graph(graph, points, seq, cfg)[0]


def _checked(frames: Iterable[Frame], perception: str) -> Iterable[Frame]:
    def gen():
        for f in frames:
            if perception.startswith("oracle") and f.instance is None:
                raise ValueError(f"frame {f.index} has no instance image: oracle perception needs one (the "
                                 "simulator and Dyn-THOR provide it); use --perception foundation for real data")
            yield f

    return SizedFrames(gen(), len(frames)) if hasattr(frames, "__len__") else gen()


def run_sequence(stages, dsg, out: Path, relations: bool = True, progress: bool = True,
                 log=print, evaluate=None) -> dict:
    """Drive ``dsg`` through the stages; after each, write its scene graph and changes, then the map.

    ``evaluate(graph, points_by_node)`` (see :func:`ground_truth_of`) scores the final graph; its node
    metrics are logged and written to ``run.json`` under ``"nodes"``.
    """
    from dsg_env.data.io import write_json_atomic
    from dsg_env.mapping.io import save_map

    out.mkdir(parents=True, exist_ok=True)
    summary = {"run_info": dsg.run_info(), "stages": []}
    for k, (name, frames) in enumerate(stages):
        if progress:
            from tqdm.auto import tqdm

            # total: a bar with an ETA; disable=None: no bar (no carriage returns) when stderr is not a terminal
            frames = tqdm(frames, total=len(frames) if hasattr(frames, "__len__") else None,
                          desc=f"stage {name}", unit="kf", disable=None)
        t0 = time.perf_counter()
        run = dsg.run_stage(frames, relations=relations)  # a revisit after the first stage or a loaded map
        n, skipped, g = run.keyframes, run.skipped, run.graph
        g.save(out / f"scene_graph_{k}_{name}.json")
        states = {n_.id: n_.state for n_ in g.nodes()}
        removed = [{kk: v for kk, v in r.items()} for r in dsg.map.removed if r["stage"] == dsg.stage]
        st = {"stage": name, "index": k, "keyframes": n, "skipped": skipped, "seconds": time.perf_counter() - t0,
              "nodes": len(g), "edges": g.num_edges, "states": states, "removed": removed}
        write_json_atomic(out / f"changes_{k}_{name}.json", st)
        summary["stages"].append({kk: v for kk, v in st.items() if kk != "states"})
        log(f"stage {name}: {n} keyframes ({skipped} skipped), {len(g)} objects, {g.num_edges} relations, "
            f"{len(removed)} removed")
    if evaluate is not None:
        nm = evaluate(g, dsg.points_by_node())
        summary["nodes"] = {k: v for k, v in nm.items() if k in ("precision", "recall", "f1", "mrr", "tp", "n_pred",
                                                                 "n_gt", "n_missing", "n_residual")}
        log(node_metrics_line(nm))
    save_map(dsg.map, out / "map")
    write_json_atomic(out / "run.json", summary)
    return summary


def node_metrics_line(nm: dict) -> str:
    """One line of node metrics (a ``NodeMetrics.to_dict()``), MRR spelled out."""
    def pct(x):
        return "n/a" if x is None or x != x else f"{100 * x:.1f}"

    return (f"nodes vs ground truth: P {pct(nm['precision'])}  R {pct(nm['recall'])}  F1 {pct(nm['f1'])}  "
            f"MRR {pct(nm['mrr'])} (Missing Residual Rate: {nm['n_residual']}/{nm['n_missing']} moved objects "
            "still mapped at their old place; lower is better)")


def _run(args) -> int:
    from dsg_env.config import override
    from dsg_env.pipeline import DSG, DSGConfig

    cfg = DSGConfig(method=args.method, perception=args.perception)
    cfg.map.width, cfg.map.height = args.width, args.height
    cfg = override(cfg, args.overrides)  # a bad --set is the CLI's one-line error, before any work
    # unreadable data (ValueError, DataError, OSError) is the CLI's one-line error, before any work
    stages = stages_of(args.format, args.data, args.rescan, args.stride)
    stages = [(n, _checked(fr, cfg.perception.kind)) for n, fr in stages]
    evaluate = ground_truth_of(args.format, args.data)
    dsg = DSG(cfg)
    if args.resume_map:
        from dsg_env.mapping.io import MapFileError, load_map

        try:
            dsg.map = load_map(args.resume_map)
        except MapFileError as e:
            print(f"error: --resume-map: {e}", file=sys.stderr)
            return 2
        dsg.historical = None
    run_sequence(stages, dsg, Path(args.out), relations=not args.no_relations,
                 log=lambda s: print(s, file=sys.stderr), evaluate=evaluate)
    print(f"wrote {args.out}: scene_graph_*.json, changes_*.json, map/, run.json")
    return 0
