import json
import re

import numpy as np
import pytest
from relations_helpers import IDS, request_images, request_text, tabletop_objects

from dsg_env.relations.describe import STRUCTURE_SYSTEM, VLMDescriber, context_box, mask_box
from dsg_env.relations.llm_client import ChatClient, LLMConfig
from dsg_env.relations.objects import RelationObject, select_best_views
from dsg_env.relations.reason import SYSTEM_PROMPT, LLMReasoner, LLMReasonerConfig, reason_relations
from dsg_env.relations.relation import AnswerError

TRUTH = {
    frozenset((IDS["mug"], IDS["table"])): (IDS["mug"], "on", IDS["table"]),
    frozenset((IDS["bowl"], IDS["table"])): (IDS["bowl"], "on", IDS["table"]),
    frozenset((IDS["apple"], IDS["bowl"])): (IDS["apple"], "in", IDS["bowl"]),
    frozenset((IDS["apple"], IDS["table"])): None,
    frozenset((IDS["book"], IDS["table"])): (IDS["book"], "on", IDS["table"]),
    frozenset((IDS["lamp"], IDS["table"])): (IDS["lamp"], "on", IDS["table"]),
    frozenset((IDS["book"], IDS["lamp"])): (IDS["book"], "next to", IDS["lamp"]),
}


def answer(s, p, o):
    return json.dumps({"subject": s, "predicate": p, "object": o})


