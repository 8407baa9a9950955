"""Trace each relocated object's old map instance through a revisit's keyframes.

For every Dyn-THOR sequence: run one method (default ``dsg``), and for every stage-2 keyframe print, per
relocated object whose stage-1 instance is still in the map, how much of its old place the frame sees
(ground-truth pixels of the object in the stage-1 frame at the same pose: both stages share one
trajectory), and what change detection said (skipped and why / stable / uncertain -> lambda* / missing).
It ends with one class per relocated object (why its old instance survived, or when it was culled) and,
for stable objects, every cull.

    PYTHONPATH=$PWD python benchmarks/change_trace.py --data /work/bench/small --stride 2 [--sequences a,b]
        [--method dsg] [--set change.current.tau_low=0.3 ...] [--quiet]
"""

from __future__ import annotations

import argparse
import pickle
from collections import Counter
from pathlib import Path

import numpy as np

from dsg_env import config as _config
from dsg_env.bench.runner import BenchConfig, evaluate_graph, relocation_audit
from dsg_env.data.dynthor.read import DynThorDataset
from dsg_env.graph.state import NodeState
from dsg_env.mapping.semantic_map import resize_frame
from dsg_env.pipeline import DSG, METHODS, DSGConfig


def owner(o_source_ids: dict, inst: dict) -> str | None:
    if not o_source_ids:
        return None
    sid = max(o_source_ids.items(), key=lambda kv: kv[1])[0]
    if isinstance(sid, str) and not sid.lstrip("-").isdigit():
        return sid
    return inst.get(int(sid))


def classify(events: list[dict], culled: bool) -> str:
    """One label for an old instance's history over the revisit."""
    if culled:
        return "culled"
    seen = [e for e in events if e["gt_px"] > 0]
    if not seen:
        return "never in view (no keyframe sees the old place)"
    judged = [e for e in seen if e["state"] is not None]
    if not judged:
        reasons = Counter(e["reason"].split(" (")[0].split(" on ")[0] for e in seen)
        return "in view but always skipped: " + ", ".join(f"{k} x{v}" for k, v in reasons.most_common())
    if any(e["reason"].startswith("associated") for e in judged):
        return "re-associated with a detection (trusted Stable)"
    if any(e["state"] == "uncertain" for e in judged):
        return "uncertain, optimal view said consistent (lambda* >= tau_low)"
    return "judged Stable by the current view (lambda >= tau_high)"


def probe(dsg, oid: int, radii=(0.02, 0.03, 0.05)) -> dict | None:
    """Candidate evidences at the newest keyframe for one object: the share of its historical body footprint
    whose observed 3D point lies farther than r from every historical Gaussian mean of the object (per r),
    and the share whose observed depth lies within vacated_margin + extent of its own rendered surface."""
    import torch
    from scipy.spatial import cKDTree

    from dsg_env.geometry import backproject
    from dsg_env.mapping.render import render_gaussians

    hist = dsg.historical
    if hist is None or not bool((hist.obj_ids == oid).any()):
        return None
    m, kf = dsg.map, dsg.map.keyframes[-1]
    W, H = m.config.width, m.config.height
    cc = dsg.config.change.current
    sel = hist.obj_ids == oid
    with torch.no_grad():
        own = render_gaussians(hist, kf.K, W, H, T_wc=kf.T_wc, subset=sel, backend=m.config.backend,
                               colors=hist.scales.max(dim=1).values[:, None].expand(-1, 3))
    a = own.alpha.cpu().numpy()
    full = m.render(kf.K, kf.T_wc, W, H, object_ids=[oid], store=hist).object_masks(cc.mask_threshold)[0]
    body_all = a >= cc.vacated_core
    vis = float((full & body_all).sum() / max(1, body_all.sum()))
    body = body_all & (kf.depth > 0)
    n = int(body.sum())
    if n < 3:
        return {"n": n}
    with torch.no_grad():  # the historical map without the object: what lies behind its place
        rest = render_gaussians(hist, kf.K, W, H, T_wc=kf.T_wc, subset=~sel, backend=m.config.backend)
    ra = rest.alpha.cpu().numpy()[body]
    rr = rest.expected_depth.cpu().numpy()[body]
    ext = np.where(a > 1e-3, own.rgb[..., 0].cpu().numpy() / np.maximum(a, 1e-3), 0.0)[body]
    r = own.expected_depth.cpu().numpy()[body]
    d = kf.depth[body]
    pts = backproject(kf.depth, kf.K, kf.T_wc, mask=body)
    tree = cKDTree(hist.means[sel].detach().cpu().numpy())
    dist, _ = tree.query(pts)
    out = {"n": n, "vis": vis, "present": float((np.abs(d - r) <= cc.vacated_margin + ext).mean()),
           "near": float((d < r - cc.occlusion_margin).mean()),
           "rest_cov": float((ra >= cc.vacated_core).mean()),
           "sep": float(((ra >= cc.vacated_core) & (rr > r + cc.vacated_margin + ext)).mean()),
           "rest_better": float(((ra >= cc.vacated_core) & (np.abs(d - rr) < np.abs(d - r))).mean()),
           "rest_better_sm": float(((ra >= cc.vacated_core) & (np.abs(d - rr) < np.abs(d - r))
                                    & (d > r + 0.01)).mean()),
           "nn_med": float(np.median(dist)), "e_med": float(np.median(d - r)), "ext_med": float(np.median(ext))}
    for rad in radii:
        out[f"far{int(rad * 100)}"] = float((dist > rad).mean())
    return out


