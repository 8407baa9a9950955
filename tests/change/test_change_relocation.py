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
