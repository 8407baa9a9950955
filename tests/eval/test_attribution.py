"""Loss attribution of node F1 (eval.attribution) on constructed scenes: one cause per lost object or FP."""

from __future__ import annotations

import numpy as np

from dsg_env.eval.attribution import aggregate_attributions, attribute_nodes
from dsg_env.eval.config import EvalConfig
from dsg_env.eval.nodes import GTObject, PredObject, evaluate_nodes, exact_label_similarity
from dsg_env.geometry import AABB

CFG = EvalConfig(clean=False)


def box(lo, hi):
    return AABB(np.array(lo, float), np.array(hi, float))


def test_every_lost_object_and_false_positive_gets_its_cause():
    gts = [
        GTObject("mug", "Mug", box([0, 0, 0], [1, 1, 1])),  # verified
        GTObject("cup", "Cup", box([5, 0, 0], [6, 1, 1])),  # predicted as a Bowl: label
        GTObject("pan", "Pan", box([10, 0, 0], [11, 1, 1])),  # box a quarter of the object: box_small
        GTObject("pot", "Pot", box([15, 0, 0], [16, 1, 1])),  # box four times too large: box_large
        GTObject("vase", "Vase", box([20, 0, 0], [21, 1, 1])),  # nothing near it: never_created
        GTObject("bin", "Bin", box([25, 0, 0], [26, 1, 1])),  # culled while stable
        GTObject("apple#old", "Apple", box([30, 0, 0], [31, 1, 1]), state="missing"),
    ]
    preds = [
        PredObject("p_mug", "Mug", box=box([0, 0, 0], [1, 1, 1])),
        PredObject("p_mug_dup", "Mug", box=box([0, 0, 0], [0.3, 0.3, 0.3])),  # duplicate fragment
        PredObject("p_bowl", "Bowl", box=box([5, 0, 0], [6, 1, 1])),
        PredObject("p_pan", "Pan", box=box([10, 0, 0], [10.5, 0.5, 1])),
        PredObject("p_pot", "Pot", box=box([15, 0, 0], [17, 2, 1])),
        PredObject("p_apple", "Apple", box=box([30, 0, 0], [31, 1, 1])),  # ghost of the moved apple
        PredObject("p_lamp", "Lamp", box=box([40, 0, 0], [41, 1, 1])),  # spurious
    ]
    nm = evaluate_nodes(preds, gts, CFG, label_sim=exact_label_similarity)
    a = attribute_nodes(preds, gts, nm, CFG, label_sim=exact_label_similarity, culled_ids=["bin"]).to_dict()
    assert nm.tp == 1
    assert a["lost"] == {"culled_stable": 1, "label": 1, "box_large": 1, "box_small": 1, "box_offset": 0,
                         "taken": 0, "never_created": 1}
    assert a["fp"] == {"duplicate": 1, "ghost": 1, "mislocated": 2, "mislabelled": 1, "spurious": 1}
    # every lost object and every FP has exactly one cause
    assert sum(a["lost"].values()) == nm.n_gt - nm.tp and sum(a["fp"].values()) == nm.n_pred - nm.tp
    assert a["iou"]["box_small"] == [0.25] and a["lost_ids"]["never_created"] == ["vase"]
    assert aggregate_attributions([a, a])["fp"]["ghost"] == 2


def test_one_prediction_spanning_two_objects_is_taken():
    gts = [GTObject("a", "Chair", box([0, 0, 0], [1, 1, 1])), GTObject("b", "Chair", box([1, 0, 0], [2, 1, 1]))]
    preds = [PredObject("p", "Chair", box=box([0.2, 0, 0], [1.8, 1, 1]))]
    nm = evaluate_nodes(preds, gts, CFG, label_sim=exact_label_similarity)
    a = attribute_nodes(preds, gts, nm, CFG, label_sim=exact_label_similarity).to_dict()
    assert nm.tp == 1 and a["lost"]["taken"] == 1
