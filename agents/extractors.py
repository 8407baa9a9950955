"""SB3 features extractors for the DSG observation ``Dict``.

:class:`SceneGraphExtractor` reads the padded graph arrays of
:class:`~dsg_env.graph.encode.GraphEncoder` (``node_feats``, ``node_mask``, ``edge_index``,
``edge_type``, ``edge_mask``), the ``goal`` (one-hot after SB3's preprocessing), the ``pose`` and the
``depth`` image:

1. node features (their ``goal`` column already marks the target category's nodes, see
   ``env.unwrapped.node_feature_names``) through an MLP;
2. ``rounds`` of masked message passing: a message per edge ``W [h_src ; e_type]`` summed into its
   object node, ``h <- h + MLP([h ; sum])`` on filled slots only;
3. masked mean, masked max and goal-conditioned attention pooling over the node slots;
4. the goal summary (``goal_summary=True``): the egocentric columns of the nearest node with the
   goal flag that is not marked ``missing``, ``(distance / max_range, 1 - min(distance, near_range) / near_range, bearing_cos,
   bearing_sin, height, present)``, zeros when no
   node has the flag, straight into the head (no pooling between the policy and the goal's bearing);
5. a small CNN on depth (metres / ``max_depth``; ``use_depth=False`` leaves it out), and the pose,
   the goal and the cues ``goal_path``, ``explore_path`` and ``graph_fresh`` (when the space has them) as they are (``use_graph=False`` leaves items 1-3 out, ``use_pose=False`` the pose);
6. all concatenated and projected to ``features_dim``.

``rgb`` is not used (drop it with :class:`dsg_env.envs.wrappers.DropKeys` to save rollout memory).
Every layer is sized from the observation space.
"""

from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from dsg_env.graph import vocab

__all__ = ["READABLE_KEYS", "SceneGraphExtractor"]

_GRAPH_KEYS = ("node_feats", "node_mask", "edge_index", "edge_type", "edge_mask")
#: the graph keys the extractor reads without the message passing (``use_graph=False``).
_NODE_KEYS = ("node_feats", "node_mask")
#: every observation key the extractor can read.
READABLE_KEYS = (*_GRAPH_KEYS, "goal", "goal_path", "explore_path", "graph_fresh", "pose", "depth")
#: node_feats columns the goal summary reads (egocentric frame, ``GraphEncoder.feature_names``).
GOAL_SUMMARY_COLUMNS = ("goal", "distance", "bearing_cos", "bearing_sin", "height")
#: width of the goal summary (:meth:`SceneGraphExtractor.goal_features`).
SUMMARY_DIM = 6
#: the egocentric layout ends with these columns (see ``dsg_env.graph.encode``): where the summary's
#: columns are when the extractor is not given ``feature_names``.
_EGO_TAIL = ("goal", "distance", "bearing_cos", "bearing_sin", "height", "extent_forward", "extent_left",
             "extent_up", "state=stable", "state=appeared", "state=missing", "log_count")


