"""Counts over a generated Dyn-THOR dataset (``dsg data stats``) and their text table."""

from __future__ import annotations

import os
from pathlib import Path

from dsg_env.data.dynthor.check import check_sequence
from dsg_env.data.dynthor.read import DynThorDataset
from dsg_env.graph.state import NodeState

__all__ = ["dataset_stats", "format_stats"]


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def dataset_stats(root: str | os.PathLike, verify: bool = False) -> dict:
    """Counts over a generated dataset (sequences, keyframes, objects, relocations, relations, sizes).

    Unfinished and damaged sequences (a file missing or of another size than ``done.json`` records;
    with ``verify`` also another SHA-256) are counted and named, not read.
    """
    ds = DynThorDataset(root, allow_incomplete=True)
    problems = dict(ds.problems)
    if verify:
        for n in ds.names:
            state, detail = check_sequence(ds.root / n, verify=True)
            if state != "complete":
                problems[n] = (state, detail)
        ds.names = [n for n in ds.names if n not in problems]
    rows = []
    for seq in ds:
        objs1, objs2 = seq.objects(0), seq.objects(-1)
        rel_counts: dict[str, int] = {}
        for s in seq.stages:
            for _, p, _ in seq.relations(s):
                rel_counts[p] = rel_counts.get(p, 0) + 1
        relv = [r["visibility"] for r in seq.relocations]
        rows.append({
            "name": seq.name, "kind": seq.kind, "keyframes": seq.num_keyframes(0) * len(seq.stages),
            "objects": len(objs1), "observed": sum(o.n_views > 0 for o in objs1),
            "stable": sum(o.state == NodeState.STABLE for o in objs2),
            "appeared": sum(o.state == NodeState.APPEARED for o in objs2),
            "missing": sum(o.state == NodeState.MISSING for o in objs2), "relations": rel_counts,
            "min_reloc_views": min((min(v.values()) for v in relv), default=0),
            "bytes": _du(seq.root),
        })
    kinds: dict[str, int] = {}
    preds: dict[str, int] = {}
    for r in rows:
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
        for p, c in r["relations"].items():
            preds[p] = preds.get(p, 0) + c
    damaged = {n: d for n, (state, d) in problems.items() if state == "damaged"}
    return {"root": str(ds.root), "sequences": len(rows),
            "incomplete": len(ds.manifest["sequences"]) - len(rows) - len(damaged), "damaged": damaged,
            "kinds": kinds, "keyframes": sum(r["keyframes"] for r in rows),
            "objects": sum(r["objects"] for r in rows), "observed": sum(r["observed"] for r in rows),
            "relocated": sum(r["appeared"] for r in rows), "missing": sum(r["missing"] for r in rows),
            "relations": dict(sorted(preds.items())), "bytes": _du(ds.root), "per_sequence": rows,
            "config": ds.manifest.get("config", {}), "package_version": ds.manifest.get("package_version")}


def format_stats(st: dict) -> str:
    cfg = st.get("config", {})
    lines = [f"Dyn-THOR dataset {st['root']} (dsg-env {st.get('package_version')}, preset {cfg.get('preset')}, "
             f"{cfg.get('width')}x{cfg.get('height')}, realistic={cfg.get('realistic')})",
             f"sequences: {st['sequences']} complete, {st['incomplete']} incomplete, "
             f"{len(st.get('damaged', {}))} damaged; kinds: "
             + ", ".join(f"{k} {v}" for k, v in sorted(st["kinds"].items())),
             *(f"damaged: {n}: {d} (regenerate with `dsg data dynthor` on the same --out)"
               for n, d in st.get("damaged", {}).items()),
             f"keyframes: {st['keyframes']} (both stages)",
             f"objects: {st['objects']} ({st['observed']} seen in stage 1, "
             f"{100.0 * st['observed'] / max(1, st['objects']):.1f}%); relocated: {st['relocated']} "
             f"(missing twins {st['missing']})",
             "relations (both stages): " + ", ".join(f"{p} {c}" for p, c in st["relations"].items()),
             f"size on disk: {st['bytes'] / 1e6:.1f} MB",
             "",
             f"{'sequence':<24} {'kind':<12} {'kf':>4} {'obj':>4} {'seen':>4} {'reloc':>5} {'minv':>4} "
             f"{'rels':>5} {'MB':>7}"]
    for r in st["per_sequence"]:
        lines.append(f"{r['name']:<24} {r['kind']:<12} {r['keyframes']:>4} {r['objects']:>4} {r['observed']:>4} "
                     f"{r['appeared']:>5} {r['min_reloc_views']:>4} {sum(r['relations'].values()):>5} "
                     f"{r['bytes'] / 1e6:>7.2f}")
    return "\n".join(lines)
