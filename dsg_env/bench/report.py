"""Tables I and III, breakdowns, ``results.json``, a Markdown report and a figure from task records."""

from __future__ import annotations

import platform
from collections import defaultdict
from pathlib import Path

from dsg_env.bench.runner import NOVISUAL, json_safe
from dsg_env.data.io import write_json_atomic, write_text_atomic
from dsg_env.eval.attribution import FP_CAUSES, LOST_CAUSES, aggregate_attributions
from dsg_env.eval.tables import MRR_NOTE, breakdown_table, summarize, table1, table3

__all__ = ["AUDIT_KEYS", "attribution_table", "audit_table", "build_report", "timing_table", "write_report"]


def _per_scene(records: list[dict]) -> tuple[dict, dict]:
    nodes: dict[str, dict] = defaultdict(dict)
    edges: dict[str, dict] = defaultdict(dict)
    for r in records:
        nodes[r["sequence"]][r["method"]] = r["nodes"]
        edges[r["sequence"]][r["method"]] = r["edges"]
        if "edges_novisual" in r:
            edges[r["sequence"]][NOVISUAL] = r["edges_novisual"]
    return dict(nodes), dict(edges)


def _timing(records: list[dict]) -> dict:
    """Seconds per keyframe per method (mapping + change detection), and per component."""
    acc: dict[str, dict] = {}
    for r in records:
        t = r["timing"]
        a = acc.setdefault(r["method"], {"keyframes": 0, "mapping_s": 0.0, "relations_s": 0.0, "components_s": {}})
        a["keyframes"] += t["keyframes"]
        a["mapping_s"] += t["mapping_s"]
        a["relations_s"] += t["relations_s"]
        for k, v in t["components_s"].items():
            a["components_s"][k] = a["components_s"].get(k, 0.0) + v
    for a in acc.values():
        n = max(1, a["keyframes"])
        a["per_keyframe_s"] = a["mapping_s"] / n
        a["components_per_keyframe_s"] = {k: v / n for k, v in a["components_s"].items()}
    return acc


def timing_table(timing: dict) -> str:
    keys = ["perception", "integrate", "optimize", "change", "change.current_view", "change.optimal_view",
            "change.viewpoint_search", "change.refine", "change.rerender"]
    wd = {k: max(14, len(k.split(".")[-1]) + 2) for k in keys}
    head = "Method".ljust(16) + "s/keyframe".rjust(11) + "".join(k.split(".")[-1].rjust(wd[k]) for k in keys)
    lines = [head, "-" * len(head)]
    for m, a in timing.items():
        c = a["components_per_keyframe_s"]
        lines.append(m.ljust(16) + f"{a['per_keyframe_s']:11.3f}" + "".join(
            (f"{c[k]:{wd[k]}.3f}" if k in c else "-".rjust(wd[k])) for k in keys))
    return "\n".join(lines)


AUDIT_KEYS = ("relocated_mapped", "relocated_culled", "stable_mapped", "stable_culled", "stable_lost")


def audit_table(records: list[dict]) -> str:
    """Change detection traced to ground truth (sums over sequences; see ``runner.relocation_audit``)."""
    acc: dict[str, dict] = {}
    for r in records:
        a = (r.get("changes") or {}).get("audit")
        if a:
            t = acc.setdefault(r["method"], dict.fromkeys(AUDIT_KEYS, 0))
            for k in AUDIT_KEYS:
                t[k] += a[k]
    head = "Method".ljust(16) + "".join(k.rjust(18) for k in AUDIT_KEYS)
    lines = [head, "-" * len(head)]
    for m, t in acc.items():
        lines.append(m.ljust(16) + "".join(str(t[k]).rjust(18) for k in AUDIT_KEYS))
    return "\n".join(lines) if acc else "(no source ids: the audit needs oracle perception)"


def attribution_table(records: list[dict]) -> str:
    """Where each method's F1 goes (sums over sequences; see :mod:`dsg_env.eval.attribution`)."""
    acc: dict[str, list] = {}
    for r in records:
        a = r["nodes"].get("attribution")
        if a:
            acc.setdefault(r["method"], []).append(a)
    if not acc:
        return "(no attribution in these records)"
    lost_w = max(len(k) for k in LOST_CAUSES) + 2
    fp_w = max(len(k) for k in FP_CAUSES) + 2
    head = ("Method".ljust(16) + "TP".rjust(5) + "".join(k.rjust(lost_w) for k in LOST_CAUSES) + " |"
            + "".join(k.rjust(fp_w) for k in FP_CAUSES))
    lines = ["lost true positives (final GT objects not verified) | false positives (predictions verifying nothing)",
             head, "-" * len(head)]
    tp = {}
    for r in records:
        tp[r["method"]] = tp.get(r["method"], 0) + int(r["nodes"]["tp"])
    for m, items in acc.items():
        t = aggregate_attributions(items)
        lines.append(m.ljust(16) + str(tp.get(m, 0)).rjust(5) + "".join(str(t["lost"][k]).rjust(lost_w)
                                                                     for k in LOST_CAUSES)
                     + " |" + "".join(str(t["fp"][k]).rjust(fp_w) for k in FP_CAUSES))
    return "\n".join(lines)