class SceneGraphExtractor(BaseFeaturesExtractor):
    """Graph message passing + depth CNN (see the module docstring).

    Args:
        observation_space: the env's ``Dict`` space (graph keys, ``goal`` Discrete; ``pose`` and
            ``depth`` used when present).
        features_dim: output size.
        hidden: node embedding size.
        rounds: message-passing rounds.
        cnn_channels: channels of the three depth convolutions.
        goal_summary: add the goal summary (item 4 of the module docstring). Measured reason: see
            ``agents.ppo.POLICY_DEFAULTS``.
        use_depth: read ``depth`` through the CNN when the space has it. Measured reason: see
            ``agents.ppo.POLICY_DEFAULTS``.
        feature_names: the names of the ``node_feats`` columns (``env.unwrapped.node_feature_names``)
            where the goal summary finds its columns; None: the egocentric layout's last 12 columns.
        max_range: the encoder's distance clip (m), to scale the summary's distance to [0, 1].
        near_range: the summary's closeness, 1 at the node, 0 from this range (m) on (and without a
            goal node): the
            Stop decision turns on distances around the 1 m success radius, 0.05 apart in units of
            ``max_range`` (its own effect on learning is not measured separately).
        use_graph: run the message passing and pooling of items 1-3 (False: the graph reaches the
            head only through the goal summary). Measured reason: see ``agents.ppo.POLICY_DEFAULTS``.
        use_pose: append ``pose`` when the space has it.
        use_path: append ``goal_path`` (the object-search tasks' path cue to the graph's goal nodes,
            ``tasks.object_search.GOAL_PATH_COLUMNS``) when the space has it. Measured reason: see
            ``agents.ppo.POLICY_DEFAULTS``.
        use_explore: append ``explore_path`` (the path to the nearest unvisited exploration
            viewpoint, ``tasks.object_search.EXPLORE_PATH_COLUMNS``) when the space has it.
        use_fresh: append ``graph_fresh`` (1 when the graph holds the observation's frame,
            ``MovedObjectSearch``'s ``fresh_cue``) when the space has it.
    """

    def __init__(self, observation_space: spaces.Dict, features_dim: int = 256, hidden: int = 64, rounds: int = 2,
                 cnn_channels: tuple[int, int, int] = (16, 32, 32), goal_summary: bool = True,
                 use_depth: bool = True, feature_names: list[str] | None = None, max_range: float = 20.0,
                 near_range: float = 2.0, use_graph: bool = True, use_pose: bool = True, use_path: bool = True,
                 use_explore: bool = True, use_fresh: bool = True):
        super().__init__(observation_space, features_dim)
        sp = observation_space.spaces
        missing = [k for k in (*(_GRAPH_KEYS if use_graph else _NODE_KEYS), "goal") if k not in sp]
        if missing:
            raise KeyError(f"SceneGraphExtractor needs observation keys {missing}; got {list(sp)}")
        if not isinstance(sp["goal"], spaces.Discrete):
            raise TypeError(f"observation 'goal' must be Discrete, got {sp['goal']}")
        self.n_goal = int(sp["goal"].n)
        feat_dim = int(sp["node_feats"].shape[-1])
        et = sp.get("edge_type")  # absent when use_graph=False dropped the edge arrays
        self.n_edge_types = int(et.high.max()) + 1 if et is not None and et.high.size else len(vocab.PREDICATES)
        self.rounds = int(rounds)
        self.use_graph = bool(use_graph)
        out = self.n_goal
        if self.use_graph:
            self.node_in = nn.Sequential(nn.Linear(feat_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
            self.edge_emb = nn.Embedding(self.n_edge_types, hidden)
            self.msg = nn.ModuleList([nn.Linear(2 * hidden, hidden) for _ in range(self.rounds)])
            self.upd = nn.ModuleList([nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU())
                                      for _ in range(self.rounds)])
            self.query = nn.Linear(self.n_goal, hidden)
            out += 3 * hidden
        self.goal_summary = bool(goal_summary)
        if self.goal_summary:
            names = list(feature_names) if feature_names is not None else [None] * (feat_dim - len(_EGO_TAIL)) + list(
                _EGO_TAIL)
            if len(names) != feat_dim or any(c not in names for c in GOAL_SUMMARY_COLUMNS):
                raise ValueError(f"goal_summary needs node_feats columns {GOAL_SUMMARY_COLUMNS} (egocentric frame); "
                                 f"feature_names has {len(names)} names for {feat_dim} columns")
            self.summary_cols = [names.index(c) for c in GOAL_SUMMARY_COLUMNS]
            # a node marked missing (the graph's record of where a moved object was) is no goal
            self.missing_col = names.index("state=missing") if "state=missing" in names else None
            self.max_range = float(max_range)
            self.near_range = float(near_range)
            out += SUMMARY_DIM
        self.has_path = bool(use_path) and "goal_path" in sp
        if self.has_path:
            out += int(sp["goal_path"].shape[0])
        self.has_explore = bool(use_explore) and "explore_path" in sp
        if self.has_explore:
            out += int(sp["explore_path"].shape[0])
        self.has_fresh = bool(use_fresh) and "graph_fresh" in sp
        if self.has_fresh:
            out += int(sp["graph_fresh"].shape[0])
        self.has_pose = bool(use_pose) and "pose" in sp
        if self.has_pose:
            out += int(sp["pose"].shape[0])
        self.has_depth = bool(use_depth) and "depth" in sp
        if self.has_depth:
            d = sp["depth"]
            self.max_depth = float(d.high.max()) if d.high.size and float(d.high.max()) < 1e6 else 10.0
            c1, c2, c3 = cnn_channels
            self.cnn = nn.Sequential(
                nn.Conv2d(1, c1, 8, stride=4), nn.ReLU(),
                nn.Conv2d(c1, c2, 4, stride=2), nn.ReLU(),
                nn.Conv2d(c2, c3, 3, stride=1), nn.ReLU(), nn.Flatten())
            with torch.no_grad():
                n = self.cnn(torch.zeros(1, 1, d.shape[0], d.shape[1])).shape[1]
            self.cnn_out = nn.Sequential(nn.Linear(n, hidden), nn.ReLU())
            out += hidden
        self.head = nn.Sequential(nn.Linear(out, features_dim), nn.ReLU())

    @staticmethod
    def keys_read(use_graph: bool = True, use_depth: bool = True, use_pose: bool = True, use_path: bool = True,
                  use_explore: bool = True, use_fresh: bool = True, **_) -> tuple[str, ...]:
        """The observation keys an extractor with these settings reads (when the space has them); the
        rest of :data:`READABLE_KEYS` (and ``rgb``) can be dropped before the policy sees them."""
        keys = [*(_GRAPH_KEYS if use_graph else _NODE_KEYS), "goal"]
        keys += [k for k, on in (("goal_path", use_path), ("explore_path", use_explore), ("graph_fresh", use_fresh),
                                 ("pose", use_pose), ("depth", use_depth)) if on]
        return tuple(keys)

    def graph_features(self, obs: dict) -> torch.Tensor:
        """``[B, 3 hidden]`` pooled graph features (mean, max, goal attention)."""
        x = obs["node_feats"].float()
        mask = obs["node_mask"].float()
        B, N, _ = x.shape
        goal = obs["goal"].float().reshape(B, -1)  # SB3's one-hot may carry a singleton axis
        h = self.node_in(x) * mask[..., None]
        ei = obs["edge_index"].long().clamp(0, N - 1)
        et = obs["edge_type"].long().clamp(0, self.n_edge_types - 1)
        em = obs["edge_mask"].float()
        offs = (torch.arange(B, device=x.device) * N)[:, None]
        src = (ei[..., 0] + offs).reshape(-1)
        dst = (ei[..., 1] + offs).reshape(-1)
        e = self.edge_emb(et).reshape(B * ei.shape[1], -1)
        for r in range(self.rounds):
            flat = h.reshape(B * N, -1)
            m = self.msg[r](torch.cat([flat[src], e], -1)) * em.reshape(-1, 1)
            agg = torch.zeros_like(flat).index_add_(0, dst, m).reshape(B, N, -1)
            h = (h + self.upd[r](torch.cat([h, agg], -1))) * mask[..., None]
        cnt = mask.sum(1, keepdim=True).clamp(min=1.0)
        mean = h.sum(1) / cnt
        mx = torch.where(mask[..., None] > 0, h, torch.full_like(h, -1e4)).max(1).values
        mx = torch.where(mask.sum(1, keepdim=True) > 0, mx, torch.zeros_like(mx))
        q = self.query(goal)
        logits = (h * q[:, None, :]).sum(-1) / h.shape[-1] ** 0.5
        logits = logits.masked_fill(mask <= 0, -1e4)
        att = torch.softmax(logits, dim=1) * (mask.sum(1, keepdim=True) > 0)
        pooled = (att[..., None] * h).sum(1)
        return torch.cat([mean, mx, pooled], -1)

    def goal_features(self, obs: dict) -> torch.Tensor:
        """``[B, 6]``: (distance / max_range, 1 - min(distance, near_range) / near_range, bearing_cos,
        bearing_sin, height, 1) of the nearest filled node with the goal flag that is not marked
        ``missing`` (a live graph's record of where a moved object was, which ``goal_path`` skips
        too; the oracle graphs have none); zeros when there is none."""
        x = obs["node_feats"].float()
        g, dist, cos, sin, height = (x[..., c] for c in self.summary_cols)
        is_goal = (obs["node_mask"].float() > 0) & (g > 0.5)
        if self.missing_col is not None:
            is_goal = is_goal & (x[..., self.missing_col] < 0.5)
        idx = torch.where(is_goal, dist, torch.full_like(dist, float("inf"))).argmin(1, keepdim=True)
        present = is_goal.any(1, keepdim=True).float()
        near = 1.0 - dist.clamp(max=self.near_range) / self.near_range
        pick = [t.gather(1, idx) for t in (dist / self.max_range, near, cos, sin, height)]
        return torch.cat(pick + [torch.ones_like(present)], -1) * present

    def forward(self, obs: dict) -> torch.Tensor:
        B = obs["node_feats"].shape[0]
        parts = [self.graph_features(obs)] if self.use_graph else []
        parts.append(obs["goal"].float().reshape(B, -1))
        if self.goal_summary:
            parts.append(self.goal_features(obs))
        if self.has_path:
            parts.append(obs["goal_path"].float())
        if self.has_explore:
            parts.append(obs["explore_path"].float())
        if self.has_fresh:
            parts.append(obs["graph_fresh"].float())
        if self.has_pose:
            parts.append(obs["pose"].float())
        if self.has_depth:
            d = obs["depth"].float().permute(0, 3, 1, 2) / self.max_depth
            parts.append(self.cnn_out(self.cnn(d)))
        return self.head(torch.cat(parts, -1))
