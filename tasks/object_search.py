"""Object search in a changing room: ``DSG/ObjectSearch-v0`` and ``DSG/MovedObjectSearch-v0``.

## Description

After the walkthrough and the relocation event of :class:`~dsg_env.envs.DynamicSceneEnv`, the agent
is given a target *category* (``obs["goal"]`` indexes ``env.categories``) and must find any instance
of it. ``ObjectSearch`` draws the category among the pickupable object types present in the room;
``MovedObjectSearch`` draws it among the types of the objects that were just relocated (preferring
types with a single instance in the room, so that the old location is a wrong answer).

## Action Space / Observation Space

Those of :class:`~dsg_env.envs.DynamicSceneEnv` (``Discrete(6)``, ``Dict`` with RGB-D, pose, goal
and the padded scene graph), plus ``goal_path`` (``path_cue=True``, the default; columns
:data:`GOAL_PATH_COLUMNS`): the shortest path on the room's static navigation grid (the one the
planner uses; furniture does not move) to a position within ``success_distance`` of a live node of
the goal label *in the graph the agent sees* (never the simulator's objects): its length, the
bearing of its next step from the agent's heading (at its end: of the node's box), whether there is
one, and whether the last action failed (a blocked ``MoveAhead``). Without a graph
(``graph_source="none"``) only the last column is set; with a stale or noisy graph the path leads
where the graph says. With ``explore_cue=True`` (``MovedObjectSearch``'s default) also
``explore_path`` (columns :data:`EXPLORE_PATH_COLUMNS`): the same kind of path to the nearest
exploration viewpoint the agent has not yet stood near this episode (the planner's farthest-point
cover of the grid, :meth:`~dsg_env.envs.NavGrid.cover`; all unvisited again once every one was).
With ``fresh_cue=True`` (``MovedObjectSearch``'s default) also ``graph_fresh`` (``[1]``): 1 when the
graph already holds the frame of this observation (the env updated it from the agent's frame at this
step, every ``graph_every``-th one, or at the reset), 0 otherwise.

## Rewards

The defaults are the training recipe (``dsg agents train`` uses them as they are): ``success_reward``
(2.5) when ``Stop`` succeeds, ``-failed_stop_penalty`` (1.0) when it fails, and each step
``shaping_scale * (phi_now - phi_prev) - step_penalty`` (``reward_shaping=True``) with the potential
``phi = -(d + heading_shaping * (1 - cos a) / 2)``: ``d`` the geodesic distance (m, 8-connected
reachable grid) from the agent's nearest grid node to the nearest node within ``success_distance``
of a target instance, ``a`` the angle between the agent's heading and the next step of its
4-connected shortest path there (at a success position: the direction to the target). A
potential-based term (Ng et al. 1999), so the optimal policy does not change (undiscounted: the
env does not know the agent's gamma; a loop back to the same state sums to 0); ``-failed_action_penalty`` (0.05) when an action changes nothing (the simulator
reports it failed: a blocked ``MoveAhead``, ``LookUp``/``LookDown`` at the pitch limit). ``reward_shaping=False, failed_stop_penalty=0, success_reward=1`` is the sparse
RoboTHOR reward. With ``explore_shaping > 0`` (``MovedObjectSearch``: 1.0) a shaped step taken while the
agent's ``goal_path`` showed no goal node also earns ``explore_shaping`` times the same kind of progress down ``explore_path`` (the gain of
``-(d + heading_shaping * (1 - cos a) / 2)`` in the distance field the agent saw before the step, so
reaching a viewpoint and being given the next one costs nothing). Why these values: ``benchmarks/agents_learning.py --returns`` prints the mean return
of scripted policies under the old and the new reward, and ``ObjectSearchEnv`` says what each
value did in training (they stop the collapse to "Stop at step 1", not yet a policy that succeeds).

## Termination

``Stop`` terminates (with ``failed_stop_ends=False``, a training option, only a successful one
does; a failed one costs the penalty and the episode goes on). It is a success (RoboTHOR's rule) when an instance of the target category is
visible in the final frame (``SimObject.visible``: on screen, within the visibility distance) and
within ``success_distance`` (1.0 m) of the agent, measured horizontally from the agent's position
to the instance's box footprint. ``max_steps`` (500) truncates. ``info`` then has ``success``,
``spl`` = S * l / max(l, p) (Anderson et al. 2018) with ``l`` the shortest path from the start to a
success position (8-connected reachable grid, no corner cutting) and ``p`` the distance the agent
moved, and ``shortest_path_length``.

## Registered Configurations

``DSG/ObjectSearch-v0`` (any room kind), ``DSG/ObjectSearch-{Kitchen,LivingRoom,Bedroom,Bathroom}-v0``,
and the same for ``DSG/MovedObjectSearch``. The graph source is a ``make`` keyword:
``gymnasium.make("DSG/ObjectSearch-v0", graph_source="oracle")``.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np
from gymnasium import spaces

from dsg_env.envs.dynamic_scene import DynamicSceneEnv, EnvConfig
from dsg_env.envs.navigation import box_distance_xy
from dsg_env.geometry import yaw_pitch_pose
from dsg_env.graph.state import NodeState

__all__ = ["EXPLORE_PATH_COLUMNS", "GOAL_PATH_COLUMNS", "PATH_CUE_RANGE", "MovedObjectSearchEnv", "ObjectSearchEnv",
           "path_direction", "spl"]

#: columns of ``obs["goal_path"]`` (``path_cue=True``).
GOAL_PATH_COLUMNS = ("distance", "bearing_cos", "bearing_sin", "present", "last_action_failed")
#: distance (m) at which ``obs["goal_path"]``'s distance column saturates at 1.
PATH_CUE_RANGE = 10.0
#: columns of ``obs["explore_path"]`` (``explore_cue=True``).
EXPLORE_PATH_COLUMNS = ("distance", "bearing_cos", "bearing_sin", "present")


def path_direction(nav, dist: np.ndarray, xy: np.ndarray, boxes=()) -> np.ndarray | None:
    """World ``[2]`` unit direction of the next step down the distance field ``dist`` (of the grid
    ``nav``, 4-connected: headings in multiples of 90 degrees keep an agent on the grid) from ``xy``; at a goal node (``dist`` 0) the direction to the nearest
    box centre of ``boxes`` (what the agent must face to see it); None when no goal is reachable."""
    k = nav.nearest(xy)
    if not np.isfinite(dist[k]):
        return None
    if dist[k] > 1e-9:
        nb = nav.neighbors4[k]
        m = nb[int(np.argmin(dist[nb]))] if nb else k  # every 4-neighbour is one grid step away
        v = nav.xy[m] - np.asarray(xy, np.float64)[:2]
    elif len(boxes):
        c = np.array([b.center[:2] for b in boxes], np.float64)
        v = c[int(np.argmin(np.linalg.norm(c - xy, axis=1)))] - np.asarray(xy, np.float64)[:2]
    else:
        return None
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else None


def spl(success: bool, shortest: float, taken: float) -> float:
    """Success weighted by path length for one episode: ``S * l / max(l, p)``."""
    if not success:
        return 0.0
    if shortest <= 0:
        return 1.0
    return float(shortest / max(shortest, taken))


#: Goal-node sets kept per env (rendering the candidate views is ~0.1 s of a reset; a training run resets the
#: same layouts again and again).
GOAL_CACHE_SIZE = 64
#: Candidate-view verdicts kept per env (:class:`_ViewKeys`; 16-byte keys, a bool each). Measured reason: the
#: whole-room goal key above misses on almost every training reset (the relocation moves objects anew each
#: episode), and the candidate views were ~0.08 s of a ~0.28 s oracle reset; most views see none of the moved
#: objects, so their verdicts repeat across episodes of a layout (benchmarks/env_throughput.py --train-mix).
VIEW_CACHE_SIZE = 200_000
#: metres of slack of the view-frustum test (float32 vertices and rays; only makes the test keep more objects).
_FRUSTUM_SLACK = 1e-3


class _ViewKeys:
    """Keys of the candidate views of one goal-node search. Whether a render from camera ``T``
    shows instance ``i`` depends only on the objects that a pixel ray through ``i``'s box can meet
    before it reaches the box: those whose box is not wholly outside the pyramid of rays through
    ``i``'s box (its bounding rectangle in the image, clipped to the image) or wholly farther
    (planar depth) than ``i``'s box. A key is the pose, ``i``, the renderer's settings and the
    id, pose and box of ``i`` and of each such object. An object's mesh lies in its box (the
    built-in simulator's boxes are its mesh bounds) and is fixed per layout and object id, so (id,
    pose, box) fix its triangles. Built-in simulator only (``goal_view_cache``)."""

    def __init__(self, env, objects):
        sim = env.sim
        f = sim.frame()
        K, (H, W) = f.K, f.depth.shape[:2]
        # half-widths of the image in units of planar depth, to the image border (not the pixel centres)
        self.tx = max(K[0, 2], W - K[0, 2]) / K[0, 0]
        self.ty = max(K[1, 2], H - K[1, 2]) / K[1, 1]
        self.corners = np.array([o.aabb.corners() for o in objects], np.float64).reshape(-1, 8, 3)
        self.index = {int(o.instance_id): k for k, o in enumerate(objects)}
        self.sigs = [np.concatenate([[o.instance_id, o.yaw_deg], o.position, o.aabb.min, o.aabb.max])
                     .astype(np.float64).tobytes() + o.object_id.encode() + b"\0" for o in objects]
        self.base = repr((env.scene_name, repr(sim.config), K.tolist(), (H, W))).encode()

    def relevant(self, T: np.ndarray, instance_id: int) -> np.ndarray:
        """Indices of the objects a ray of camera ``T`` through the box of ``instance_id`` can meet
        before that box (the box's own index among them)."""
        T = np.asarray(T, np.float64)
        pc = (self.corners - T[:3, 3]) @ T[:3, :3]  # camera frame (OpenCV: x right, y down, z forward)
        e = _FRUSTUM_SLACK
        u0, u1, v0, v1, zmax = -self.tx, self.tx, -self.ty, self.ty, np.inf
        tc = pc[self.index[int(instance_id)]]
        if (tc[:, 2] > e).all():  # wholly in front: the rays through it span its projected rectangle
            u, v = tc[:, 0] / tc[:, 2], tc[:, 1] / tc[:, 2]
            u0, u1 = max(u0, float(u.min())), min(u1, float(u.max()))
            v0, v1 = max(v0, float(v.min())), min(v1, float(v.max()))
            zmax = float(tc[:, 2].max())
        x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
        out = ((x - u1 * z > e).all(1) | (u0 * z - x > e).all(1) | (y - v1 * z > e).all(1)
               | (v0 * z - y > e).all(1) | (z < -e).all(1) | (z > zmax + e).all(1))
        return np.flatnonzero(~out)

    def key(self, T: np.ndarray, instance_id: int) -> bytes:
        h = hashlib.blake2b(self.base, digest_size=16)
        h.update(np.asarray(T, np.float64).tobytes())
        h.update(int(instance_id).to_bytes(8, "little", signed=True))
        h.update(self.sigs[self.index[int(instance_id)]])
        for i in self.relevant(T, instance_id):
            h.update(self.sigs[i])
        return h.digest()


class ObjectSearchEnv(DynamicSceneEnv):
    """Find any instance of a target category (see the module docstring).

    Args:
        config: :class:`~dsg_env.envs.EnvConfig`; keyword arguments override its fields.
        render_mode: None or ``"rgb_array"``.
        success_distance: the RoboTHOR success radius (m).
        success_reward: reward of a successful ``Stop``. 2.5 (Habitat's ObjectNav value), not 1: with
            1 a success was worth less than the progress term of a 3 m walk.
        failed_stop_penalty: subtracted when ``Stop`` fails. Measured reason: with 0 (the old
            default) PPO collapsed to "Stop at step 1" (success 0.0 after 4k and 8k steps): over 10
            episodes ``Stop`` at once returned +0.09 (it starts within reach 10% of the time), more
            than the uniform policy PPO starts from (-0.08). With 1.0 (and ``failed_stop_ends=False``
            in training) PPO no longer stops at once, but by 25k steps it had learnt never to stop
            (Stop probability 0.000, LookDown 0.50: a no-op at the pitch limit); a 100k run did not
            fit the session (13 env steps/s at load 13). Training envs use 0.1
            (``agents.ppo.TRAIN_FAILED_STOP_PENALTY``, measured there).
        failed_stop_ends: a failed ``Stop`` terminates (the RoboTHOR rule, the default: evaluate with
            it). ``agents.ppo.train`` sets False. Measured reason: PPO starts uniform, so it stops
            after ~6 steps (1/6 of the actions); an episode is then ~5 steps and a reset (~1.5 s:
            room, relocation, the goal's success positions) cost more than the steps, 3 env
            steps/s in the first rollout of a 100k run (2 workers, load 8); with False, 13-19 steps/s
            on the same loaded machine, an episode runs until success or ``max_steps``.
        reward_shaping: add the geodesic-progress term and the step penalty (on by default: the
            sparse reward alone taught PPO nothing in 8k steps).
        failed_action_penalty: subtracted when a non-Stop action fails (``info["last_action_success"]``
            False: the pose did not change). Measured reason: the 25k-step PPO policy without it spent
            half its actions on ``LookDown`` at the pitch limit (a no-op the reward did not tell
            apart from a turn); the run with it and the goal summary: see README "Train an agent".
        shaping_scale: weight of the progress term (per metre).
        step_penalty: subtracted each step when shaping.
        heading_shaping: weight of the heading term of the shaping potential (0: position only).
            Measured reason: with the position alone a turn toward the goal earned nothing until the
            next ``MoveAhead``; the 30k-step PPO policy was a biased random walk (MoveAhead 0.27,
            RotateLeft 0.30, RotateRight 0.32 along its own trajectories). 0.5: turning from facing
            away to facing the path is worth 0.5, two grid steps of progress (see README "Train an
            agent" for the run with it).
        path_cue: add ``obs["goal_path"]`` (see Observation Space). Measured reason: a scripted
            policy on the goal summary alone (turn toward the nearest goal node's bearing, MoveAhead,
            Stop within 0.9 m and 20 degrees) succeeded in 6 of 12 episodes (seeds 500-511, 150
            steps); 5 of the 6 failures pushed into furniture 130-145 times (the straight-line
            bearing leads into it). The same policy on the cue (turn toward its bearing, MoveAhead,
            Stop at its end): 11 of 12, SPL 0.79, no blocked moves.
        goal_view_cache: keep the verdict of each candidate view of the success positions, keyed by
            the pose and the objects in its view (:class:`_ViewKeys`), and cast only the pixels of a
            view that can show the instance (``BuiltinSimulator.instance_in_view``); the same goal
            nodes as without it, built-in simulator only. Measured reason: see :data:`VIEW_CACHE_SIZE`.
        explore_cue: add ``obs["explore_path"]`` (see Observation Space), the path to the nearest
            unvisited exploration viewpoint; False here, True for ``MovedObjectSearch`` (why: there).
        explore_spacing: the viewpoints cover the grid at this radius (m; the planner's 1.5).
        explore_visit_radius: a viewpoint counts as visited once the agent stands within this
            distance (m) of it.
        explore_shaping: weight of the progress down ``explore_path`` while ``goal_path`` shows no
            goal node (see Rewards; needs
            ``explore_cue``); 0 here, 1.0 for ``MovedObjectSearch``. Measured reason: the true-distance
            shaping leads to where the target is, which a graph that has not yet seen the move cannot
            show, and exploring gets no credit within PPO's 0.95 discount (a target found 100 steps
            later is worth 2.5 * 0.95^100). Mean discounted (0.95) return on ``noisy-oracle`` (seeds
            300-329, the training envs' 150 steps and 0.1 failed-Stop penalty) of a scripted policy that
            follows ``goal_path``, else ``explore_path``: +0.02 with 0, +1.12 with 1.0; of ``goal_path`` alone (turning in place without a goal) +0.09 either way;
            random -0.62 / -0.56 (``benchmarks/agents_learning.py --moved-cues --cue-episodes 30``). Paid at
            every step (0.25) instead, PPO stopped less (held-out success on seeds 20000-20019:
            oracle 0.35, noisy-oracle 0.05, against 0.90 / 0.20 with this default); without the term
            (``graph_fresh`` kept) it never stopped (0.05 / 0.00 stale / 0.00 oracle). Not enough: the
            default's policy is gamed by looking up while exploring (README "Train an agent").
        fresh_cue: add ``obs["graph_fresh"]`` (see Observation Space); False here, True for
            ``MovedObjectSearch``. Measured reason: at the end of ``goal_path`` the old place of a
            moved object that the graph has not yet updated and the object itself read the same, so
            the best memoryless policy there stops at random: PPO's 50k-step policy (``noisy-oracle``,
            ``explore_shaping`` 1.0 paid only without a goal node) had P(Stop) 0.07-0.22 there (seeds 300-305) and its deterministic
            policy never stopped (periodic evaluation 0 of 5, 500 steps). 7 of the 33 Stops of the
            scripted cue follower on seeds 300-339 were at an old place before the graph update that
            removes it; stopping only on a fresh graph: success 0.55 against 0.50 (stale 0.30 both).
    """

    has_goal = True  # node_feats' goal column marks the target category's nodes

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, *,
                 success_distance: float = 1.0, success_reward: float = 2.5, failed_stop_penalty: float = 1.0,
                 failed_stop_ends: bool = True, reward_shaping: bool = True, shaping_scale: float = 1.0,
                 step_penalty: float = 0.01, failed_action_penalty: float = 0.05, heading_shaping: float = 0.5,
                 path_cue: bool = True, goal_view_cache: bool = True, explore_cue: bool = False,
                 explore_spacing: float = 1.5, explore_visit_radius: float = 0.5, explore_shaping: float = 0.0, fresh_cue: bool = False,
                 **overrides):
        super().__init__(config, render_mode=render_mode, **overrides)
        if heading_shaping < 0:
            raise ValueError(f"heading_shaping must be >= 0, got {heading_shaping}")
        self.heading_shaping = float(heading_shaping)
        self.path_cue = bool(path_cue)
        if self.path_cue:
            self.observation_space = spaces.Dict({**self.observation_space.spaces, "goal_path": spaces.Box(
                np.array([0, -1, -1, 0, 0], np.float32), np.ones(len(GOAL_PATH_COLUMNS), np.float32), dtype=np.float32)})
        self.explore_cue = bool(explore_cue)
        if explore_spacing <= 0 or explore_visit_radius < 0:
            raise ValueError(f"explore_spacing must be > 0 and explore_visit_radius >= 0, got {explore_spacing}, "
                             f"{explore_visit_radius}")
        self.explore_spacing, self.explore_visit_radius = float(explore_spacing), float(explore_visit_radius)
        if explore_shaping < 0 or (explore_shaping > 0 and not self.explore_cue):
            raise ValueError(f"explore_shaping must be >= 0 and needs explore_cue=True, got {explore_shaping}")
        self.explore_shaping = float(explore_shaping)
        self.fresh_cue = bool(fresh_cue)
        if self.fresh_cue:
            self.observation_space = spaces.Dict({**self.observation_space.spaces, "graph_fresh": spaces.Box(
                0.0, 1.0, (1,), np.float32)})
        self._graph_step = -1  # step_count when the env last updated the graph from an agent frame
        if self.explore_cue:
            self.observation_space = spaces.Dict({**self.observation_space.spaces, "explore_path": spaces.Box(
                np.array([0, -1, -1, 0], np.float32), np.ones(len(EXPLORE_PATH_COLUMNS), np.float32),
                dtype=np.float32)})
        self._views: np.ndarray | None = None  # this episode's exploration viewpoints (grid nodes)
        self._unvisited: np.ndarray | None = None
        self._explore_dist: np.ndarray | None = None
        self._explore_phi = float("nan")  # the explore potential where the agent last saw explore_path
        self._goal_present = False  # obs["goal_path"]'s present column as the agent last saw it
        self._cue_key: tuple | None = None
        self._cue_dist: np.ndarray | None = None
        self._cue_boxes: list = []
        self._cue_graph: tuple | None = None  # (graph, goal) the cue last read (held: no id reuse)
        if success_distance <= 0:
            raise ValueError(f"success_distance must be positive, got {success_distance}")
        self.success_distance = float(success_distance)
        self.success_reward = float(success_reward)
        if failed_stop_penalty < 0:
            raise ValueError(f"failed_stop_penalty must be >= 0, got {failed_stop_penalty}")
        self.failed_stop_penalty = float(failed_stop_penalty)
        self.failed_stop_ends = bool(failed_stop_ends)
        self.reward_shaping = bool(reward_shaping)
        self.shaping_scale = float(shaping_scale)
        self.step_penalty = float(step_penalty)
        if failed_action_penalty < 0:
            raise ValueError(f"failed_action_penalty must be >= 0, got {failed_action_penalty}")
        self.failed_action_penalty = float(failed_action_penalty)
        self._goal_cache: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self.goal_view_cache = bool(goal_view_cache) and self.config.simulator == "builtin"
        self._view_cache: OrderedDict[bytes, bool] = OrderedDict()

    # -- goal --------------------------------------------------------------------------------
    def _candidate_categories(self, objects=None) -> list[str]:
        """Target categories to draw from (pickupable types present), sorted; ``objects``: ``sim.objects()``."""
        objs = self.sim.objects() if objects is None else objects
        return sorted({o.object_type for o in objs if not o.structural and o.pickupable})

    def target_objects(self, objects=None):
        """Ground-truth instances of the goal category now (``objects``: ``sim.objects()`` of now, if at hand)."""
        objs = self.sim.objects() if objects is None else objects
        return [o for o in objs if not o.structural and o.object_type == self.goal_category]

    def _goal_nodes(self, category: str, objects=None) -> np.ndarray:
        """Grid nodes from which an instance of ``category`` satisfies the success rule.

        A node within ``success_distance`` of an instance's box counts when a camera there, turned
        to the instance (nearest 30-degree heading and pitch), sees it: at least one pixel of its
        instance id and within the simulator's visibility distance (objects inside low shelves,
        basins or behind furniture are not seen from everywhere). ``objects``: ``sim.objects()`` of
        now, when the caller has it.
        """
        sim = self.sim
        objs = list(sim.objects()) if objects is None else list(objects)
        key = self._goal_key(category, objs)
        if key in self._goal_cache:  # the same room in the same state (a reset of a layout seen before)
            self._goal_cache.move_to_end(key)
            return self._goal_cache[key].copy()
        z = sim.config.agent_height + sim.config.camera_height
        vis = sim.config.visibility_distance
        views = _ViewKeys(self, objs) if self.goal_view_cache else None
        ok = set()
        for o in objs:
            if o.structural or o.object_type != category:
                continue
            c = o.aabb.center
            reach = 0.5 * float(np.max(o.aabb.size)) + vis
            for k in self.nav.nodes_near_boxes([o.aabb], self.success_distance):
                if int(k) in ok:
                    continue
                xy = self.nav.xy[k]
                dxy = c[:2] - xy
                if float(np.linalg.norm(np.append(dxy, c[2] - z))) > reach:
                    continue
                yaw = round(float(np.rad2deg(np.arctan2(dxy[1], dxy[0]))) / 30.0) * 30.0
                pitch = float(np.clip(round(np.rad2deg(np.arctan2(z - c[2], max(np.linalg.norm(dxy), 1e-3))) / 30.0)
                                      * 30.0, sim.config.min_horizon, sim.config.max_horizon))
                T = yaw_pitch_pose([xy[0], xy[1], z], yaw, pitch)
                vkey = views.key(T, o.instance_id) if views is not None else None
                seen = self._view_cache.get(vkey) if vkey is not None else None
                if seen is None:
                    seen = (sim.instance_in_view(T, o.instance_id, o.aabb) if views is not None  # the same verdict
                            else bool(np.any(sim.render_pose(T, want_rgb=False).instance == o.instance_id)))
                    if vkey is not None:
                        self._view_cache[vkey] = seen
                        while len(self._view_cache) > VIEW_CACHE_SIZE:
                            self._view_cache.popitem(last=False)
                else:
                    self._view_cache.move_to_end(vkey)
                if seen:
                    ok.add(int(k))
        out = np.array(sorted(ok), dtype=np.int64)
        self._goal_cache[key] = out
        while len(self._goal_cache) > GOAL_CACHE_SIZE:
            self._goal_cache.popitem(last=False)
        return out.copy()

    def _goal_key(self, category: str, objects) -> bytes:
        """Everything the goal nodes depend on: the room, every object's box (occluders too), the grid, the rule."""
        h = hashlib.blake2b(digest_size=16)
        h.update(repr((self.scene_name, category, self.success_distance, repr(self.sim.config))).encode())
        h.update(np.ascontiguousarray(self.nav.xy, dtype=np.float64).tobytes())
        for o in sorted(objects, key=lambda o: o.object_id):
            h.update(f"{o.object_id}\0{o.instance_id}\0".encode())
            h.update(np.concatenate([o.aabb.min, o.aabb.max]).astype(np.float64).tobytes())
        return h.digest()

    def _task_reset(self) -> None:
        # draw categories in a random order until one can be seen from a success position
        # (only categories the goal space has: an AI2-THOR scene may hold types the catalogue lacks)
        objs = self.sim.objects()  # ~2 ms a call; nothing below changes the scene or the frame
        order = [c for c in self._candidate_categories(objs) if c in self.categories]
        order = [order[i] for i in self.np_random.permutation(len(order))]
        rest = sorted({o.object_type for o in objs if not o.structural and o.object_type
                       in self.categories} - set(order))
        order += [rest[i] for i in self.np_random.permutation(len(rest))]  # fallback: any category
        for cat_name in order:
            goals = self._goal_nodes(cat_name, objs)
            if len(goals):
                break
        else:
            raise RuntimeError(f"{self.scene_name}: no object can be seen within {self.success_distance} m "
                               "of a reachable position")
        self.goal_index = self.categories.index(cat_name)
        self.goal_nodes = goals
        self._dist = self.nav.distances_to(goals, diagonal=True)
        self._dist4 = self.nav.distances_to(goals, diagonal=False)
        self._target_boxes = [o.aabb for o in self.target_objects(objs)]  # once, not per step
        self.shortest_path_length = float(self._dist[self.nav.nearest(self.sim.agent_xy)])
        self._phi_prev = self.potential()
        self.success = False
        self._cue_key = self._cue_graph = None
        if self.explore_cue:
            self._views = np.array(self.nav.cover(self.explore_spacing, self.nav.nearest(self.sim.agent_xy)), np.int64)
            self._unvisited = self._views.copy()
            self._explore_dist = None

    def _update_distances(self) -> None:
        objs = self.sim.objects()
        self.goal_nodes = self._goal_nodes(self.goal_category, objs)
        self._dist = self.nav.distances_to(self.goal_nodes, diagonal=True)
        self._dist4 = self.nav.distances_to(self.goal_nodes, diagonal=False)
        self._target_boxes = [o.aabb for o in self.target_objects(objs)]

    def _on_event(self, relocations) -> None:
        self._update_distances()  # the target may have moved; l stays the one of the start

    def distance_to_goal(self) -> float:
        """Geodesic distance (m) from the agent's nearest grid node to a success position."""
        return float(self._dist[self.nav.nearest(self.sim.agent_xy)])

    def heading_error(self) -> float:
        """``(1 - cos a) / 2`` in [0, 1] for the angle ``a`` between the agent's heading and the next step
        of its shortest 4-connected path to a success position (at one: the direction to the nearest target
        instance); 0 where no success position is reachable."""
        return self._heading_error_along(self._dist4, self._target_boxes)

    def _heading_error_along(self, dist: np.ndarray, boxes=()) -> float:
        """``(1 - cos a) / 2`` for the next step of the path down the distance field ``dist`` (4-connected
        grid, :func:`path_direction`); 0 where it has none."""
        v = path_direction(self.nav, dist, self.sim.agent_xy, boxes)
        if v is None:
            return 0.0
        yaw = np.deg2rad(self.sim.agent_yaw)
        return 0.5 * (1.0 - float(v[0] * np.cos(yaw) + v[1] * np.sin(yaw)))

    def potential(self) -> float:
        """The shaping potential ``-(d + heading_shaping * heading_error)`` (Ng et al. 1999): ``d`` the
        geodesic distance to a success position (:meth:`distance_to_goal`); nan where none is reachable
        (a step from or to such a state gets no shaping)."""
        d = self.distance_to_goal()
        if not np.isfinite(d):
            return float("nan")
        return -(d + self.heading_shaping * self.heading_error())

    def _path_cue(self) -> np.ndarray:
        """``obs["goal_path"]`` (:data:`GOAL_PATH_COLUMNS`): the shortest path on the room's static grid
        ``nav`` to a node within ``success_distance`` of a live (not ``missing``) node of the goal
        label in the graph the agent sees: its length / :data:`PATH_CUE_RANGE` (clipped to 1), the
        bearing (cos, sin, from the heading) of its next step (at its end: of the nearest such
        node's box centre), 1 when there is such a path; and 1 when the last action failed. Reads
        the graph, never the simulator's objects: without a graph (``graph_source="none"``) only
        the last column is set."""
        out = np.zeros(len(GOAL_PATH_COLUMNS), np.float32)
        out[4] = 0.0 if self.last_action_success else 1.0
        seen = (self._graph, self.goal_category)
        # the same graph object as last step (a source that never edits its graph in place): same goal
        # cells, skip reading the graph (its nodes and box distances were ~0.6 ms of an oracle step)
        if not (self.source.fresh_graphs and self._cue_graph is not None and self._cue_graph[0] is seen[0]
                and self._cue_graph[1] == seen[1]):
            boxes = [n.box for n in self._graph.nodes(label=self.goal_category)
                     if n.state != NodeState.MISSING and n.box is not None]
            cells = self.nav.nodes_near_boxes(boxes, self.success_distance) if boxes else np.zeros(0, np.int64)
            key = (id(self.nav), cells.tobytes())
            if key != self._cue_key:  # the graph's goal nodes change only on a graph update (graph_every)
                self._cue_key, self._cue_boxes = key, boxes
                self._cue_dist = self.nav.distances_to(cells, diagonal=False)
            self._cue_graph = seen
        self._path_columns(out, self._cue_dist, self._cue_boxes)
        self._goal_present = bool(out[3] > 0)
        return out

    def _path_columns(self, out: np.ndarray, dist: np.ndarray, boxes=()) -> None:
        """Fill ``out[:4]`` for the path down ``dist`` from the agent: its length / :data:`PATH_CUE_RANGE`
        (clipped to 1), the bearing (cos, sin, from the heading) of its next step (:func:`path_direction`),
        1; left as they are where no goal of ``dist`` is reachable."""
        xy = self.sim.agent_xy
        v = path_direction(self.nav, dist, xy, boxes)
        if v is None:
            return
        yaw = np.deg2rad(self.sim.agent_yaw)
        c, s = np.cos(yaw), np.sin(yaw)
        out[0] = min(float(dist[self.nav.nearest(xy)]) / PATH_CUE_RANGE, 1.0)
        out[1], out[2] = v[0] * c + v[1] * s, -v[0] * s + v[1] * c
        out[3] = 1.0

    def _field_potential(self, dist: np.ndarray) -> float:
        """``-(d + heading_shaping * (1 - cos a) / 2)`` for the path down the distance field ``dist``
        (4-connected grid) from the agent: ``d`` its length (m), ``a`` the angle from the heading to its
        next step (:func:`path_direction`); nan where no goal of ``dist`` is reachable."""
        d = float(dist[self.nav.nearest(self.sim.agent_xy)])
        if not np.isfinite(d):
            return float("nan")
        return -(d + self.heading_shaping * self._heading_error_along(dist))

    def _explore_cue(self) -> np.ndarray:
        """``obs["explore_path"]`` (:data:`EXPLORE_PATH_COLUMNS`): the shortest 4-connected path on the
        static grid to the nearest exploration viewpoint not yet visited (the agent stood within
        ``explore_visit_radius`` of it; once all were, all are unvisited again): its length /
        :data:`PATH_CUE_RANGE` (clipped to 1), the bearing (cos, sin, from the heading) of its next
        step, 1 when there is such a path."""
        out = np.zeros(len(EXPLORE_PATH_COLUMNS), np.float32)
        xy = self.sim.agent_xy
        near = np.linalg.norm(self.nav.xy[self._unvisited] - np.asarray(xy, np.float64)[:2], axis=1) \
            <= self.explore_visit_radius + 1e-9
        if near.any():
            self._unvisited = self._unvisited[~near]
            if not len(self._unvisited):  # start over, as the planner does (but not where it stands)
                here = np.linalg.norm(self.nav.xy[self._views] - np.asarray(xy, np.float64)[:2], axis=1) \
                    <= self.explore_visit_radius + 1e-9
                self._unvisited = self._views[~here] if not here.all() else self._views.copy()
            self._explore_dist = None
        if self._explore_dist is None:
            self._explore_dist = self.nav.distances_to(self._unvisited, diagonal=False)
        self._explore_phi = self._field_potential(self._explore_dist)
        self._path_columns(out, self._explore_dist)
        return out

    def _set_graph(self, graph) -> None:
        self._graph_step = self.step_count  # the env calls this right after the source observed a frame
        super()._set_graph(graph)

    def _obs(self) -> dict:
        obs = super()._obs()
        if self.fresh_cue:  # 1: the graph already holds this observation's frame
            obs["graph_fresh"] = np.array([float(self._graph_step == self.step_count)], np.float32)
        if self.path_cue:
            obs["goal_path"] = self._path_cue()
        if self.explore_cue:
            obs["explore_path"] = self._explore_cue()
        return obs

    def is_success(self) -> bool:
        """The RoboTHOR rule in the current state (see the module docstring)."""
        a = self.sim.agent_xy
        return any(o.visible and float(box_distance_xy(a, o.aabb)) <= self.success_distance + 1e-9
                   for o in self.target_objects())

    def _task_step(self, action_name: str) -> tuple[float, bool, dict]:
        reward = 0.0
        d = self.distance_to_goal()
        phi = self.potential()
        if self.reward_shaping:  # F = phi(s') - phi(s): potential-based (Ng et al. 1999), undiscounted
            gain = phi - self._phi_prev
            reward += self.shaping_scale * (gain if np.isfinite(gain) else 0.0) - self.step_penalty
        self._phi_prev = phi
        if action_name != "Stop" and not self.last_action_success:
            reward -= self.failed_action_penalty
        if self.reward_shaping and self.explore_shaping and self._explore_dist is not None and not self._goal_present:
            # the agent saw no goal node: its progress down the explore_path it saw (that step's field)
            gain = self._field_potential(self._explore_dist) - self._explore_phi
            reward += self.explore_shaping * (gain if np.isfinite(gain) else 0.0)
        terminated = False
        if action_name == "Stop":
            self.success = self.is_success()
            terminated = self._stop_ends_episode()
            reward += self.success_reward if self.success else -self.failed_stop_penalty
        info = {"success": bool(self.success), "spl": spl(self.success, self.shortest_path_length, self.path_length),
                "shortest_path_length": self.shortest_path_length, "distance_to_goal": d,
                "goal_category": self.goal_category}
        return reward, terminated, info

    def _stop_ends_episode(self) -> bool:
        return bool(self.success or self.failed_stop_ends)

    def _info(self) -> dict:
        info = super()._info()
        if hasattr(self, "shortest_path_length"):
            info.update({"goal_category": self.goal_category, "shortest_path_length": self.shortest_path_length,
                         "success": bool(self.success),
                         "spl": spl(self.success, self.shortest_path_length, self.path_length)})
        return info


