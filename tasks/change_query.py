"""``DSG/ChangeQuery-v0``: which objects moved since the walkthrough?

## Description

After the walkthrough and the relocation event, the agent explores and answers which of the
walkthrough's movable objects moved. The question's candidates are in ``info["candidates"]``
(reset and every step): ``{"id", "label", "position"}`` of each pickupable object as it stood in
the walkthrough, in slot order; the observation has them too (see below).

## Action Space

``Discrete(6 + max_candidates)`` (``max_candidates`` = 48 by default): the six actions of
:class:`~dsg_env.envs.DynamicSceneEnv`, then one *answer action* per candidate slot: ``6 + k``
("Mark:k") toggles candidate ``k`` in the answer (marks it moved, or unmarks it); it takes a step
and does not move the agent; marking an empty slot does nothing (``last_action_success`` False).
``Stop`` scores the marked set. A policy answers entirely through ``step()``, so this works in
vector envs::

    for k in slots_of_moved_objects:
        env.step(6 + k)          # mark
    env.step(STOP)               # scores the answer

``env.unwrapped.submit_answer(ids)`` sets the answer outside the action space (for scripts);
``info["answer_marks"]`` lists the marked ids.

## Observation Space

That of :class:`~dsg_env.envs.DynamicSceneEnv` plus ``candidate_mask`` ``MultiBinary(K)`` (slot in
use), ``candidate_category`` ``[K]`` int64 (index into ``env.categories``), ``candidate_position``
``[K, 3]`` float32 (walkthrough box centre, world frame, metres) and ``answer`` ``MultiBinary(K)``
(the marks so far), ``K = max_candidates``.

Without an answer (no answer action taken, nothing submitted) the episode is scored on
:func:`graph_answer` of the agent's graph at the end: a candidate counts as moved when the graph holds no live (not ``missing``) node of its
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
from gymnasium import spaces

from dsg_env.envs.dynamic_scene import ACTIONS, DynamicSceneEnv, EnvConfig
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState

__all__ = ["ChangeQueryEnv", "answer_scores", "graph_answer"]


def graph_answer(graph: SceneGraph, candidates: list[dict], match_radius: float = 0.5) -> list[str]:
    """Candidate ids the graph no longer shows at their walkthrough position (see the module docstring)."""
    live: dict[str, list[np.ndarray]] = {}
    for n in graph.nodes():
        if n.state == NodeState.MISSING:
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
        max_candidates: answer slots (the action space and the candidate arrays); a room with more
            pickupable objects raises at reset, naming this argument.
    """

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, *,
                 match_radius: float = 0.5, max_candidates: int = 48, **overrides):
        if config is None:
            overrides.setdefault("max_steps", 200)
        super().__init__(config, render_mode=render_mode, **overrides)
        self.match_radius = float(match_radius)
        if int(max_candidates) < 1:
            raise ValueError(f"max_candidates must be >= 1, got {max_candidates}")
        K = self.max_candidates = int(max_candidates)
        self.action_names = ACTIONS + tuple(f"Mark:{k}" for k in range(K))
        self.action_space = spaces.Discrete(len(self.action_names))
        self.observation_space = spaces.Dict({
            **self.observation_space.spaces,
            "candidate_mask": spaces.MultiBinary(K),
            "candidate_category": spaces.Box(0, len(self.categories) - 1, shape=(K,), dtype=np.int64),
            "candidate_position": spaces.Box(-100.0, 100.0, shape=(K, 3), dtype=np.float32),
            "answer": spaces.MultiBinary(K),
        })

    def _task_reset(self) -> None:
        self.candidates = [{"id": o.object_id, "label": o.object_type, "position": o.aabb.center.tolist()}
                           for o in self.prior_objects if o.pickupable]
        if len(self.candidates) > self.max_candidates:
            raise ValueError(f"{self.scene_name} has {len(self.candidates)} candidates, more than "
                             f"max_candidates={self.max_candidates}; make the env with a larger max_candidates")
        self._candidate_ids = {c["id"] for c in self.candidates}
        self._answer: list[str] | None = None
        self._marks = np.zeros(self.max_candidates, np.int8)
        self.final_scores: dict | None = None
        K = self.max_candidates
        self._cand_obs = {"candidate_mask": np.zeros(K, np.int8), "candidate_category": np.zeros(K, np.int64),
                          "candidate_position": np.zeros((K, 3), np.float32)}
        index = {c: i for i, c in enumerate(self.categories)}
        for k, c in enumerate(self.candidates):
            self._cand_obs["candidate_mask"][k] = 1
            self._cand_obs["candidate_category"][k] = index.get(c["label"], 0)
            self._cand_obs["candidate_position"][k] = np.clip(c["position"], -100.0, 100.0)

    def _task_action(self, action_name: str) -> bool:
        """``Mark:k``: toggle candidate ``k`` in the answer (the answer is then the marked set)."""
        k = int(action_name.split(":", 1)[1])
        if k >= len(self.candidates):
            return False
        self._marks[k] ^= 1
        self._answer = [c["id"] for c, m in zip(self.candidates, self._marks) if m]
        return True

    def submit_answer(self, object_ids) -> None:
        """Set the answer (candidate ids); raises naming an id that is not a candidate."""
        ids = [str(i) for i in object_ids]
        bad = [i for i in ids if i not in self._candidate_ids]
        if bad:
            raise ValueError(f"not candidates of this episode: {bad} (see info['candidates'])")
        self._answer = sorted(set(ids))
        self._marks = np.array([int(c["id"] in self._answer) for c in self.candidates]
                               + [0] * (self.max_candidates - len(self.candidates)), np.int8)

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

    def _obs(self) -> dict:
        obs = super()._obs()
        obs.update({k: v.copy() for k, v in self._cand_obs.items()})
        obs["answer"] = self._marks.copy()
        return obs

    def _info(self) -> dict:
        info = super()._info()
        info["candidates"] = list(getattr(self, "candidates", []))
        info["answer_marks"] = [c["id"] for c, m in zip(info["candidates"], getattr(self, "_marks", ())) if m]
        return info
