"""Table I / Table III formatting snapshots (the paper's own numbers reproduce its layout) and pooling."""

from __future__ import annotations

import pytest

from dsg_env.eval.edges import EdgeMetrics
from dsg_env.eval.nodes import NodeMetrics
from dsg_env.eval.tables import breakdown_table, format_table, summarize, table1, table3

# The paper's Table I and Table III, as metric dicts (fractions for node rates, per-scene means for edges).
PAPER_T1 = {
    "dsg": dict(precision=0.510, recall=0.339, f1=0.403, mrr=0.021),
    "conceptgraphs": dict(precision=0.333, recall=0.260, f1=0.283, mrr=0.149),
    "dsg-single": dict(precision=0.528, recall=0.337, f1=0.407, mrr=0.026),
    "dynamicgsg": dict(precision=0.448, recall=0.295, f1=0.352, mrr=0.030),
    "dsg-noremove": dict(precision=0.495, recall=0.347, f1=0.404, mrr=0.093),
}
PAPER_T3 = {
    "conceptgraphs": dict(pe=3.1, evaluable=2.5, coarse=0.2, fine=0.1),
    "dynamicgsg": dict(pe=5.2, evaluable=3.6, coarse=0.8, fine=0.0),
    "dsg-novisual": dict(pe=13.6, evaluable=4.2, coarse=1.4, fine=0.8),
    "dsg": dict(pe=15.5, evaluable=4.2, coarse=1.8, fine=0.8),
}

TABLE1_TEXT = """\
=======================================================
Method                             P↑    R↑   F1↑  MRR↓
-------------------------------------------------------
ConceptGraphs                    33.3  26.0  28.3  14.9
DynamicGSG                       44.8  29.5  35.2   3.0
-------------------------------------------------------
Ours w/o Remove Object           49.5  34.7  40.4   9.3
Ours w/ Single-view Remove       52.8  33.7  40.7   2.6
Ours w/ Dual-view Remove (Full)  51.0  33.9  40.3   2.1
=======================================================
"""

# Bold exactly where the paper bolds: best R (w/o Remove), best P and F1 (single-view), best MRR (full).
TABLE1_MD = """\
| Method | P↑ | R↑ | F1↑ | MRR↓ |
|:---|---:|---:|---:|---:|
| ConceptGraphs | 33.3 | 26.0 | 28.3 | 14.9 |
| DynamicGSG | 44.8 | 29.5 | 35.2 | 3.0 |
| Ours w/o Remove Object | 49.5 | **34.7** | 40.4 | 9.3 |
| Ours w/ Single-view Remove | **52.8** | 33.7 | **40.7** | 2.6 |
| Ours w/ Dual-view Remove (Full) | 51.0 | 33.9 | 40.3 | **2.1** |
"""

TABLE3_TEXT = """\
TABLE III: Edge-level evaluation on the Dyn-THOR dataset. PE: Predicted Edges, Eval.: Evaluable Edges, \
CM: Coarse Matches, FM: Fine Matches.
=====================================================
Method                          PE↑  Eval.↑  CM↑  FM↑
-----------------------------------------------------
ConceptGraphs                   3.1     2.5  0.2  0.1
DynamicGSG                      5.2     3.6  0.8  0.0
-----------------------------------------------------
Ours w/o Visual Context        13.6     4.2  1.4  0.8
Ours w/ Visual Context (Full)  15.5     4.2  1.8  0.8
=====================================================
"""

TABLE3_MD = """\
| Method | PE↑ | Eval.↑ | CM↑ | FM↑ |
|:---|---:|---:|---:|---:|
| ConceptGraphs | 3.1 | 2.5 | 0.2 | 0.1 |
| DynamicGSG | 5.2 | 3.6 | 0.8 | 0.0 |
| Ours w/o Visual Context | 13.6 | **4.2** | 1.4 | **0.8** |
| Ours w/ Visual Context (Full) | **15.5** | **4.2** | **1.8** | **0.8** |
"""


def test_table1_snapshot():
    assert table1(PAPER_T1, dataset=None) == TABLE1_TEXT
    assert table1(PAPER_T1, fmt="markdown", dataset=None) == TABLE1_MD
    assert table1(PAPER_T1).startswith("TABLE I: Node-level evaluation on the Dyn-THOR dataset.")


def test_table3_snapshot():
    assert table3(PAPER_T3) == TABLE3_TEXT
    assert table3(PAPER_T3, fmt="markdown", dataset=None) == TABLE3_MD


