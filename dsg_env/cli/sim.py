"""``dsg sim ...`` commands: render a built-in scene, show a relocation before/after."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from dsg_env.cli.args import image_side, non_negative_int, output_file

__all__ = ["FIGURE_SUFFIXES", "add_parser", "best_view", "cmd_relocate", "cmd_render", "field_of_view",
           "figure_out", "figure_path", "scene_name"]

FIGURE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("sim", help="built-in simulator: render scenes, show relocations")
    sub = p.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])

    r = sub.add_parser("render", help="write an RGB | depth | instances panel of a scene to PNG")
    _common(r)
    r.add_argument("--view", choices=["best", "agent"], default="best",
                   help="camera: the view that sees the most objects (best) or the agent's start pose")
    r.set_defaults(func=cmd_render)

    q = sub.add_parser("relocate", help="relocate objects and write a before/after figure to PNG")
    _common(q)
    q.add_argument("--num", type=non_negative_int, default=None,
                   help="objects to relocate (default: random, at most 10)")
    q.add_argument("--relocation-seed", type=non_negative_int, default=0, help="seed of the relocation event")
    q.set_defaults(func=cmd_relocate)


def scene_name(value: str) -> str:
    """``type=`` of ``--scene``: a scene name the built-in simulator has."""
    from dsg_env.sim.base import scene_kind

    try:
        scene_kind(value)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return value


def field_of_view(value: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected degrees, got {value!r}") from None
    if not 1.0 <= v <= 170.0:
        raise argparse.ArgumentTypeError(f"the field of view must be within 1..170 degrees, got {v:g}")
    return v


def figure_out(value: str) -> str:
    """``type=`` of ``--out``: a writable figure path or folder (kept as typed: a trailing slash names a folder)."""
    output_file(value)
    return value


def figure_path(value: str, default_name: str) -> Path:
    """Where a figure for ``--out`` goes: inside the folder ``value`` when it is one (or ends with a
    slash), as ``default_name``; else ``value`` itself, ``.png`` added when it has no suffix."""
    out = Path(value).expanduser()
    if out.is_dir() or str(value).endswith(("/", os.sep)):
        return out / default_name
    if not out.suffix:
        return out.with_suffix(".png")
    if out.suffix.lower() not in FIGURE_SUFFIXES:
        raise ValueError(f"--out {out}: a figure is written as {' | '.join(FIGURE_SUFFIXES)}, not {out.suffix}")
    return out


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default="FloorPlan1", type=scene_name,
                   help="FloorPlan1..30 | 201..230 | 301..330 | 401..430")
    p.add_argument("--out", required=True, type=figure_out,
                   help="output figure path (.png, .pdf, .svg, .jpg), or a folder to write SCENE_*.png into")
    p.add_argument("--width", type=image_side, default=300, help="image width (default 300)")
    p.add_argument("--height", type=image_side, default=300, help="image height (default 300)")
    p.add_argument("--fov", type=field_of_view, default=90.0,
                   help="vertical field of view in degrees (default 90)")
    p.add_argument("--seed", type=non_negative_int, default=None, help="layout seed (default: the scene's canonical layout)")
    p.add_argument("--no-shadows", action="store_true", help="skip shadow rays")


def _sim(args):
    from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

    cfg = BuiltinConfig(width=args.width, height=args.height, fov=args.fov, shadows=not args.no_shadows)
    return BuiltinSimulator(cfg, scene=args.scene, seed=args.seed)


def best_view(sim, target_ids=None, horizons=(15.0, 30.0), n_yaw: int = 12, res: int = 64, stride: int = 2,
              compiled=None):
    """The reachable camera pose (position, yaw, horizon) that sees the most objects.

    Scores views by the number of distinct non-structural instances with at least 8 pixels in a
    ``res x res`` instance render, summed over ``compiled`` scene states (default: the current
    one); instances in ``target_ids`` count 100 times. Returns ``(position [3], yaw_deg, horizon_deg)``.
    """
    import numpy as np

    from dsg_env.geometry import yaw_pitch_pose
    from dsg_env.sim.builtin.renderer import RenderConfig, Renderer

    rc = sim.renderer.config
    small = Renderer(RenderConfig(width=res, height=max(1, int(res * rc.height / rc.width)), fov=rc.fov))
    states = compiled or [sim._compiled_scene()]
    structural = {o.instance_id for o in sim.scene.objects if o.category == "structural"}
    targets = set(target_ids or [])
    best, best_score = None, -1.0
    for p in sim.reachable_positions()[::stride]:
        cam = p + np.array([0.0, 0.0, sim.config.camera_height])
        for yaw in np.arange(n_yaw) * 360.0 / n_yaw:
            for h in horizons:
                score = 0.0
                for cs in states:
                    _, _, inst = small.render(cs, yaw_pitch_pose(cam, yaw, h), want_rgb=False)
                    ids, cnt = np.unique(inst, return_counts=True)
                    seen = {int(i) for i, c in zip(ids, cnt) if c >= 8 and i not in structural and i != 0}
                    score += len(seen) + 100.0 * len(seen & targets)
                if score > best_score:
                    best, best_score = (p.copy(), float(yaw), float(h)), score
    return best


def cmd_render(args) -> int:
    from dsg_env.viz.frames import frame_panel_figure

    out = figure_path(args.out, f"{args.scene}_{args.view}.png")
    sim = _sim(args)
    if args.view == "best":
        pos, yaw, h = best_view(sim)
        sim.step("Teleport", position=pos, yaw_deg=yaw, horizon=h)
    f = sim.frame()
    fig = frame_panel_figure(f, title=f"{args.scene} ({sim.scene.kind.replace('_', ' ')}, built-in simulator)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out} ({f.width}x{f.height}, {len(f.instance_ids)} objects in scene)")
    return 0


def cmd_relocate(args) -> int:
    import numpy as np

    from dsg_env.sim.builtin.renderer import CompiledScene
    from dsg_env.sim.relocation import relocate_random
    from dsg_env.viz.frames import before_after_figure

    out = figure_path(args.out, f"{args.scene}_relocation.png")
    sim = _sim(args)
    scene = sim.scene

    before_state = scene.layout_state()
    cs_before = CompiledScene(scene)
    moves = relocate_random(scene, np.random.default_rng(args.relocation_seed), args.num,
                            reachable_xy=sim.reachable_positions()[:, :2])
    if not moves:
        raise SystemExit("no object could be relocated in this scene")
    after_state = scene.layout_state()
    cs_after = CompiledScene(scene)
    iid = {o.object_id: o.instance_id for o in scene.objects}
    targets = {iid[m.object_id] for m in moves}
    pos, yaw, h = best_view(sim, target_ids=targets, compiled=[cs_before, cs_after])
    sim.step("Teleport", position=pos, yaw_deg=yaw, horizon=h)
    after = sim.frame()
    scene.apply_layout(before_state)
    before = sim.render_pose(sim.camera_pose())
    scene.apply_layout(after_state)
    info = sim.room_info()
    occ = info.occupancy
    extent = (0.0, occ.shape[1] * info.occupancy_resolution, 0.0, occ.shape[0] * info.occupancy_resolution)
    fps = [(o.aabb().min[:2], o.aabb().max[:2], o.object_type) for o in scene.objects
           if o.category == "furniture" and o.enabled and o.aabb().min[2] < 1.2]
    moved = [{"instance_id": iid[m.object_id], "label": m.object_type, "old": m.old_position, "new": m.new_position}
             for m in moves]
    title = (f"{args.scene} ({scene.kind.replace('_', ' ')}): {len(moves)} objects relocated - "
             + ", ".join(f"{m.object_type} {m.from_receptacle.split('|')[0]}->{m.to_receptacle.split('|')[0]}"
                         for m in moves[:4]) + (" ..." if len(moves) > 4 else ""))
    fig = before_after_figure(before, after, moved, occupancy=occ, occupancy_extent=extent, footprints=fps,
                              title=title, camera=(pos[0], pos[1], yaw))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    for m in moves:
        print(f"{m.object_id}: {m.from_receptacle} -> {m.to_receptacle}{' (inside)' if m.inside else ''}")
    print(f"wrote {out}")
    return 0
