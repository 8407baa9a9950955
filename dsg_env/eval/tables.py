"""The paper's Table I (node metrics) and Table III (edge metrics) as plain text and Markdown.

Inputs are metric dicts as :func:`dsg_env.eval.nodes.aggregate_nodes` and
:func:`dsg_env.eval.edges.aggregate_edges` return them (node rates are fractions, printed here in
percent with one decimal; edge counts are per-scene means, printed with one decimal), keyed by
method. Rows follow the paper's order -- the baselines, a rule, then the DSG variants -- and
methods the paper does not list come last. Markdown marks the best value of each column in bold
(highest for the up-arrow columns, lowest for MRR), as the paper does.

Pooling: :func:`summarize` turns ``{scene: {method: per-scene metrics}}`` into
``{method: pooled}`` (or ``{group: {method: pooled}}`` for per-room-kind breakdowns). Node metrics
are pooled ``macro`` by default (mean of per-scene values; the paper's Table I is consistent with
this, its F1 sits below the harmonic mean of its P and R on every row), ``micro`` on request; edge
counts always as per-scene means (Table III) with rate = total CM / total Evaluable.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

from dsg_env.eval.edges import aggregate_edges
from dsg_env.eval.nodes import aggregate_nodes

__all__ = [
    "EDGE_METHOD_NAMES",
    "NODE_METHOD_NAMES",
    "TABLE1_ORDER",
    "TABLE3_ORDER",
    "breakdown_table",
    "format_table",
    "summarize",
    "table1",
    "table3",
]

#: Paper row names of Table I, keyed by the runner's method names.
NODE_METHOD_NAMES: dict[str, str] = {
    "conceptgraphs": "ConceptGraphs",
    "dynamicgsg": "DynamicGSG",
    "dsg-noremove": "Ours w/o Remove Object",
    "dsg-single": "Ours w/ Single-view Remove",
    "dsg": "Ours w/ Dual-view Remove (Full)",
    "oracle-map": "Ceiling: oracle map (upper bound)",
}
#: Paper row names of Table III.
EDGE_METHOD_NAMES: dict[str, str] = {
    "conceptgraphs": "ConceptGraphs",
    "dynamicgsg": "DynamicGSG",
    "dsg-novisual": "Ours w/o Visual Context",
    "dsg": "Ours w/ Visual Context (Full)",
    "oracle-map": "Ceiling: oracle map (upper bound)",
}
TABLE1_ORDER: tuple[str, ...] = tuple(NODE_METHOD_NAMES)
TABLE3_ORDER: tuple[str, ...] = tuple(EDGE_METHOD_NAMES)
BASELINES: frozenset[str] = frozenset({"conceptgraphs", "dynamicgsg"})
#: Rows that bound what any method can score (printed below a rule, never bold): not the paper's rows.
CEILINGS: frozenset[str] = frozenset({"oracle-map"})

# (key in the metric dict, header, higher is better, scale)
_NODE_COLS = (("precision", "P", True, 100.0), ("recall", "R", True, 100.0), ("f1", "F1", True, 100.0),
              ("mrr", "MRR", False, 100.0))
_EDGE_COLS = (("pe", "PE", True, 1.0), ("evaluable", "Eval.", True, 1.0), ("coarse", "CM", True, 1.0),
              ("fine", "FM", True, 1.0))
_NODE_COUNT_COLS = (("tp", "TP", None, None), ("n_pred", "#Pred", None, None), ("n_gt", "#GT", None, None),
                    ("n_missing", "#Miss", None, None), ("n_residual", "#Resid", None, None))
_EDGE_RATE_COLS = (("coarse_rate", "CM/Eval", True, 100.0),)
_FORMATS = ("text", "markdown")


def _fmt_value(v, scale) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if scale is None:
        return str(int(v))
    return f"{float(v) * scale:.1f}"


def format_table(
    header: Sequence[str],
    rows: Sequence[Sequence[str] | None],
    fmt: str = "text",
    caption: str | None = None,
    bold: Sequence[Sequence[bool]] | None = None,
    left: int = 1,
) -> str:
    """Lay out a table; a ``None`` row is a group rule (``\\midrule`` in the paper).

    Args:
        header: column titles.
        rows: cells as strings, or None for a rule between groups (omitted in Markdown).
        fmt: ``"text"`` (booktabs-like rules of dashes) or ``"markdown"`` (GitHub pipe table).
        caption: a line above the table.
        bold: per non-None row, which cells to bold (Markdown only).
        left: how many leading (label) columns are left-aligned; the rest are right-aligned.

    Returns:
        the table, newline-terminated.
    """
    if fmt not in _FORMATS:
        raise ValueError(f"table format must be one of {_FORMATS}, got {fmt!r}")
    body = [list(r) if r is not None else None for r in rows]
    for r in body:
        if r is not None and len(r) != len(header):
            raise ValueError(f"row {r} has {len(r)} cells, header has {len(header)}")
    lines: list[str] = []
    if fmt == "markdown":
        it = iter(bold or [])
        if caption:
            lines += [f"**{caption}**", ""]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "|".join([":---"] * left + ["---:"] * (len(header) - left)) + "|")
        for r in body:
            if r is None:
                continue
            b = next(it, None) or [False] * len(r)
            cells = [f"**{c}**" if f and c != "-" else c for c, f in zip(r, b)]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"
    widths = [len(h) for h in header]
    for r in body:
        if r is not None:
            widths = [max(w, len(c)) for w, c in zip(widths, r)]

    def line(cells):
        return "  ".join(c.ljust(w) if i < left else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    rule = "-" * (sum(widths) + 2 * (len(widths) - 1))
    if caption:
        lines.append(caption)
    lines += ["=" * len(rule), line(header), rule]
    for r in body:
        lines.append(rule if r is None else line(r))
    lines.append("=" * len(rule))
    return "\n".join(lines) + "\n"


def _ordered(methods: Sequence[str], order: Sequence[str]) -> list[str]:
    known = [m for m in order if m in methods]
    return known + [m for m in methods if m not in order]


def _method_table(results: Mapping[str, Mapping], cols, names: Mapping[str, str], order: Sequence[str],
                  fmt: str, caption: str | None, first_header: str = "Method") -> str:
    for m, d in results.items():
        lack = [k for k, *_ in cols if k not in d]
        if lack:
            raise ValueError(f"metrics of method {m!r} lack {lack}")
    methods = _ordered(list(results), order)
    arrows = {True: "↑", False: "↓", None: ""}
    header = [first_header] + [f"{h}{arrows[up]}" for _, h, up, _ in cols]
    cells = {m: [_fmt_value(results[m][k], s) for k, _, _, s in cols] for m in methods}
    best = {}  # best printed value per column (ties at print precision are all bold, as in the paper)
    for c, (_, _, up, _) in enumerate(cols):
        vals = [float(cells[m][c]) for m in methods if cells[m][c] != "-" and m not in CEILINGS]
        if up is not None and vals:
            best[c] = max(vals) if up else min(vals)
    rows: list = []
    bold = []
    prev_baseline = None
    methods = [m for m in methods if m not in CEILINGS] + [m for m in methods if m in CEILINGS]
    for m in methods:
        is_base = m in BASELINES
        if (prev_baseline is True and not is_base) or (m in CEILINGS and prev_baseline is not None
                                                       and rows and rows[-1] is not None):
            rows.append(None)
        prev_baseline = is_base
        rows.append([names.get(m, m)] + cells[m])
        bold.append([False] + [m not in CEILINGS and c in best and v != "-" and float(v) == best[c]
                               for c, v in enumerate(cells[m])])
    return format_table(header, rows, fmt=fmt, caption=caption, bold=bold)


#: The footnote of every table that prints MRR.
MRR_NOTE = ("MRR: Missing Residual Rate, the share of moved objects still mapped at their old place "
            "(lower is better).")


def table1(
    results: Mapping[str, Mapping],
    fmt: str = "text",
    names: Mapping[str, str] | None = None,
    order: Sequence[str] = TABLE1_ORDER,
    dataset: str | None = "Dyn-THOR",
) -> str:
    """Table I: Method, P, R, F1, MRR (percent, one decimal).

    Args:
        results: ``{method: {"precision", "recall", "f1", "mrr", ...}}`` with fractions in [0, 1].
        fmt: ``"text"`` or ``"markdown"``.
        names: row names per method; the paper's names (:data:`NODE_METHOD_NAMES`) by default.
        order: row order; unlisted methods come last.
        dataset: named in the caption; None drops the caption.
    """
    caption = None if dataset is None else (
        f"TABLE I: Node-level evaluation on the {dataset} dataset. P: Precision, R: Recall, F1: F1 Score, "
        + MRR_NOTE)
    return _method_table(results, _NODE_COLS, {**NODE_METHOD_NAMES, **(names or {})}, order, fmt, caption)


def table3(
    results: Mapping[str, Mapping],
    fmt: str = "text",
    names: Mapping[str, str] | None = None,
    order: Sequence[str] = TABLE3_ORDER,
    dataset: str | None = "Dyn-THOR",
) -> str:
    """Table III: Method, PE, Eval., CM, FM (per-scene means, one decimal).

    Args:
        results: ``{method: {"pe", "evaluable", "coarse", "fine", ...}}``.
        fmt: ``"text"`` or ``"markdown"``.
        names: row names per method; the paper's names (:data:`EDGE_METHOD_NAMES`) by default.
        order: row order; unlisted methods come last.
        dataset: named in the caption; None drops the caption.
    """
    caption = None if dataset is None else (
        f"TABLE III: Edge-level evaluation on the {dataset} dataset. PE: Predicted Edges, Eval.: Evaluable "
        "Edges, CM: Coarse Matches, FM: Fine Matches.")
    return _method_table(results, _EDGE_COLS, {**EDGE_METHOD_NAMES, **(names or {})}, order, fmt, caption)


def breakdown_table(
    results: Mapping[str, Mapping[str, Mapping]],
    kind: str = "nodes",
    key_header: str = "Sequence",
    fmt: str = "text",
    names: Mapping[str, str] | None = None,
    counts: bool = True,
    caption: str | None = None,
) -> str:
    """Per-sequence or per-room-kind table: one block of method rows per key.

    Args:
        results: ``{key: {method: metrics}}`` (key = sequence name or room kind), metrics as for
            :func:`table1` (``kind="nodes"``) or :func:`table3` (``kind="edges"``).
        kind: ``"nodes"`` or ``"edges"``.
        key_header: title of the first column.
        fmt: ``"text"`` or ``"markdown"``.
        names: row names per method (paper names by default).
        counts: add the count columns (TP, #Pred, #GT, #Miss, #Resid) for nodes, CM/Eval for edges.
        caption: a line above the table.
    """
    if kind not in ("nodes", "edges"):
        raise ValueError(f"kind must be 'nodes' or 'edges', got {kind!r}")
    if kind == "nodes":
        cols = _NODE_COLS + (_NODE_COUNT_COLS if counts else ())
        nm, order = {**NODE_METHOD_NAMES, **(names or {})}, TABLE1_ORDER
    else:
        cols = _EDGE_COLS + (_EDGE_RATE_COLS if counts else ())
        nm, order = {**EDGE_METHOD_NAMES, **(names or {})}, TABLE3_ORDER
    header = [key_header, "Method"] + [h for _, h, _, _ in cols]
    rows: list = []
    for i, (key, per_method) in enumerate(results.items()):
        if i:
            rows.append(None)
        for m in _ordered(list(per_method), order):
            d = per_method[m]
            lack = [k for k, *_ in cols if k not in d]
            if lack:
                raise ValueError(f"metrics of {key!r} / {m!r} lack {lack}")
            rows.append([str(key), nm.get(m, m)] + [_fmt_value(d[k], s) for k, _, _, s in cols])
    return format_table(header, rows, fmt=fmt, caption=caption, left=2)


def summarize(
    per_scene: Mapping[str, Mapping[str, object]],
    kind: str = "nodes",
    mode: str = "macro",
    group: Callable[[str], str] | None = None,
) -> dict:
    """Pool per-scene metrics per method (and optionally per group of scenes).

    Args:
        per_scene: ``{scene: {method: NodeMetrics | EdgeMetrics | their dicts}}``.
        kind: ``"nodes"`` (:func:`aggregate_nodes`) or ``"edges"`` (:func:`aggregate_edges`).
        mode: node pooling, ``"macro"`` (default) or ``"micro"``; ignored for edges.
        group: ``scene -> group name`` (e.g. the room kind); None pools all scenes.

    Returns:
        ``{method: pooled}``, or ``{group: {method: pooled}}`` with ``group`` (groups in first-seen order).
    """
    if kind not in ("nodes", "edges"):
        raise ValueError(f"kind must be 'nodes' or 'edges', got {kind!r}")

    def pool(items):
        return aggregate_nodes(items, mode=mode) if kind == "nodes" else aggregate_edges(items)

    buckets: dict[str, dict[str, list]] = {}
    for scene, per_method in per_scene.items():
        g = group(scene) if group else ""
        for m, v in per_method.items():
            buckets.setdefault(g, {}).setdefault(m, []).append(v)
    out = {g: {m: pool(v) for m, v in per_m.items()} for g, per_m in buckets.items()}
    if group is None:
        return out.get("", {})
    return out
