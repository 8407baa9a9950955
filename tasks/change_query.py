"""``DSG/ChangeQuery-v0``: which objects moved since the walkthrough?

## Description

After the walkthrough and the relocation event, the agent explores and answers which of the
walkthrough's movable objects moved. The question's candidates are in ``info["candidates"]``
(reset and every step): ``{"id", "label", "position"}`` of each pickupable object as it stood in
the walkthrough. The answer is a set of candidate ids, given through the env API (no extra
action, so the action space stays the one of :class:`~dsg_env.envs.DynamicSceneEnv`)::

    env.unwrapped.submit_answer(["Mug|+01.22|+01.63|+00.25"])   # any time; the last one counts
    obs, reward, terminated, truncated, info = env.step(STOP)   # scores it

Without a submitted answer the episode is scored on :func:`graph_answer` of the agent's graph at
the end: a candidate counts as moved when the graph holds no live (not ``missing``) node of its
label whose box centre is within ``match_radius`` (0.5 m) of the candidate's walkthrough position.
That is what the graph "knows": with the oracle it is exact, with a stale graph nothing moved,
with a live DSG graph only what the agent looked at again.

## Rewards

At the end (``Stop`` or truncation): the F1 of the answer against the relocated ids; 0 otherwise.

## Termination

``Stop`` terminates; ``max_steps`` (default 200) truncates. The final ``info`` has
``answer``, ``answer_precision``, ``answer_recall``, ``answer_f1`` and ``success`` (F1 == 1).
Precision of an empty answer is 0 when something moved; with nothing moved an empty answer scores 1.

## Registered Configurations

``DSG/ChangeQuery-v0`` (any room kind) and ``DSG/ChangeQuery-{Kitchen,LivingRoom,Bedroom,Bathroom}-v0``.
"""

from __future__ import annotations

import numpy as np

from dsg_env.envs.dynamic_scene import DynamicSceneEnv, EnvConfig
from dsg_env.graph.scene_graph import SceneGraph

__all__ = ["ChangeQueryEnv", "answer_scores", "graph_answer"]


def graph_answer(graph: SceneGraph, candidates: list[dict], match_radius: float = 0.5) -> list[str]:
    """Candidate ids the graph no longer shows at their walkthrough position (see the module docstring)."""
    live: dict[str, list[np.ndarray]] = {}
    for n in graph.nodes():
        if n.state == "missing":
            continue
        c = n.box.center if n.box is not None else n.centroid
        if c is not None:
            live.setdefault(n.label, []).append(np.asarray(c, np.float64))
    out = []
    for cand in candidates:
        pts = live.get(cand["label"], [])
        p = np.asarray(cand["position"], np.float64)
        if not pts or float(np.min(np.linalg.norm(np.stack(pts) - p, axis=1))) > match_radius:
            out.append(cand["id"])
    return out


def answer_scores(answer, truth) -> tuple[float, float, float]:
    """(precision, recall, F1) of a set of ids against the true set."""
    a, t = set(answer), set(truth)
    if not a and not t:
        return 1.0, 1.0, 1.0
    tp = len(a & t)
    p = tp / len(a) if a else 0.0
    r = tp / len(t) if t else 0.0
    f = 2 * tp / (len(a) + len(t))
    return p, r, f


class ChangeQueryEnv(DynamicSceneEnv):
    """Answer which objects moved (see the module docstring).

    Args:
        config: :class:`~dsg_env.envs.EnvConfig`; keyword arguments override its fields.
        render_mode: None or ``"rgb_array"``.
        match_radius: radius (m) of :func:`graph_answer`.
    """

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, *,
                 match_radius: float = 0.5, **overrides):
        if config is None:
            overrides.setdefault("max_steps", 200)
        super().__init__(config, render_mode=render_mode, **overrides)
        self.match_radius = float(match_radius)

    def _task_reset(self) -> None:
        self.candidates = [{"id": o.object_id, "label": o.object_type, "position": o.aabb.center.tolist()}
                           for o in self.prior_objects if o.pickupable]
        self._candidate_ids = {c["id"] for c in self.candidates}
        self._answer: list[str] | None = None
        self.final_scores: dict | None = None

    def submit_answer(self, object_ids) -> None:
        """Set the answer (candidate ids); raises naming an id that is not a candidate."""
        ids = [str(i) for i in object_ids]
        bad = [i for i in ids if i not in self._candidate_ids]
        if bad:
            raise ValueError(f"not candidates of this episode: {bad} (see info['candidates'])")
        self._answer = sorted(set(ids))

    def current_answer(self) -> list[str]:
        """The submitted answer, or :func:`graph_answer` of the agent's graph."""
        if self._answer is not None:
            return list(self._answer)
        return graph_answer(self.scene_graph, self.candidates, self.match_radius)

    def _task_step(self, action_name: str) -> tuple[float, bool, dict]:
        end = action_name == "Stop" or self.step_count >= self.config.max_steps
        if not end:
            return 0.0, False, {}
        ans = self.current_answer()
        p, r, f = answer_scores(ans, self.moved_ids)
        self.final_scores = {"answer": ans, "answer_precision": p, "answer_recall": r, "answer_f1": f,
                             "success": bool(f >= 1.0)}
        return f, action_name == "Stop", dict(self.final_scores)

    def _info(self) -> dict:
        info = super()._info()
        info["candidates"] = list(getattr(self, "candidates", []))
        return info
