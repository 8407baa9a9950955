"""Object relocation on built-in scenes: random (InitialRandomSpawn-like) and explicit moves,
removal and addition of objects.

A relocated object moves to a *different* receptacle its type allows (on a top surface or inside
an open shelf / cabinet / basin), with a random yaw, its bottom resting on the support plane, its
box not overlapping any other object's box, and (optionally) within reach of a position the agent
can stand at. All randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import numpy as np

from dsg_env.sim.base import Relocation, RelocationConfig
from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.builtin.rooms import Scene, SceneObject, find_resting_pose, place_small, surface_candidates

__all__ = ["add_object", "movable_objects", "relocate_object", "relocate_random", "remove_object",
           "support_below"]


def movable_objects(scene: Scene) -> list[SceneObject]:
    """Enabled pickupable small objects (the candidates for relocation)."""
    return [o for o in scene.objects if o.enabled and o.category == "small"
            and cat.SMALL.get(o.object_type) is not None and cat.SMALL[o.object_type].pickupable]


def _reachable_ok(pos, reachable_xy, dist) -> bool:
    if reachable_xy is None or dist is None or len(reachable_xy) == 0:
        return True
    d = np.linalg.norm(np.asarray(reachable_xy)[:, :2] - np.asarray(pos)[None, :2], axis=1)
    return bool(d.min() <= dist)


def relocate_object(scene: Scene, object_id: str, rng: np.random.Generator, receptacle_id: str | None = None,
                    config: RelocationConfig | None = None, reachable_xy: np.ndarray | None = None) -> Relocation | None:
    """Move one object to another allowed receptacle (or to ``receptacle_id``).

    Returns:
        The :class:`Relocation`, or None when no valid resting pose was found (the object stays).

    Raises:
        KeyError: unknown ``object_id`` / ``receptacle_id``.
        ValueError: the object is not movable, or its type may not go on ``receptacle_id``.
    """
    config = config or RelocationConfig()
    o = scene.get(object_id)
    if not o.enabled:
        raise ValueError(f"object {object_id} is disabled")
    if o not in movable_objects(scene):
        raise ValueError(f"object {object_id} ({o.object_type}) is not a movable (pickupable) object")
    if receptacle_id is not None:
        rec = scene.get(receptacle_id)
        if not cat.can_place(o.object_type, rec.object_type):
            raise ValueError(f"{o.object_type} cannot be placed on or in {rec.object_type} "
                             f"(allowed: {list(cat.SMALL[o.object_type].receptacles)})")
        cands = [s for s in surface_candidates(scene, o.object_type) if s[0].object_id == receptacle_id]
    else:
        cands = surface_candidates(scene, o.object_type, exclude_parent=o.parent)
    if not cands:
        return None
    area = np.array([max(1e-4, float(np.prod(s[3] - s[2]))) for s in cands]) ** 0.5
    p = area / area.sum()
    old_pos, old_yaw, old_center = o.pos.copy(), o.yaw, o.center()
    for _ in range(config.tries_per_object):
        s = cands[int(rng.choice(len(cands), p=p))]
        got = find_resting_pose(scene, o.mesh, s, rng, ignore={o.object_id})
        if got is None:
            continue
        pos, yaw = got
        if not _reachable_ok(pos, reachable_xy, config.reach_distance):
            continue
        frm = o.parent
        o.set_pose(pos, yaw)
        o.parent, o.parent_inside = s[0].object_id, bool(s[6])
        scene.version += 1
        return Relocation(o.object_id, o.object_type, frm, o.parent, old_center, o.center(), old_yaw, o.yaw,
                          o.parent_inside)
    o.set_pose(old_pos, old_yaw)
    return None


def relocate_random(scene: Scene, rng: np.random.Generator, n: int | None = None,
                    config: RelocationConfig | None = None, reachable_xy: np.ndarray | None = None,
                    exclude_ids=(), exclude_receptacle_types=()) -> list[Relocation]:
    """InitialRandomSpawn-like event: move ``n`` (default: uniform in [min, max]) movable objects.

    Each chosen object goes to a different receptacle than the one it was on. Objects for which no
    valid pose exists are skipped and another candidate is tried.

    Returns:
        The relocations performed (at most ``n``).
    """
    config = config or RelocationConfig()
    cands = [o for o in movable_objects(scene) if o.object_id not in set(exclude_ids)]
    if n is None:
        hi = min(config.max_objects, len(cands))
        lo = min(config.min_objects, hi)
        n = int(rng.integers(lo, hi + 1)) if hi > 0 else 0
    if n < 0:
        raise ValueError(f"number of objects to relocate must be >= 0, got {n}")
    order = [cands[i] for i in rng.permutation(len(cands))]
    out: list[Relocation] = []
    excluded_types = set(exclude_receptacle_types)
    for o in order:
        if len(out) >= n:
            break
        allowed = [s for s in surface_candidates(scene, o.object_type, exclude_parent=o.parent)
                   if s[0].object_type not in excluded_types]
        if not allowed:
            continue
        rec_ids = sorted({s[0].object_id for s in allowed})
        rec = rec_ids[int(rng.integers(len(rec_ids)))]
        r = relocate_object(scene, o.object_id, rng, receptacle_id=rec, config=config, reachable_xy=reachable_xy)
        if r is None:  # that receptacle is full: any other allowed one
            r = relocate_object(scene, o.object_id, rng, config=config, reachable_xy=reachable_xy)
        if r is not None:
            out.append(r)
    return out


def remove_object(scene: Scene, object_id: str) -> SceneObject:
    """Disable (remove) an object; it keeps its id and instance id but is no longer rendered or listed."""
    o = scene.get(object_id)
    if o.category == "structural":
        raise ValueError(f"cannot remove the structural object {object_id}")
    if any(c.parent == object_id and c.enabled for c in scene.objects):
        raise ValueError(f"cannot remove {object_id}: other objects rest on or in it")
    o.enabled = False
    scene.version += 1
    return o


def add_object(scene: Scene, object_type: str, rng: np.random.Generator, receptacle_id: str | None = None,
               reachable_xy: np.ndarray | None = None, config: RelocationConfig | None = None) -> SceneObject | None:
    """Create a new small object of ``object_type`` resting on an allowed (or the given) receptacle.

    Returns:
        The new object (fresh id and instance id), or None when no room was found.
    """
    config = config or RelocationConfig()
    if object_type not in cat.SMALL:
        raise ValueError(f"cannot add {object_type!r}: only small object types can be added "
                         f"({sorted(cat.SMALL)})")
    surfs = surface_candidates(scene, object_type)
    if receptacle_id is not None:
        rec = scene.get(receptacle_id)
        if not cat.can_place(object_type, rec.object_type):
            raise ValueError(f"{object_type} cannot be placed on or in {rec.object_type}")
        surfs = [s for s in surfs if s[0].object_id == receptacle_id]
    if reachable_xy is not None and config.reach_distance is not None:
        surfs = [s for s in surfs if _reachable_ok((s[2] + s[3]) / 2, reachable_xy, config.reach_distance + 0.5)]
    for _ in range(config.tries_per_object):
        o = place_small(scene, object_type, rng, surfaces=surfs)
        if o is not None:
            return o
    return None


def support_below(scene: Scene, obj: SceneObject, pos: np.ndarray, yaw: float):
    """The highest support surface under ``obj`` at pose ``(pos, yaw)``: ``(receptacle | None, z, inside)``.

    ``None`` means the floor (z = 0).
    """
    from dsg_env.sim.builtin.rooms import yaw_matrix

    v = obj.mesh.vertices @ yaw_matrix(yaw).T + pos
    bottom = float(v[:, 2].min())
    cxy = (v[:, :2].min(0) + v[:, :2].max(0)) / 2
    best = (None, 0.0, False)
    for o in scene.objects:
        if not o.enabled or o.category != "furniture" or o is obj:
            continue
        for lo, hi, z, _clear, inside in o.world_surfaces():
            if np.all(cxy >= lo - 1e-6) and np.all(cxy <= hi + 1e-6) and z <= bottom + 0.05 and z > best[1]:
                best = (o, z, inside)
    return best
