"""Dyn-THOR: the two-stage dynamic-scene benchmark of the DSG paper ("Dyn-THOR"), generated on the
built-in simulator, and its reader.

The paper's benchmark: 20 sequences over kitchens, living rooms, bedrooms and bathrooms (5 each),
3326 keyframes in all; each sequence has two stages, the original layout and one where up to ten
movable objects were relocated; both stages share the identical camera trajectory; keyframes carry
RGB, depth and the GT pose; objects carry a state (stable / appeared / missing), a GT 3D box and GT
spatial relations.

Generation of one sequence (seed ``s``):

1. Scene ``scene_for_seed(s)``: kind ``KINDS[s % 4]``, ``FloorPlan{base + 1 + (s // 4) % 30}``
   (canonical layout; seeds >= 120 use seeded layouts of the same scenes). Seeds ``0..19`` are the
   ``test`` split (scenes 1-5 of each kind), ``20..119`` the ``train`` split (scenes 6-30), so the
   splits hold out whole scenes.
2. Relocation: ``n`` objects (uniform in ``[min_relocated, max_relocated]``) moved by the
   simulator's relocation engine (``dsg_env.sim.relocation.relocate_random``: another allowed
   receptacle, resting, collision free, within reach of the agent).
3. Trajectory (:mod:`dsg_env.data.trajectory`): a tour over the reachable grid that looks at every
   receptacle and at each relocated object's old and new place, with sweeps and look-down views;
   the same keyframe poses are replayed in both stages.
4. Check by rendering: every relocated object must cover ``>= min_pixels`` pixels of the instance
   image in ``>= min_views`` keyframes of stage 1 (at its old place) and of stage 2 (at its new
   place), and its old place must be in unoccluded view in ``>= min_views`` stage-2 keyframes (its
   new place in stage 1). A place seen too rarely gets more visits; an object that cannot be seen
   well enough is excluded and the relocation is drawn again (``max_attempts``).
5. Rendering and writing (stage-2 nuisances of :mod:`dsg_env.data.nuisance` when ``realistic``).

On disk (every file written atomically; ``done.json`` is written last and records every file's size
and SHA-256, so an interrupted generation resumes by skipping complete sequences, and a sequence
whose files no longer match what ``done.json`` records, e.g. a truncated PNG, is damaged: see
:func:`check_sequence`)::

    OUT/
      manifest.json                 format, package version, config (+ sha), split, seeds, sequences
      0000_FloorPlan1/
        camera.json                 width, height, fov, K, depth_scale, camera_height,
                                    poses {stage: [N x 4x4 T_wc]} (recorded), poses_gt (rendered from),
                                    trajectory (keyframe poses, visits), actions (AI2-THOR TeleportFull)
        annotations.json            scene, kind, seed, vocab, relation_rules, instances {iid: objectId},
                                    stages {stage: {objects: [...], relations: [[s, p, o, rule]]}},
                                    relocations, visibility, nuisance
        stage1/rgb/000000.png       8-bit RGB
        stage1/depth/000000.png     16-bit depth, value / depth_scale = metres (mm), 0 = invalid
        stage1/instance/000000.png  16-bit instance ids (0 = nothing), ``instances`` maps them to ids
        stage2/...
        done.json                   file count and bytes of the sequence, config sha, sizes and
                                    sha256 {relative path: ...} of every other file, digest (the
                                    SHA-256 of that index: the sequence's content identity)

Object records (``annotations.json``, per stage): ``id`` (AI2-THOR objectId), ``type``,
``instance_id``, ``state``, ``box`` ``{min, max}`` (world AABB, z up, metres), ``centroid``,
``parent``, ``inside``, flags, ``n_views`` (keyframes of that stage with ``>= min_pixels`` pixels of
the object). In stage 2 a relocated object keeps its objectId with state ``appeared`` at its new box
and a twin ``<objectId>#old`` with state ``missing`` and the old box (``twin`` links them; its
``n_views`` counts the stage-2 keyframes that see the emptied old place), which is what
:func:`dsg_env.eval.nodes.gt_objects_from_graph` expects of a last-stage GT graph.

``realistic``: stage 2 is rendered under changed lighting and exposure, with depth noise and holes,
motion blur, and its recorded ``poses`` carry small noise (``poses_gt`` stay exact); stage 1 is
byte-identical to the clean variant of the same seed. Structural
surfaces (floor, walls, ceiling) are in ``instances`` but are not objects.

The same config and seed give byte-identical files.

The modules, one job each: :mod:`.config` (settings, presets, seeds -> scenes -> splits),
:mod:`.plan` (steps 1-4), :mod:`.generate` (step 5 and the resumable dataset), :mod:`.check`
(``done.json`` and the integrity check), :mod:`.read` (the reader), :mod:`.stats` (dataset counts).
"""

from dsg_env.data.dynthor.check import check_sequence, is_complete
from dsg_env.data.dynthor.config import (
    FORMAT,
    FORMAT_VERSION,
    KINDS,
    OLD_SUFFIX,
    PRESETS,
    SPLITS,
    STAGES,
    DynThorConfig,
    GenerationError,
    preset_config,
    scene_for_seed,
    sequence_name,
    split_of,
    split_seeds,
)
from dsg_env.data.dynthor.generate import generate_dataset, generate_sequence
from dsg_env.data.dynthor.read import DynThorDataset, DynThorObject, DynThorSequence
from dsg_env.data.dynthor.stats import dataset_stats, format_stats

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "KINDS",
    "OLD_SUFFIX",
    "PRESETS",
    "SPLITS",
    "STAGES",
    "DynThorConfig",
    "DynThorDataset",
    "DynThorObject",
    "DynThorSequence",
    "GenerationError",
    "check_sequence",
    "dataset_stats",
    "format_stats",
    "generate_dataset",
    "generate_sequence",
    "is_complete",
    "preset_config",
    "scene_for_seed",
    "sequence_name",
    "split_of",
    "split_seeds",
]