def fmt_probe(p: dict | None) -> str:
    if not p:
        return ""
    return " probe[" + " ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in p.items()) + "]"


class ErasureTracer:
    """``--erasure``: wraps the map optimisation to find which fit erased an object, and whether it was occluded there.

    Per ``optimize`` call: the kind (``map``: the keyframe's window; ``refine``: the optimal view's refinement),
    each object's opacity mass (sum of its Gaussians' opacities) before and after, and per fitted keyframe the
    earlier-stage objects supervised as absent, with the object's own surface rendered alone (the store before the
    fit) against the observed depth over its opaque body (own alpha >= 0.5, valid depth): the share observed nearer
    than its surface by more than ``margin`` (occluded), within ``margin`` (seen in place), farther (vacated).
    """

    def __init__(self, margin: float = 0.1):
        from dsg_env.mapping import optimization

        self.opt, self.margin, self.calls, self.m = optimization, margin, [], None
        self._fit, self._optimize = optimization.fit_targets, optimization.optimize
        optimization.fit_targets, optimization.optimize = self.fit_targets, self.optimize

    def close(self) -> None:
        self.opt.fit_targets, self.opt.optimize = self._fit, self._optimize

    @staticmethod
    def mass(m) -> dict[int, float]:
        import torch

        with torch.no_grad():
            ids, op = m.store.obj_ids, m.store.opacities.reshape(-1)
            u, inv = torch.unique(ids, return_inverse=True)
            s = torch.zeros(len(u), dtype=op.dtype).index_add_(0, inv, op)
        return {int(a): float(b) for a, b in zip(u.tolist(), s.tolist(), strict=True)}

    def fit_targets(self, m, frames, dev):
        import torch

        from dsg_env.mapping.render import render_gaussians

        out = self._fit(m, frames, dev)
        rec = {}
        for kf, ids, *_ in out:
            det = {int(i) for i in np.unique(kf.labels)}
            absent = {}
            for o in ids:
                if o in det:
                    continue
                sel = m.store.obj_ids == o
                with torch.no_grad():
                    own = render_gaussians(m.store, kf.K, m.config.width, m.config.height, T_wc=kf.T_wc, subset=sel,
                                           backend=m.config.backend)
                a = own.alpha.cpu().numpy()
                body = (a >= 0.5) & (kf.depth > 0)
                if not body.any():
                    absent[o] = (0, float("nan"), float("nan"), float("nan"))
                    continue
                r, d = own.expected_depth.cpu().numpy()[body], kf.depth[body]
                absent[o] = (int(body.sum()), float((d < r - self.margin).mean()),
                             float((np.abs(d - r) <= self.margin).mean()), float((d > r + self.margin).mean()))
            rec[kf.index] = absent
        self._absent = rec
        return out

    @staticmethod
    def mask_px(m, ids: list[int]) -> dict[int, int]:
        """Rendered mask pixels of ``ids`` at the newest keyframe (the change checks' threshold)."""
        if not ids or not m.keyframes:
            return {}
        kf = m.keyframes[-1]
        r = m.render(kf.K, kf.T_wc, object_ids=ids)
        return {o: int(x.sum()) for o, x in zip(ids, r.object_masks(0.3), strict=True)}

    def optimize(self, m, iterations=None, keyframes=None, only=None, lr_scale=None):
        if m.stage == 0:
            return self._optimize(m, iterations, keyframes, only, lr_scale)
        kf = m.keyframes[-1]
        ids = [o for o in m.visible_objects(kf.K, kf.T_wc, m.config.width, m.config.height)
               if m.objects_by_id[o].stage_created < m.stage]
        before, px0 = self.mass(m), self.mask_px(m, ids)
        self._absent = {}
        losses = self._optimize(m, iterations, keyframes, only, lr_scale)
        self.calls.append({"kind": "map" if only is None else "refine", "kf": kf.index, "before": before,
                           "after": self.mass(m), "absent": self._absent, "px0": px0,
                           "px1": self.mask_px(m, [o for o in ids if o in m.objects_by_id])})
        return losses

    def erased_by(self, oid: int) -> dict | None:
        """The call that shrank ``oid``'s rendered mask at its keyframe the most (pixels), with its opacity mass
        and absent-supervision records; plus the summed mask pixels lost over the stage's calls."""
        best, lost = None, 0
        for c in self.calls:
            b, a = c["px0"].get(oid), c["px1"].get(oid, 0)
            if b is None:
                continue
            lost += max(0, b - a)
            if best is None or b - a > best[0]:
                best = (b - a, c)
        if best is None:
            return None
        _, c = best
        recs = {k: v[oid] for k, v in c["absent"].items() if oid in v}
        return {"kind": c["kind"], "kf": c["kf"], "mass": (round(c["before"].get(oid, 0.0), 1),
                round(c["after"].get(oid, 0.0), 1)), "px": (c["px0"][oid], c["px1"].get(oid, 0)), "lost": lost,
                "absent_in": recs,
                "history": [(c["kind"], c["kf"], c["px0"].get(oid), c["px1"].get(oid), round(c["before"].get(oid, 0), 1),
                             round(c["after"].get(oid, 0), 1),
                             {k: tuple(round(x, 2) for x in v[oid]) for k, v in c["absent"].items() if oid in v})
                            for c in self.calls if oid in c["before"]]}

    def occlusion_shares(self, oids: set[int]) -> list[float]:
        """Occluded share of every absent supervision of ``oids`` over the stage (one per call and frame)."""
        return [v[1] for c in self.calls for rec in c["absent"].values() for o, v in rec.items()
                if o in oids and v[0] > 0]