def with_views(objects: dict[str, RelationObject]) -> list[RelationObject]:
    """Give every object a view: one 120x240 image with a coloured rectangle per object."""
    rgb = np.full((120, 240, 3), 210, np.uint8)
    inst = np.zeros((120, 240), np.int32)
    id_map = {}
    for k, o in enumerate(objects.values(), start=1):
        r0, c0 = 10 + (k % 3) * 35, 10 + (k // 3) * 70
        rgb[r0:r0 + 30, c0:c0 + 60] = ((37 * k) % 255, (91 * k) % 255, (53 * k) % 255)
        inst[r0:r0 + 30, c0:c0 + 60] = k
        id_map[k] = o.object_id
    views = select_best_views([(rgb, inst, id_map)], {o.object_id: o.label for o in objects.values()})
    return [RelationObject(o.object_id, o.label, o.points, o.box, views.get(o.object_id)) for o in objects.values()]


def pair_of(req) -> frozenset:
    ids = re.findall(r'Object [AB]: id "([^"]+)"', request_text(req))
    return frozenset(ids)


def make_responder(script: dict, truth=TRUTH):
    """Describer requests get canned text; reasoning requests get ``script[pair]`` in order, then the truth."""

    def respond(req, headers):
        system = req["messages"][0]["content"] if req["messages"][0]["role"] == "system" else None
        text = request_text(req)
        if request_images(req) and system is None:
            return (200, "A plain object." if "greyed out" in text else "It stands among other objects.")
        if system == STRUCTURE_SYSTEM:
            label = re.findall(r"Label: (\S+)", text)[-1]
            return (200, json.dumps({"category": label.lower(), "visual_context": f"near things ({label})"}))
        assert system == SYSTEM_PROMPT, "unexpected request"
        key = pair_of(req)
        queue = script.get(key, [])
        if queue:
            item = queue.pop(0)
            return item if isinstance(item, tuple) else (200, item)
        t = truth[key]
        a, b = sorted(key)
        return (200, answer(*t) if t else answer(a, "none", b))

    return respond


def _client(server, cache, **kw):
    cfg = dict(base_url=server.base_url, model="test-vlm", api_key="sk-test", timeout_s=0.3, max_retries=2,
               backoff_s=0.01, cache_dir=str(cache))
    cfg.update(kw)
    return ChatClient(LLMConfig(**cfg), sleep=lambda s: None)


def _triples(rels):
    return {(r.subject, r.predicate, r.object) for r in rels}


EXPECTED = {TRUTH[k] for k in TRUTH if TRUTH[k] and k != frozenset((IDS["book"], IDS["lamp"]))}


def scripted():
    return {
        frozenset((IDS["mug"], IDS["table"])): ['{"subject": "Mug|+0.20|+0.10|+0.80", "predicate": "on"',
                                                answer(IDS["mug"], "on", IDS["table"])],
        frozenset((IDS["book"], IDS["lamp"])): [answer(IDS["book"], "beside", IDS["lamp"])] * 2,
        frozenset((IDS["bowl"], IDS["table"])): [(500, "internal error"), answer(IDS["bowl"], "on", IDS["table"])],
        frozenset((IDS["apple"], IDS["bowl"])): [("sleep", 0.8), answer(IDS["apple"], "in", IDS["bowl"])],
        frozenset((IDS["lamp"], IDS["table"])): [answer("DeskLamp", "on", "DiningTable")],  # labels are fine
        frozenset((IDS["book"], IDS["table"])): [answer(IDS["fridge"], "on", IDS["table"]),  # not in the pair
                                                 answer(IDS["book"], "on", IDS["table"])],
    }


def test_llm_with_visual_context_recovers_records_and_caches(chat_server, tmp_path):
    objects = with_views(tabletop_objects())
    chat_server.responder = make_responder(scripted())
    client = _client(chat_server, tmp_path / "cache")
    reasoner, describer = LLMReasoner(client), VLMDescriber(client)
    rels, report = reason_relations(objects, reasoner, describer)

    assert _triples(rels) == EXPECTED
    assert all(r.source == "llm:test-vlm" for r in rels)
    assert report.reasoner == "llm:test-vlm" and report.describer == "vlm:test-vlm"
    assert report.n_candidates == 7 and report.n_relations == 5
    (fail,) = report.failures
    assert fail.stage == "reason" and set(fail.ids) == {IDS["book"], IDS["lamp"]}
    assert "unknown predicate 'beside'" in fail.reason and "beside" in fail.raw

    reqs = chat_server.requests
    assert all(r["model"] == "test-vlm" for r in reqs)
    assert all(h["Authorization"] == "Bearer sk-test" for h in chat_server.headers)
    image_reqs = [r for r in reqs if request_images(r)]
    assert len(image_reqs) == 2 * 6  # object + context crop for the 6 objects of candidate pairs
    assert all(len(request_images(r)) == 1 and request_images(r)[0].startswith("data:image/png;base64,")
               for r in image_reqs)
    reason_reqs = [r for r in reqs if r["messages"][0]["content"] == SYSTEM_PROMPT]
    assert reason_reqs and all("visual description" in request_text(r) and not request_images(r)
                               for r in reason_reqs)
    mug_req = next(r for r in reason_reqs if pair_of(r) == frozenset((IDS["mug"], IDS["table"])))
    assert '"category": "mug"' in request_text(mug_req) and "height difference" in request_text(mug_req)
    # 7 pairs + 1 malformed retry + 1 unknown-predicate retry + 1 foreign-object retry, + 500 + timeout.
    assert len(reason_reqs) == 7 + 3 + 2
    assert report.llm["requests_sent"] == len(reqs) and report.llm["retries"] == 2

    # The rerun costs nothing: every answer comes from the cache, with the same outcome.
    n = len(reqs)
    client2 = _client(chat_server, tmp_path / "cache")
    rels2, report2 = reason_relations(objects, LLMReasoner(client2), VLMDescriber(client2))
    assert len(chat_server.requests) == n and report2.llm["requests_sent"] == 0
    assert [r.triple() for r in rels2] == [r.triple() for r in rels]
    assert [f.reason for f in report2.failures] == [f.reason for f in report.failures]


def test_without_visual_context_the_llm_gets_labels_and_geometry_only(chat_server, tmp_path):
    objects = with_views(tabletop_objects())
    chat_server.responder = make_responder({})
    client = _client(chat_server, tmp_path / "cache")
    reasoner = LLMReasoner(client, LLMReasonerConfig(visual_context=False))
    rels, report = reason_relations(objects, reasoner, VLMDescriber(client))
    assert report.describer is None and report.reasoner == "llm:test-vlm:no-context"
    assert len(chat_server.requests) == 7  # one per candidate pair, no describer request
    for r in chat_server.requests:
        assert not request_images(r) and "visual description" not in request_text(r)
        assert "centre (x, y, z)" in request_text(r) and "point overlap" in request_text(r)
    assert _triples(rels) == {t for t in TRUTH.values() if t}
    assert all(r.source == "llm:test-vlm:no-context" for r in rels)


def test_attached_images_for_a_vlm_reasoner(chat_server, tmp_path):
    objects = with_views(tabletop_objects())
    chat_server.responder = make_responder({})
    client = _client(chat_server, tmp_path / "cache")
    reasoner = LLMReasoner(client, LLMReasonerConfig(attach_images=True))
    rels, _ = reason_relations(objects, reasoner, None)
    reason_reqs = [r for r in chat_server.requests if r["messages"][0]["content"] == SYSTEM_PROMPT]
    assert len(reason_reqs) == 7 and all(len(request_images(r)) == 2 for r in reason_reqs)
    assert all("visual description: not available" in request_text(r) for r in reason_reqs)


def test_persistent_http_errors_are_recorded_and_the_rest_goes_on(chat_server, tmp_path):
    objects = list(tabletop_objects().values())
    down = frozenset((IDS["book"], IDS["lamp"]))
    chat_server.responder = make_responder({down: [(503, "overloaded")] * 10})
    client = _client(chat_server, tmp_path / "cache", max_retries=2)
    rels, report = reason_relations(objects, LLMReasoner(client, LLMReasonerConfig(visual_context=False),
                                                         fallback=None))
    (fail,) = report.failures
    assert set(fail.ids) == down and fail.reason.startswith("http:") and "503" in fail.reason
    assert _triples(rels) == EXPECTED and report.fallback is None and report.n_fallback == 0
    assert len(chat_server.requests) == 6 + 3  # 3 attempts on the failing pair


def test_llm_fallback_to_geometric_recorded_in_graph_meta(chat_server, tmp_path):
    import socket

    from dsg_env.pipeline import DSG
    from dsg_env.relations.reason import GeometricReasoner

    objects = list(tabletop_objects().values())
    geo, _ = reason_relations(objects, GeometricReasoner())
    # One pair's server errors: that pair is decided geometrically, the others by the LLM.
    down = frozenset((IDS["book"], IDS["lamp"]))
    chat_server.responder = make_responder({down: [(503, "overloaded")] * 10})
    rels, report = reason_relations(objects, LLMReasoner(_client(chat_server, tmp_path / "c1", max_retries=2),
                                                         LLMReasonerConfig(visual_context=False)))
    assert _triples(rels) == EXPECTED | {TRUTH[down]}
    (fb,) = [r for r in rels if r.source == "geometric"]
    assert frozenset((fb.subject, fb.object)) == down and "decided by geometric" in report.failures[0].reason
    assert report.graph_meta() == {"reasoner": "llm:test-vlm:no-context", "fallback": "geometric", "n_fallback": 1,
                                   "n_candidates": 7, "n_failures": 1}
    # A dead endpoint: the circuit breaker opens after the first pair and the rest costs nothing; the
    # relations are the geometric reasoner's, not nothing.
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    dead = ChatClient(LLMConfig(base_url=f"http://127.0.0.1:{port}", model="m", cache_dir="", max_retries=4),
                      sleep=lambda s: None)
    rels, report = reason_relations(objects, LLMReasoner(dead, LLMReasonerConfig(visual_context=False)))
    assert sorted(r.triple() for r in rels) == sorted(r.triple() for r in geo)
    assert report.n_fallback == report.n_candidates == 7 and dead.requests_sent == 5
    assert all(f.reason.startswith("http:") for f in report.failures)
    # The pipeline writes the record into the graph's metadata.
    d = DSG(reasoner=LLMReasoner(dead, LLMReasonerConfig(visual_context=False)))
    assert d.scene_graph().meta["relations"] == {"reasoner": "llm:m:no-context", "fallback": "geometric", "n_fallback": 0,
                                                 "n_candidates": 0, "n_failures": 0}


@pytest.fixture
def offline_reasoner(tmp_path):
    # Parsing needs no server: the client is never called.
    return LLMReasoner(ChatClient(LLMConfig(base_url="http://127.0.0.1:9", model="m", cache_dir="")))


def test_parse_is_strict(offline_reasoner, tabletop):
    mug, table = tabletop["mug"], tabletop["table"]
    p = offline_reasoner.parse
    assert p(answer(IDS["mug"], "on", IDS["table"]), mug, table) == (IDS["mug"], "on", IDS["table"], 1.0)
    assert p("```json\n" + answer("Mug", "ON", "DiningTable") + "\n```", mug, table)[:3] == (
        IDS["mug"], "on", IDS["table"])
    assert p(answer(IDS["table"], "next_to", IDS["mug"]), mug, table)[1] == "next to"
    assert p(answer("", "none", ""), mug, table) is None
    assert p(json.dumps({"subject": "Mug", "predicate": "on", "object": "DiningTable", "confidence": 0.4,
                         "reason": "resting"}), mug, table)[3] == 0.4
    bad = {
        "Sure! " + answer("Mug", "on", "DiningTable"): "malformed JSON",
        "[1, 2]": "JSON object",
        json.dumps({"subject": "Mug", "predicate": "on"}): "missing",
        json.dumps({"subject": "Mug", "predicate": "on", "object": "DiningTable", "why": 1}): "unexpected",
        answer("Mug", "on top of", "DiningTable"): "unknown predicate",
        answer("Cup", "on", "DiningTable"): "neither",
        answer("Mug", "on", "Mug"): "same object",
        json.dumps({"subject": "Mug", "predicate": "on", "object": "DiningTable", "confidence": 3}): "confidence",
        json.dumps({"subject": 1, "predicate": "on", "object": "DiningTable"}): "string",
    }
    for text, msg in bad.items():
        with pytest.raises(AnswerError, match=msg):
            p(text, mug, table)


def test_same_labels_must_be_named_by_id(offline_reasoner):
    a = RelationObject.from_points("Chair|1", "Chair", np.random.default_rng(0).random((10, 3)))
    b = RelationObject.from_points("Chair|2", "Chair", np.random.default_rng(1).random((10, 3)))
    assert offline_reasoner.parse(answer("Chair|1", "next to", "Chair|2"), a, b)[:3] == ("Chair|1", "next to",
                                                                                          "Chair|2")
    with pytest.raises(AnswerError, match="neither"):
        offline_reasoner.parse(answer("Chair", "next to", "Chair|2"), a, b)


def test_vlm_describer_crops_retries_and_falls_back(chat_server, tmp_path):
    objects = with_views(tabletop_objects())
    mug = next(o for o in objects if o.object_id == IDS["mug"])
    client = _client(chat_server, tmp_path / "cache")
    describer = VLMDescriber(client)
    obj_crop, ctx_crop = describer.crops(mug.view)
    r0, r1, c0, c1 = context_box(mask_box(mug.view.mask), 2.5, mug.view.shape)
    assert obj_crop.shape == (30, 60, 3) and ctx_crop.shape == (r1 - r0, c1 - c0, 3)
    assert (r1 - r0, c1 - c0) == (63, 115)  # 2.5 x (30, 60) = (75, 150), clipped at the bottom and left
    answers = {"structure": ['{"category": "mug"', "category: mug"]}  # malformed twice

    def respond(req, headers):
        if req["messages"][0]["content"] == STRUCTURE_SYSTEM:
            return (200, answers["structure"].pop(0))
        return (200, "A red ceramic mug." if "greyed out" in request_text(req) else "On a wooden table.")

    chat_server.responder = respond
    d = describer.describe(mug)
    assert (d.object_text, d.context_text) == ("A red ceramic mug.", "On a wooden table.")
    assert d.category == "Mug" and d.visual_context == "On a wooden table."  # the fallback
    (fail,) = describer.failures
    assert fail.stage == "describe" and "structured answer" in fail.reason
    # The retry carried the bad answer and the error back to the model.
    last = chat_server.requests[-1]["messages"]
    assert last[-2] == {"role": "assistant", "content": '{"category": "mug"'} and "invalid" in last[-1]["content"]
    # An unreachable VLM gives a box-only description and a recorded failure.
    chat_server.responder = lambda req, h: (500, "down")
    d2 = describer.describe(next(o for o in objects if o.object_id == IDS["bowl"]))
    assert "request failed" in d2.context_text and describer.failures[-1].reason.startswith("http:")