class MovedObjectSearchEnv(ObjectSearchEnv):
    """Find a category whose instance was just relocated (see the module docstring).

    ``explore_cue`` is on by default here (:class:`ObjectSearchEnv` documents it). Reason: a live
    (``dsg``, ``noisy-oracle``) graph first shows the target where it was; once the agent sees that
    place empty, the node goes ``missing`` and ``goal_path`` has no path until a frame shows the new
    place, so a memoryless policy needs somewhere to go. PPO on ``noisy-oracle`` without it learnt
    nothing in 100k steps (periodic success 0/5 at 25k-100k; README "Train an agent").
    ``explore_shaping`` (default 1.0 with the cue) and ``fresh_cue`` (True) are on for the same
    reason (:class:`ObjectSearchEnv` documents the measurements).
    """

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, *, explore_cue: bool = True,
                 explore_shaping: float | None = None, fresh_cue: bool = True, **kwargs):
        if explore_shaping is None:
            explore_shaping = 1.0 if explore_cue else 0.0
        super().__init__(config, render_mode=render_mode, explore_cue=explore_cue, explore_shaping=explore_shaping,
                         fresh_cue=fresh_cue, **kwargs)

    def _candidate_categories(self, objects=None) -> list[str]:
        objs = [o for o in (self.sim.objects() if objects is None else objects) if not o.structural]
        moved = sorted({o.object_type for o in objs if o.object_id in set(self.moved_ids)})
        counts = {t: sum(o.object_type == t for o in objs) for t in moved}
        unique = [t for t in moved if counts[t] == 1]
        return unique or moved
