"""``dsg demo``: the whole DSG stack on one built-in kitchen, offline, on a CPU.

1. Generate a two-stage Dyn-THOR kitchen sequence (same camera path; a few objects relocated).
2. Run DSG with the offline defaults (oracle perception, CPU rasterizer, geometric reasoner with
   the rule-based describer): stage 1 builds the map, stage 2 revisits it with dual-view change
   detection.
3. Print the change states found against the ground truth and the scene graph; write a report
   folder: before/after frames, the map rendered at the optimal viewpoint next to the observation,
   a top-down map coloured by state, the scene graph drawing, ``scene_graph.json`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dsg_env.cli.args import (
    add_config_overrides,
    image_side,
    int_at_least,
    non_negative_int,
    output_dir,
    positive_int,
)

__all__ = ["add_parser", "run_demo"]


def add_parser(sub) -> None:
    sub.add_parser("demo", help="DSG on a built-in kitchen: changes, scene graph and figures (offline)",
                   formatter_class=argparse.ArgumentDefaultsHelpFormatter, arguments=_arguments)


def _arguments(p: argparse.ArgumentParser) -> None:
    from dsg_env.pipeline import METHODS

    p.add_argument("--out", default="demo_out", type=output_dir, help="report folder")
    p.add_argument("--seed", type=non_negative_int, default=0, help="Dyn-THOR seed (0 = FloorPlan1, a kitchen)")
    p.add_argument("--keyframes", type=int_at_least(2), default=16, help="keyframes per stage")
    p.add_argument("--relocated", type=positive_int, default=3, help="objects relocated between the stages (max)")
    p.add_argument("--method", default="dsg", choices=sorted(METHODS), help="method of the pipeline registry")
    p.add_argument("--width", type=image_side, default=160)
    p.add_argument("--height", type=image_side, default=120)
    add_config_overrides(p)
    p.set_defaults(func=_demo)


def _demo(args) -> int:
    from dsg_env.data.dynthor import GenerationError

    try:
        run_demo(Path(args.out), seed=args.seed, keyframes=args.keyframes, relocated=args.relocated,
                 method=args.method, width=args.width, height=args.height, overrides=args.overrides)
    except GenerationError as e:  # e.g. an image too small to see the relocated objects
        raise SystemExit(f"{e} (try a larger --width/--height or another --seed)") from e
    return 0


def run_demo(out: Path, seed: int = 0, keyframes: int = 16, relocated: int = 3, method: str = "dsg",
             width: int = 160, height: int = 120, progress: bool = True, log=print, overrides=()) -> dict:
    """Run the demo into ``out``; returns the summary written to ``summary.json``. ``overrides``:
    ``dotted.path=VALUE`` assignments to the ``DSGConfig`` (:func:`dsg_env.config.override`)."""
    from tqdm.auto import tqdm

    from dsg_env.config import override
    from dsg_env.data.dynthor import DynThorSequence, generate_sequence, preset_config, sequence_name
    from dsg_env.data.io import write_json_atomic
    from dsg_env.eval.nodes import evaluate_nodes, gt_objects_from_graph, pred_objects_from_graph
    from dsg_env.pipeline import DSG, DSGConfig

    t0 = time.perf_counter()
    dcfg = DSGConfig(method=method)
    dcfg.map.width, dcfg.map.height = width, height
    dcfg = override(dcfg, overrides)  # a bad assignment fails here, before the generation
    out.mkdir(parents=True, exist_ok=True)
    cfg = preset_config("small", num_sequences=1, min_relocated=min(2, relocated), max_relocated=relocated,
                        trajectory={"keyframes": keyframes}, width=width, height=height)
    log(f"[1/4] generating a two-stage sequence (seed {seed}, {keyframes} keyframes per stage, {width}x{height})")
    generate_sequence(out / "data", seed, cfg, progress=progress)
    seq = DynThorSequence(out / "data" / sequence_name(seed))
    log(f"      {seq.scene} ({seq.kind}); relocated: " + ", ".join(
        f"{r['objectType']} {r['fromReceptacle'].split('|')[0]} -> {r['toReceptacle'].split('|')[0]}"
        for r in seq.relocations))

    dsg = DSG(dcfg)
    best_view = None  # (uncertain-object count, stage-2 keyframe, ChangeReport) with an optimal viewpoint

    def keep_best_view(f, rep):
        nonlocal best_view
        ch = rep.change
        if ch is not None and ch.viewpoint is not None and (best_view is None or len(ch.optimal) > best_view[0]):
            best_view = (len(ch.optimal), f, ch, dsg.historical)

    for k, stage in enumerate(seq.stages):
        log(f"[{2 + k}/4] {stage}: {'mapping' if k == 0 else 'revisit with dual-view change detection'}")
        frames = seq.frames(stage)
        if progress:
            frames = tqdm(frames, total=seq.num_keyframes(stage), desc=stage, unit="kf", disable=None)
        graph = dsg.run_stage(frames, graph=k == len(seq.stages) - 1, on_update=keep_best_view).graph
    gt = seq.gt_graph(-1, observed_only=True)
    nm = evaluate_nodes(pred_objects_from_graph(graph, points=dsg.points_by_node()), gt_objects_from_graph(gt))

    log("[4/4] results")
    changes = _print_changes(dsg, seq, graph, log)
    log("\nScene graph G = (V, E): " + f"{len(graph)} nodes, {graph.num_edges} edges")
    for s, p, o in sorted(graph.edges()):
        log(f"  {s} --{p}--> {o}")
    log(f"\nNode metrics vs ground truth: P {nm.precision:.2f}  R {nm.recall:.2f}  F1 {nm.f1:.2f}  "
        f"MRR {nm.mrr:.2f} ({nm.n_residual}/{nm.n_missing} moved objects still at their old place in the map)")

    figs = _figures(out, seq, dsg, graph, best_view)
    graph.save(out / "scene_graph.json")
    summary = {"sequence": seq.name, "scene": seq.scene, "method": method, "run_info": dsg.run_info(),
               "relocations": seq.relocations, "changes": changes,
               "nodes": {"precision": nm.precision, "recall": nm.recall, "f1": nm.f1, "mrr": nm.mrr,
                         "tp": nm.tp, "n_pred": nm.n_pred, "n_gt": nm.n_gt},
               "figures": figs, "seconds": time.perf_counter() - t0}
    from dsg_env.bench.runner import json_safe

    write_json_atomic(out / "summary.json", json_safe(summary))
    log(f"\nwrote {out}/: " + ", ".join(figs + ["scene_graph.json", "summary.json"]) +
        f"  ({summary['seconds']:.0f} s)")
    return summary


def _dominant(source_ids: dict) -> str | None:
    return max(source_ids, key=source_ids.get) if source_ids else None


def _print_changes(dsg, seq, graph, log) -> list[dict]:
    """Each relocated object: what became of its stage-1 map object, and was it mapped anew at its new place?

    Map objects are traced to ground truth through the oracle detections' source ids (debug data the
    map keeps; the method never uses them).
    """
    rows = []
    log("\nChange states (ground truth vs DSG):")
    moved = {r["objectId"] for r in seq.relocations}
    live = list(dsg.map.objects_by_id.values())
    for r in seq.relocations:
        oid = r["objectId"]
        old_live = [o for o in live if o.stage_created == 0 and _dominant(o.source_ids) == oid]
        old_gone = [x for x in dsg.map.removed if x.get("stage_created") == 0 and _dominant(x.get("source_ids", {})) == oid]
        new = [o for o in live if o.stage_created >= 1 and _dominant(o.source_ids) == oid]
        if old_gone and not old_live:
            old_state = "removed: " + old_gone[0]["reason"]
        elif old_live:
            old_state = ", ".join(f"still in map as {dsg.node_id(o.obj_id)} ({o.state})" for o in old_live)
        else:
            old_state = "never mapped in stage 1"
        new_state = ("appeared as " + ", ".join(dsg.node_id(o.obj_id) for o in new)) if new else "not mapped"
        rows.append({"object": oid, "type": r["objectType"], "old": old_state, "new": new_state})
        log(f"  {r['objectType']:<12} GT missing at old place -> {old_state}; GT appeared at new place -> {new_state}")
    wrong = [x for x in dsg.map.removed if x["reason"].startswith("missing") and x.get("stage_created") == 0
             and _dominant(x.get("source_ids", {})) not in moved]
    log(f"  unchanged objects wrongly removed: {len(wrong)}" + (f" ({', '.join(x['label'] for x in wrong)})"
                                                                if wrong else ""))
    return rows


def _figures(out: Path, seq, dsg, graph, best_view) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np
    import torch

    from dsg_env.sim.builtin.simulator import BuiltinSimulator
    from dsg_env.viz.common import save_figure
    from dsg_env.viz.compare import optimal_view_figure
    from dsg_env.viz.frames import before_after_figure
    from dsg_env.viz.graph_plot import graph_figure
    from dsg_env.viz.topdown import topdown_figure

    names = []
    # before / after: the keyframe that sees the first relocated object's old place best in stage 1
    r0 = seq.relocations[0]
    iid = {v: k for k, v in seq.instance_ids.items()}.get(r0["objectId"])
    frames1 = list(seq.frames(0))
    counts = [int((f.instance == iid).sum()) if iid is not None else 0 for f in frames1]
    i = int(np.argmax(counts))
    moved = [{"instance_id": {v: k for k, v in seq.instance_ids.items()}.get(r["objectId"]), "label": r["objectType"],
              "old": r["oldPosition"], "new": r["newPosition"]} for r in seq.relocations]
    fig = before_after_figure(frames1[i], seq.frame(1, i), moved, title=f"{seq.scene}: keyframe {i}, stage 1 vs 2")
    save_figure(fig, out / "before_after.png", close=True)
    names.append("before_after.png")

    if best_view is not None:
        _, f, ch, hist = best_view
        vp = ch.viewpoint
        m = dsg.map
        W, H = m.config.width, m.config.height
        from dsg_env.mapping.semantic_map import resize_frame

        fr = resize_frame(f, W, H)
        with torch.no_grad():
            cur = m.render(fr.K, fr.T_wc, W, H).rgb.numpy()
            hist_opt = m.render(fr.K, vp.T_wc, W, H, store=hist).rgb.numpy()
            now_opt = m.render(fr.K, vp.T_wc, W, H).rgb.numpy()
        lam = list(ch.optimal.values())
        fig = optimal_view_figure(vp.losses, fr.rgb, hist_opt, components={"frustum": vp.frustum, "visibility": vp.vis},
                                  current_label=f"observation (keyframe {f.index})",
                                  optimal_label="historical map at the optimal view",
                                  title=f"optimal viewpoint for {len(ch.optimal)} uncertain object(s); "
                                        f"lambda* = {', '.join(f'{x:.2f}' for x in lam)}")
        save_figure(fig, out / "optimal_view.png", close=True)
        import matplotlib.pyplot as plt

        fig2, ax = plt.subplots(1, 3, figsize=(13, 3.8))
        for a, img, t in zip(ax, [cur, hist_opt, now_opt], ["current map, current view", "historical map, optimal view",
                                                            "current map, optimal view"], strict=True):
            a.imshow(np.clip(img, 0, 1))
            a.set_title(t, fontsize=9)
            a.axis("off")
        fig2.tight_layout()
        save_figure(fig2, out / "map_renders.png", close=True)
        names += ["optimal_view.png", "map_renders.png"]

    else:  # no object was uncertain in this run: show the current-view comparison of the last keyframe
        from dsg_env.mapping.semantic_map import resize_frame
        from dsg_env.viz.compare import ssim_comparison_figure

        m = dsg.map
        fr = resize_frame(seq.frame(1, seq.num_keyframes(1) - 1), m.config.width, m.config.height)
        with torch.no_grad():
            cur = m.render(fr.K, fr.T_wc, m.config.width, m.config.height).rgb.numpy()
        fig = ssim_comparison_figure(np.clip(cur, 0, 1), fr.rgb, labels=("map render", "observation"),
                                     title="no uncertain object in this run: current-view render vs observation")
        save_figure(fig, out / "map_vs_observation.png", close=True)
        names.append("map_vs_observation.png")

    sim = BuiltinSimulator()
    sim.reset(seq.scene, seed=seq.annotations.get("layout_seed"))
    fig = topdown_figure(graph, room=sim.room_info(), trajectory=seq.poses(1),
                         title=f"{seq.scene}: DSG scene graph after the revisit (colour = state)")
    save_figure(fig, out / "topdown.png", close=True)
    fig = graph_figure(graph, title="scene graph G = (V, E)")
    save_figure(fig, out / "scene_graph.png", close=True)
    return names + ["topdown.png", "scene_graph.png"]