def build_report(result: dict) -> dict:
    """Pool the records of :func:`dsg_env.bench.runner.run_benchmark` into tables and summaries."""
    recs = result["records"]
    nodes, edges = _per_scene(recs)
    kind_of = {r["sequence"]: r["kind"] for r in recs}
    t1 = summarize(nodes, "nodes")
    t3 = summarize(edges, "edges")
    by_kind_n = summarize(nodes, "nodes", group=kind_of.get)
    by_kind_e = summarize(edges, "edges", group=kind_of.get)
    timing = _timing(recs)
    text = "\n\n".join([
        table1(t1), table3(t3),
        breakdown_table(by_kind_n, "nodes", key_header="Room kind", caption="Node metrics per room kind. " + MRR_NOTE),
        breakdown_table(nodes, "nodes", key_header="Sequence", caption="Node metrics per sequence. " + MRR_NOTE),
        breakdown_table(by_kind_e, "edges", key_header="Room kind", caption="Edge metrics per room kind"),
        "Time per keyframe (mapping + change detection; seconds)\n" + timing_table(timing),
        "Change detection traced to ground truth (objects, summed over sequences)\n" + audit_table(recs),
        "Where the node F1 goes (objects, summed over sequences)\n" + attribution_table(recs),
    ])
    md = "\n\n".join([
        "# Dyn-THOR benchmark", _md_header(result),
        table1(t1, fmt="markdown"), table3(t3, fmt="markdown"),
        breakdown_table(by_kind_n, "nodes", key_header="Room kind", fmt="markdown"),
        breakdown_table(nodes, "nodes", key_header="Sequence", fmt="markdown"),
        breakdown_table(by_kind_e, "edges", key_header="Room kind", fmt="markdown"),
        "## Time per keyframe (s)\n\n```\n" + timing_table(timing) + "\n```",
        "## Change detection traced to ground truth\n\n```\n" + audit_table(recs) + "\n```",
        "## Where the node F1 goes\n\n```\n" + attribution_table(recs) + "\n```",
        "![node metrics](node_metrics.png)",
    ])
    return {"table1": t1, "table3": t3, "nodes_per_sequence": nodes, "edges_per_sequence": edges,
            "nodes_per_kind": by_kind_n, "edges_per_kind": by_kind_e, "timing": timing, "text": text,
            "markdown": md}


def _md_header(result: dict) -> str:
    c = result["config"]
    backends = sorted({(r["run_info"]["rasterizer_backend"] or "?", r["run_info"]["perception"],
                        r["run_info"]["reasoner"], str(r["run_info"]["describer"])) for r in result["records"]})
    return (f"- dataset: `{result['dataset']['root']}`\n- methods: {', '.join(c['methods'])}\n"
            f"- perception: {c['perception']}; resolution {c['width']}x{c['height']}; stride {c['stride']}\n"
            f"- backends (rasterizer, perception, reasoner, describer): {backends}\n"
            f"- wall time of this run: {result['wall_s']:.1f} s on {result.get('workers', '?')} worker(s)"
            f"{_load_text(result.get('load_average'))}; package {result['package_version']}; "
            f"python {platform.python_version()}")


def _load_text(load: dict | None) -> str:
    return f", load average {load['start']:.1f} / max {load['max']:.1f}" if load else ""


def write_report(result: dict, out: str | Path) -> dict:
    """Write ``results.json`` (config, backends, records, tables), ``report.md`` and ``node_metrics.png``."""
    out = Path(out)
    rep = build_report(result)
    slim = [{k: v for k, v in r.items() if not k.startswith("graph")} for r in result["records"]]
    write_json_atomic(out / "results.json", json_safe({
        "config": result["config"], "dataset": result["dataset"], "package_version": result["package_version"],
        "wall_s": result["wall_s"], "table1": rep["table1"], "table3": rep["table3"],
        "nodes_per_kind": rep["nodes_per_kind"], "edges_per_kind": rep["edges_per_kind"], "timing": rep["timing"],
        "records": slim}))
    write_text_atomic(out / "report.md", rep["markdown"] + "\n")
    write_text_atomic(out / "tables.txt", rep["text"] + "\n")
    from dsg_env.eval.tables import NODE_METHOD_NAMES, TABLE1_ORDER
    from dsg_env.viz.common import save_figure
    from dsg_env.viz.plots import node_metrics_figure

    t1 = rep["table1"]
    order = [m for m in TABLE1_ORDER if m in t1] + [m for m in t1 if m not in TABLE1_ORDER]
    fig = node_metrics_figure({NODE_METHOD_NAMES.get(m, m): t1[m] for m in order},
                              title="Dyn-THOR node metrics (MRR: lower is better)")
    save_figure(fig, out / "node_metrics.png", close=True)
    return rep