def test_unknown_methods_go_last_with_given_names_and_nan_prints_dash():
    res = {"mine": dict(precision=0.5, recall=0.5, f1=0.5, mrr=float("nan")), **PAPER_T1}
    t = table1(res, dataset=None, names={"mine": "My method"})
    last = t.strip().splitlines()[-2]
    assert last.split() == ["My", "method", "50.0", "50.0", "50.0", "-"]
    with pytest.raises(ValueError, match="lack"):
        table1({"dsg": {"precision": 1.0}})
    with pytest.raises(ValueError, match="format"):
        table1(PAPER_T1, fmt="latex")


PER_SCENE = {
    "kitchen_0": {"dsg": NodeMetrics(3, 4, 5, 2, 0), "conceptgraphs": NodeMetrics(2, 6, 5, 2, 2)},
    "bedroom_0": {"dsg": NodeMetrics(4, 4, 5, 1, 0), "conceptgraphs": NodeMetrics(2, 5, 5, 1, 1)},
    "kitchen_1": {"dsg": NodeMetrics(5, 5, 5, 0, 0), "conceptgraphs": NodeMetrics(4, 5, 5, 0, 0)},
}

BREAKDOWN_TEXT = """\
=================================================================================================
Room     Method                               P     R    F1    MRR  TP  #Pred  #GT  #Miss  #Resid
-------------------------------------------------------------------------------------------------
kitchen  ConceptGraphs                     56.7  60.0  58.2  100.0   6     11   10      2       2
kitchen  Ours w/ Dual-view Remove (Full)   87.5  80.0  83.3    0.0   8      9   10      2       0
-------------------------------------------------------------------------------------------------
bedroom  ConceptGraphs                     40.0  40.0  40.0  100.0   2      5    5      1       1
bedroom  Ours w/ Dual-view Remove (Full)  100.0  80.0  88.9    0.0   4      4    5      1       0
=================================================================================================
"""


def test_summarize_by_room_kind_and_breakdown_snapshot():
    g = summarize(PER_SCENE, group=lambda s: s.split("_")[0])
    assert list(g) == ["kitchen", "bedroom"]
    k = g["kitchen"]["dsg"]
    assert k["precision"] == pytest.approx((3 / 4 + 1) / 2) and k["mrr"] == 0.0 and k["n_scenes"] == 2
    assert g["kitchen"]["conceptgraphs"]["mrr"] == 1.0  # kitchen_1 has no missing object: skipped
    assert breakdown_table(g, key_header="Room") == BREAKDOWN_TEXT
    md = breakdown_table({s: {m: v.to_dict() for m, v in d.items()} for s, d in PER_SCENE.items()}, fmt="markdown")
    lines = md.splitlines()
    assert lines[1] == "|:---|:---|" + "---:|" * 9
    assert lines[-1] == "| kitchen_1 | Ours w/ Dual-view Remove (Full) | 100.0 | 100.0 | 100.0 | - | 5 | 5 | 5 | 0 | 0 |"
    micro = summarize(PER_SCENE, mode="micro")
    assert micro["dsg"]["precision"] == pytest.approx(12 / 13)


def test_summarize_edges_and_breakdown():
    per = {"s0": {"dsg": EdgeMetrics(16, 5, 2, 1)}, "s1": {"dsg": EdgeMetrics(15, 3, 2, 0)}}
    s = summarize(per, kind="edges")
    assert s["dsg"]["pe"] == 15.5 and s["dsg"]["evaluable"] == 4.0 and s["dsg"]["coarse_rate"] == 0.5
    t = breakdown_table({"all": s}, kind="edges")
    assert t.splitlines()[3].split() == ["all", "Ours", "w/", "Visual", "Context", "(Full)", "15.5", "4.0", "2.0",
                                         "0.5", "50.0"]


def test_format_table_checks_rows():
    with pytest.raises(ValueError, match="cells"):
        format_table(["a", "b"], [["1"]])


def test_mrr_explained_wherever_printed():
    """Every printed MRR says what it is and that lower is better (Table I, the breakdowns, the agents table)."""
    from agents.evaluate import format_table as agents_table
    from dsg_env.eval.tables import MRR_NOTE

    assert "Missing Residual Rate" in MRR_NOTE and "lower is better" in MRR_NOTE
    assert table1(PAPER_T1).splitlines()[0].endswith(MRR_NOTE)
    m = dict(success=1.0, spl=0.5, length=10.0, node_f1=0.5, node_precision=0.5, node_recall=0.5, mrr=0.0,
             seconds=1.0)
    assert agents_table({"task": "t", "agent": "planner", "episodes": 1, "summary": {"oracle": m}}).endswith(MRR_NOTE)
