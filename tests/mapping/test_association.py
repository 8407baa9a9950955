import numpy as np

from dsg_env.mapping.association import associate, mask_iou_matrix, semantic_similarity
from dsg_env.mapping.config import AssociationConfig


def _masks():
    a = np.zeros((2, 10, 10), bool)
    a[0, :5, :5] = True
    a[1, 5:, 5:] = True
    b = np.zeros((2, 10, 10), bool)
    b[0, :5, :4] = True  # overlaps det 0 by 20 of 25
    b[1, 6:, 6:] = True  # overlaps det 1 by 16 of 25
    return a, b


def test_mask_iou_matrix_eq1():
    a, b = _masks()
    M = mask_iou_matrix(a, b)
    assert M[0, 0] == 20 / 25 and M[1, 1] == 16 / 25 and M[0, 1] == 0 and M[1, 0] == 0


def test_semantic_similarity_eq2():
    f = np.eye(3, dtype=np.float32)
    S = semantic_similarity(f, -f)
    np.testing.assert_allclose(np.diag(S), 0.0)
    np.testing.assert_allclose(semantic_similarity(f, f), np.eye(3) * 0.5 + 0.5)


def test_greedy_association_takes_best_score_first_and_thresholds():
    a, b = _masks()
    f = np.eye(2, dtype=np.float32)
    res = associate(a, f, b, f, [11, 22], AssociationConfig())
    assert res.matches == [11, 22]
    # opposite features: geometry says 0->11 but semantics disagree; s = 0.8 + 0.0 < 1.3 -> no match
    res = associate(a, f, b, -f, [11, 22], AssociationConfig())
    assert res.matches == [None, None]
    # one object, two detections wanting it: the higher score wins, the other stays unmatched
    res = associate(a, np.stack([f[0], f[0]]), b[:1], f[:1], [11], AssociationConfig(min_geometry=0.0,
                                                                                        score_threshold=0.5))
    assert res.matches == [11, None]


def test_empty_inputs():
    res = associate(np.zeros((0, 4, 4), bool), np.zeros((0, 3)), np.zeros((0, 4, 4), bool), np.zeros((0, 3)), [],
                    AssociationConfig())
    assert res.matches == []


def test_point_overlap_matches_brute_force_near_and_far():
    from dsg_env.mapping.association import point_overlap_matrix

    rng = np.random.default_rng(0)
    objs = [rng.normal(c, 0.1, size=(200, 3)) for c in ([0, 0, 0], [3, 0, 0], [0, 3, 1])]
    objs.append(np.zeros((0, 3)))
    dets = [rng.normal(c, 0.1, size=(150, 3)) for c in ([0.05, 0, 0], [3, 0.1, 0], [10, 10, 10])]
    dets.append(np.zeros((0, 3)))
    dets.append(objs[0][:40] + [0.0, 0.0, 0.049])  # a cloud just inside the radius of object 0's box
    r = 0.05
    got = point_overlap_matrix(dets, objs, r)
    want = np.zeros_like(got)
    for i, d in enumerate(dets):
        for j, o in enumerate(objs):
            if len(d) and len(o):
                d2 = ((d[:, None, :] - o[None, :, :]) ** 2).sum(-1).min(1)
                want[i, j] = (d2 <= r * r).mean()
    np.testing.assert_allclose(got, want, atol=1e-6)  # faiss float32 distances vs float64
    assert got[0, 0] > 0.3 and got[1, 1] > 0.3 and got[4, 0] == 1.0
    assert (got[2] == 0).all() and (got[:, 3] == 0).all() and got[0, 1] == 0