def fmt_erasure(e: dict | None) -> str:
    if not e:
        return " erased-by: none"
    recs = "; ".join(f"kf {k}: {v[0]} px occluded {v[1]:.2f} in-place {v[2]:.2f} vacated {v[3]:.2f}"
                     for k, v in e["absent_in"].items()) or "not supervised as absent"
    return (f" erased-by: {e['kind']} fit at kf {e['kf']} (mask {e['px'][0]} -> {e['px'][1]} px, opacity mass "
            f"{e['mass'][0]} -> {e['mass'][1]}; {e['lost']} px lost over all fits); absent in: {recs}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--sequences", default=None)
    ap.add_argument("--method", default="dsg")
    ap.add_argument("--perception", default="oracle")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--probe", action="store_true", help="print candidate depth evidences (slow)")
    ap.add_argument("--erasure", action="store_true",
                    help="find the fit that erased each culled object and whether it was occluded there")
    ap.add_argument("--cache", default=None, help="folder of stage-1 map pickles (reused across runs)")
    a = ap.parse_args()
    ds = DynThorDataset(a.data)
    names = a.sequences.split(",") if a.sequences else None
    classes: Counter = Counter()
    stable_culls = []
    stable_behind: list[float] = []  # the depth-vacated fraction of unmatched stable objects' checks
    stable_behind_small: list[float] = []  # ... of those with a mask under 31 px
    stable_vacated: list[float] = []  # the own-depth evidence (ViewCheck.vacated) of unmatched stable objects
    stable_vacated_small: list[float] = []  # ... of those under the size guard
    totals = Counter()
    stable_probe: list = []  # --probe: candidate evidences of unmatched stable objects' checks
    occluded_log: list = []  # Eq. 14 comparisons skipped as newly occluded at (R*, t*)
    erasures: list = []  # --erasure: (kind, sequence, label, erasure) per culled object
    absent_occ = {"stable": [], "relocated": []}  # --erasure: occluded shares of absent supervisions
    for seq in ds:
        if names and seq.name not in names:
            continue
        cfg = DSGConfig(method=a.method, perception=a.perception)
        cfg.map.width, cfg.map.height = 160, 120
        if a.set:
            cfg = _config.override(cfg, a.set)
        dsg = None
        # stage 1 does not depend on the change settings: every mask-association method shares it
        key = "dsg" if METHODS[a.method].association == "mask" else a.method
        cache = Path(a.cache) / f"{seq.name}_{key}_{a.perception}_{a.stride}.pkl" if a.cache else None
        if cache is not None and cache.is_file():
            dsg = DSG(cfg)
            state = pickle.loads(cache.read_bytes())
            state.pop("config"), state.pop("spec")
            vars(dsg).update(state)
            dsg.map.config = dsg.config.map  # the revisit runs with this run's map settings (--set map.*)
        if dsg is None:
            dsg = DSG(cfg)
            dsg.run_stage(seq.frames(0, stride=a.stride), graph=False)
            if cache is not None:
                cache.parent.mkdir(parents=True, exist_ok=True)
                cache.write_bytes(pickle.dumps({k: v for k, v in vars(dsg).items() if k != "detector"}))
        inst = seq.instance_ids
        rev_inst = {v: k for k, v in inst.items()}
        moved = {r["objectId"] for r in seq.relocations}
        old = {}  # gt id -> map obj id (stage-1 instances of relocated objects)
        for oid, o in dsg.map.objects_by_id.items():
            g = owner(dict(o.source_ids), inst)
            if g in moved:
                old.setdefault(g, []).append(oid)
        events: dict[tuple[str, int], list[dict]] = {(g, oid): [] for g, ids in old.items() for oid in ids}
        W, H = dsg.config.map.width, dsg.config.map.height
        last_check: dict = {}

        def on_update(frame, rep, seq=seq, W=W, H=H, events=events, rev_inst=rev_inst, inst=inst, dsg=dsg,  # noqa: N803
                      moved=moved, last_check=last_check):
            f1 = resize_frame(seq.frame(0, frame.index), W, H)  # stage-1 frame at the same pose
            f2 = resize_frame(frame, W, H)
            if rep.change is not None:
                for o, c in rep.change.checks.items():
                    ob = dsg.map.objects_by_id.get(o)
                    g0 = owner(dict(ob.source_ids), inst) if ob is not None else None
                    if c.behind is not None and g0 is not None and g0 not in moved and ob.stage_created == 0 \
                            and not c.reason.startswith("associated"):
                        (stable_behind if c.mask_pixels >= 31 else stable_behind_small).append(round(c.behind, 2))
                    if c.vacated is not None and g0 is not None and g0 not in moved and ob.stage_created == 0 \
                            and not c.reason.startswith("associated"):
                        xs = stable_vacated if c.state is not None else stable_vacated_small
                        xs.append((round(c.vacated, 2), seq.name, g0.split("|")[0], o, frame.index, c.mask_pixels))
                    if c.state is not None and str(c.state) == "missing":
                        last_check[o] = (frame.index, c)
                    if a.probe and g0 is not None and g0 not in moved and ob.stage_created == 0 \
                            and not c.reason.startswith("associated") and c.mask_pixels > 0:
                        pr = probe(dsg, o)
                        if pr and "far2" in pr:
                            stable_probe.append((seq.name, g0.split("|")[0], o, frame.index, c.mask_pixels,
                                                 None if c.state is None else str(c.state), pr))
                for o, f in rep.change.occluded.items():
                    ob = dsg.map.objects_by_id.get(o)
                    g0 = owner(dict(ob.source_ids), inst) if ob is not None else None
                    occluded_log.append((seq.name, g0.split("|")[0] if g0 else "?", g0 in moved, o, frame.index,
                                         round(f, 2)))
                for o in rep.removed or []:
                    lam_s = f" lam*={rep.change.optimal[o]:.2f}" if o in rep.change.optimal else ""
                    pr_s = fmt_probe(probe(dsg, o)) if a.probe else ""
                    last_check[o] = (frame.index, f"{rep.change.checks.get(o)}{lam_s}{pr_s}")
            for (g, oid), ev in events.items():
                iid = rev_inst.get(g)
                px_mask = f1.instance == iid
                gt_px = int(px_mask.sum())
                now = Counter(f2.instance[px_mask].tolist()).most_common(1)
                now_s = inst.get(now[0][0], "none").split("|")[0] if now else "-"
                c = rep.change.checks.get(oid) if rep.change is not None else None
                alive = oid in dsg.map.objects_by_id
                e = {"kf": frame.index, "gt_px": gt_px, "now": now_s, "alive": alive,
                     "state": None if c is None or c.state is None else str(c.state),
                     "reason": "not visible to the map" if c is None else c.reason,
                     "score": None if c is None else c.score, "mask": 0 if c is None else c.mask_pixels,
                     "behind": None if c is None else c.behind,
                     "vacated": None if c is None else c.vacated,
                     "lam_star": (rep.change.optimal.get(oid) if rep.change is not None else None),
                     "occluded": (rep.change.occluded.get(oid) if rep.change is not None else None),
                     "retained": (rep.change.retained.get(oid) if rep.change is not None else None),
                     "probe": probe(dsg, oid) if a.probe and c is not None and gt_px > 0 else None}
                if alive or (rep.removed and oid in rep.removed):
                    ev.append(e)

        tracer = ErasureTracer(dsg.config.change.current.occlusion_margin) if a.erasure else None
        dsg.run_stage(seq.frames(1, stride=a.stride), graph=False, on_update=on_update)
        if tracer is not None:
            tracer.close()
            ids_old = {oid for ids in old.values() for oid in ids}
            st0 = {o for o, ob in dsg.map.objects_by_id.items() if ob.stage_created == 0} | {
                r["obj_id"] for r in dsg.map.removed if r.get("stage_created") == 0}
            absent_occ["relocated"] += tracer.occlusion_shares(ids_old)
            absent_occ["stable"] += tracer.occlusion_shares(st0 - ids_old)
        nodes, _, _ = evaluate_graph(dsg.scene_graph(relations=False), dsg.points_by_node(), seq, BenchConfig())
        au = relocation_audit(dsg, seq) or {}
        for k in ("tp", "n_pred", "n_gt", "n_missing", "n_residual"):
            totals[k] += nodes[k]
        for k in ("relocated", "relocated_mapped", "stable_mapped", "relocated_culled", "stable_culled"):
            totals[k] += au.get(k, 0)
        print(f"  nodes: tp {nodes['tp']} pred {nodes['n_pred']} gt {nodes['n_gt']} residual {nodes['n_residual']}"
              f"/{nodes['n_missing']}; audit {({k: v for k, v in au.items() if k != 'stable_culled_ids'})}")
        culled_ids = {r["obj_id"] for r in dsg.map.removed} | {
            o for o, ob in dsg.map.objects_by_id.items() if ob.state == NodeState.MISSING}
        print(f"\n=== {seq.name} ({seq.kind}): {len(moved)} relocated, {len(old)} with an old map instance")
        for (g, oid), ev in events.items():
            culled = oid in culled_ids
            cls = classify(ev, culled)
            classes[cls.split(":")[0]] += 1
            rel = next(r for r in seq.relocations if r["objectId"] == g)
            print(f"  {g} (obj {oid}) -> {rel['toReceptacle'].split('|')[0]}; "
                  f"vis {rel.get('visibility')}: {cls}")
            if not a.quiet:
                for e in ev:
                    if e["gt_px"] == 0 and e["state"] is None and e["reason"] == "not visible to the map":
                        continue
                    lam = "" if e["score"] is None else f" lam={e['score']:.2f}"
                    lam += "" if e["behind"] is None else f" behind={e['behind']:.2f}"
                    lam += "" if e["vacated"] is None else f" vacated={e['vacated']:.2f}"
                    ls = "" if e["lam_star"] is None else f" lam*={e['lam_star']:.2f}"
                    ls += "" if e["occluded"] is None else f" (newly occluded at R*,t* on {e['occluded']:.0%})"
                    ls += "" if e["retained"] is None else f" retained={e['retained']:.2f}"
                    print(f"    kf {e['kf']:3d} gt_px {e['gt_px']:4d} now={e['now']:<14s} mask {e['mask']:4d} "
                          f"{e['state']}{lam}{ls} [{e['reason']}]{fmt_probe(e['probe'])}")
        for r in dsg.map.removed:
            g = owner(r.get("source_ids"), inst)
            if tracer is not None and r.get("stage_created") == 0:
                e = tracer.erased_by(r["obj_id"])
                erasures.append(("relocated" if g in moved else "stable", seq.name, str(g).split("|")[0], r["obj_id"],
                                 r["reason"], e))
                print(f"  ERASURE ({'relocated' if g in moved else 'stable'}) {g} obj {r['obj_id']} ({r['reason']}):"
                      f"{fmt_erasure(e)}")
            if g not in moved:
                stable_culls.append((seq.name, g, r["reason"], r.get("stage_created")))
                kc = last_check.get(r["obj_id"])
                print(f"  STABLE CULL: {g} obj {r['obj_id']} ({r['reason']}, created stage {r.get('stage_created')}) "
                      f"at kf {kc[0] if kc else '?'}: {kc[1] if kc else ''}")
    print("\n=== classes of the relocated objects' old instances")
    for k, v in classes.most_common():
        print(f"  {v:3d}  {k}")
    t = totals
    for name, xs in (("mask >= 31 px", stable_behind), ("mask < 31 px", stable_behind_small)):
        if xs:
            q = np.quantile(xs, [0.5, 0.9, 0.95, 0.99, 1.0])
            print(f"unmatched stable checks, {name}: {len(xs)}, behind fraction quantiles 50/90/95/99/100%: "
                  f"{np.round(q, 2).tolist()}; sorted top: {sorted(xs)[-8:]}")
    for name, xs in (("judged", stable_vacated), ("under the size guard", stable_vacated_small)):
        if xs:
            v = [x[0] for x in xs]
            q = np.quantile(v, [0.5, 0.9, 0.95, 0.99, 1.0])
            print(f"unmatched stable checks ({name}) with own-depth evidence: {len(v)}, vacated fraction quantiles "
                  f"50/90/95/99/100%: {np.round(q, 2).tolist()}; top: {sorted(xs)[-6:]}")
    if stable_probe:
        print("unmatched stable checks, candidate evidences (--probe), sorted by rest_better:")
        for x in sorted(stable_probe, key=lambda x: x[-1]["rest_better"])[:25]:
            print(f"  {x[:6]}{fmt_probe(x[6])}")
        for k in ("present", "rest_better", "rest_better_sm", "sep"):
            v = np.array([x[6][k] for x in stable_probe])
            print(f"  {k}: n {len(v)} quantiles 50/90/99/100 {np.round(np.quantile(v, [0.5, 0.9, 0.99, 1.0]), 2).tolist()}")
    if a.erasure:
        print("\n=== culled stage-1 objects: the fit that took most of their opacity, occlusion where it supervised them")
        for kind in ("stable", "relocated"):
            for x in [x for x in erasures if x[0] == kind]:
                print(f"  {kind:9s} {x[1]} {x[2]} obj {x[3]} ({x[4]}):{fmt_erasure(x[5])}")
                if x[5]:
                    for h in x[5]["history"]:
                        print(f"      {h}")
        for kind, xs in absent_occ.items():
            if xs:
                q = np.quantile(xs, [0.1, 0.5, 0.9, 1.0])
                print(f"  absent supervisions of {kind} stage-1 objects: {len(xs)}, occluded share quantiles "
                      f"10/50/90/100%: {np.round(q, 2).tolist()}; > 0.5 occluded: {int((np.array(xs) > 0.5).sum())}")
    print(f"Eq. 14 skipped, newly occluded at (R*, t*) (sequence, label, relocated, obj, kf, share): {occluded_log}")
    print(f"totals: {dict(t)}; stable culls {len(stable_culls)}")
    p, r = t["tp"] / max(1, t["n_pred"]), t["tp"] / max(1, t["n_gt"])
    print(f"micro P {100 * p:.1f} R {100 * r:.1f} F1 {200 * p * r / max(p + r, 1e-9):.1f} "
          f"MRR {100 * t['n_residual'] / max(1, t['n_missing']):.1f}; stable culled {t['stable_culled']}"
          f"/{t['stable_mapped']}")


if __name__ == "__main__":
    main()
