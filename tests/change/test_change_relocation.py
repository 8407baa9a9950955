"""A relocated object on the built-in simulator: Missing at its old place, Appeared at its new one."""

import numpy as np
import pytest

from dsg_env.mapping import MapConfig
from dsg_env.pipeline import DSGConfig

from .conftest import run_stages


def _kettles(d):
    g = d.scene_graph(relations=False)
    return [n for n in g.nodes() if n.label == "Kettle"]


def _near(node, pos, tol=0.25):
    return np.linalg.norm(node.box.center[:2] - np.asarray(pos)[:2]) < tol


def test_relocated_kettle_is_removed_and_reappears(kettle_relocation):
    k = kettle_relocation
    d, reps = run_stages(DSGConfig(method="dsg", map=MapConfig(width=160, height=120)), k["stage1"], k["stage2"])
    kettles = _kettles(d)
    assert len(kettles) == 1 and kettles[0].state == "appeared" and _near(kettles[0], k["new"].position)
    gone = [r for r in d.map.removed if r["label"] == "Kettle"]
    assert len(gone) == 1 and gone[0]["reason"].startswith("missing") and gone[0]["stage"] == 1
    old_center = (np.array(gone[0]["box"]["min"]) + gone[0]["box"]["max"]) / 2
    assert np.linalg.norm(old_center[:2] - k["old"].position[:2]) < 0.25
    # no unchanged object was lost: anything else culled was a duplicate fragment of an object whose other
    # stage-1 instance (same ground-truth source) is still in the map
    for r in d.map.removed:
        if r["label"] == "Kettle":
            continue
        src = max(r["source_ids"].items(), key=lambda kv: kv[1])[0]
        assert any(o.stage_created == 0 and o.source_ids and o.source_ids.most_common(1)[0][0] == src
                   for o in d.map.objects_by_id.values()), r
    # the decision came from a change check of a keyframe that looks at the old place
    decided = [r for r in reps if r.change and r.change.missing]
    assert decided and decided[0].keyframe < 9
    if decided[0].change.optimal:  # the optimal view's three steps are timed
        assert {"viewpoint_search", "refine", "rerender"} <= set(decided[0].change.seconds)


@pytest.mark.slow  # ~28 s; the default suite keeps the MRR comparison below, which runs the same ablation
def test_noremove_ablation_keeps_the_old_instance_flagged_missing(kettle_relocation):
    k = kettle_relocation
    d, _ = run_stages(DSGConfig(method="dsg-noremove", map=MapConfig(width=160, height=120)),
                      k["stage1"], k["stage2"])
    states = sorted((n.state, _near(n, k["old"].position), _near(n, k["new"].position)) for n in _kettles(d))
    assert states == [("appeared", False, True), ("missing", True, False)]
    assert d.map.removed == []


@pytest.mark.slow
def test_conceptgraphs_keeps_a_stale_duplicate(kettle_relocation):
    k = kettle_relocation
    d, reps = run_stages(DSGConfig(method="conceptgraphs", map=MapConfig(width=160, height=120)),
                         k["stage1"], k["stage2"])
    kettles = _kettles(d)
    assert len(kettles) == 2 and all(r.change is None for r in reps)
    assert any(_near(n, k["old"].position) and n.state == "stable" for n in kettles)


def _kettle_mrr(d, k) -> float:
    """MRR of the run's final graph on the kettle alone, with the runner's rule for flagged objects."""
    from dsg_env.eval.config import EvalConfig
    from dsg_env.eval.nodes import GTObject, evaluate_nodes, exact_label_similarity, pred_objects_from_graph
    from dsg_env.pipeline import METHODS

    g = d.scene_graph(relations=False)
    keep_flagged = not METHODS[d.config.method].remove  # the ablation keeps what it flagged (paper, Table I)
    preds = [p for p in pred_objects_from_graph(g, d.points_by_node(), include_missing=keep_flagged)
             if p.label == "Kettle"]
    gts = [GTObject("kettle", "Kettle", k["new"].aabb), GTObject("kettle#old", "Kettle", k["old"].aabb, "missing")]
    return evaluate_nodes(preds, gts, EvalConfig(), label_sim=exact_label_similarity).mrr


def test_noremove_ablation_has_a_higher_mrr_than_dual_view(kettle_relocation):
    # the paper's ablation: without removal the flagged old instance stays in the map and in its evaluation
    k = kettle_relocation
    runs = {m: run_stages(DSGConfig(method=m, map=MapConfig(width=160, height=120)), k["stage1"], k["stage2"])[0]
            for m in ("dsg", "dsg-noremove")}
    mrr = {m: _kettle_mrr(d, k) for m, d in runs.items()}
    assert mrr["dsg-noremove"] == 1.0 and mrr["dsg"] == 0.0, mrr
