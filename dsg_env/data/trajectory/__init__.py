"""Camera trajectories for Dyn-THOR: a tour of the room that looks at every target, then keyframes.

The planner sees the room through its reachable agent positions (a grid, AI2-THOR's
``GetReachablePositions``) and one open3d ``RaycastingScene`` per scene state (stage 1 = original
layout, stage 2 = after relocation). Targets are point sets sampled on object surfaces:

- ``place``: a relocated object's old place (its points in stage 1) or new place (stage 2). Its
  points must be unoccluded in **both** states, so the same view sees the object in the stage
  where it is there and the empty spot in the other one; it needs ``need`` keyframes.
- ``receptacle``: a furniture receptacle (stage 1), needs one keyframe.
- ``object``: any other small object (stage 1), covered when the budget allows.

Steps:

1. **Visibility from the grid**: for every reachable position whose horizontal distance to a
   target's centre is within ``view_distance``, one ray per target point tells whether the point
   is unoccluded from the camera (ray-cast hit distance >= point distance - tolerance).
2. **Candidate visits**: per target, the ``candidates_per_target`` positions with the best score
   (unoccluded fraction times a preference for ``ideal_distance``); a visit looks at the target's
   centre (yaw, and the pitch that centres it: look-down views of table tops and shelves) and
   sweeps ``frames_per_visit`` keyframes over ``[-sweep_deg, +sweep_deg]`` of yaw.
3. **Greedy cover**: a frame covers a target when at least ``min_point_fraction`` of the target's
   points are unoccluded and inside the image and they span at least ``min_extent_px`` pixels.
   Visits are picked greedily by the weighted number of still-needed target keyframes they cover,
   until every target is covered or the visit budget (``keyframes`` minus ``min_transit_fraction``
   of them) is spent; while budget is left, further rounds (``cover_rounds``) ask for every
   target again, so the budget buys more, closer and more varied views.
4. **Tour**: nearest-neighbour order of the visits from the agent's start by grid path length
   (8-connected grid, no corner cutting) improved by 2-opt, connected by the shortest grid paths.
5. **Dense path and keyframes**: the agent walks each path heading along the motion (pitch
   ``transit_horizon``), turns in place in steps of at most ``rotate_step_deg`` towards each visit
   and back. Every visit frame is a keyframe; the remaining keyframes are spread evenly over the
   rest of the path by accumulated motion (metres + ``rotation_weight`` x radians), as a keyframe
   selector on a continuous recording would.
6. **Check**: the keyframes are ray-cast against every target; a place seen in fewer than
   ``need`` keyframes gets another visit (step 3 with a higher need) before the planner gives up
   and reports it in :attr:`Trajectory.unmet`.

Everything is deterministic (no randomness is needed; ties break by index).

The modules: :mod:`.records` (the planner's settings, its targets and what it returns),
:mod:`.planner` (:class:`TrajectoryPlanner`, the steps above).
"""

from dsg_env.data.trajectory.planner import TrajectoryPlanner
from dsg_env.data.trajectory.records import KeyPose, Trajectory, TrajectoryConfig, ViewTarget

__all__ = ["KeyPose", "Trajectory", "TrajectoryConfig", "TrajectoryPlanner", "ViewTarget"]
