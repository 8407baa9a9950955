"""Reader for 3RScan (Wald et al., ICCV 2019): reference/rescan pairs, posed RGB-D frames, objects.

Layout read (as distributed; ``sequence/`` may also be left zipped as ``sequence.zip``)::

    ROOT/
      3RScan.json                 # [{reference, type, scans: [{reference, transform, rigid, removed, nonrigid}]}]
      objects.json                # optional (3DSSG): {"scans": [{"scan", "objects": [{"id", "label", "global_id", ...}]}]}
      relationships.json          # optional (3DSSG): {"scans": [{"scan", "relationships": [[s, o, id, name]]}]}
      <scan_id>/
        semseg.v2.json            # {"segGroups": [{"objectId", "label", "obb": {"centroid", "axesLengths",
                                  #                 "normalizedAxes"}}]}  (semseg.json as fallback)
        sequence/                 # or sequence.zip with the same members
          _info.txt               # "key = value" lines: m_colorWidth/Height, m_depthWidth/Height,
                                  #  m_calibrationColorIntrinsic / m_calibrationDepthIntrinsic (16 values,
                                  #  row-major 4x4: fx [0], cx [2], fy [5], cy [6]), m_frames.size
          frame-XXXXXX.color.jpg  # colour
          frame-XXXXXX.depth.pgm  # 16-bit depth in millimetres (0 = invalid)
          frame-XXXXXX.pose.txt   # 4x4 camera-to-world, metres, row per line

``objects.json`` and ``relationships.json`` are looked up in ``ROOT`` and ``ROOT/3DSSG`` unless
given explicitly.

Conventions applied:

- World frame of a pair = the **reference scan's** frame (3RScan is z up like dsg-env). A rescan's
  ``transform`` (16 values, **column-major**, translation in **millimetres** as the 3RScan FAQ says;
  ``translation_unit="m"`` if a copy stores metres) maps rescan coordinates into the reference:
  rescan frames get ``T_wc = T_rescan->ref @ pose`` and rescan boxes are transformed by it.
- Intrinsics: 3RScan's principal point counts pixel centres at integers (its backprojection uses
  ``(col - cx) / fx``); dsg-env puts them at ``+0.5``, so ``pixel_center_offset=0.5`` is added to cx, cy.
- Resolution (``resolution``): ``"depth"`` (default, like 3RScan's own backprojection) resizes the
  colour image to the depth size (``INTER_AREA``) and uses the depth intrinsics
  (``m_calibrationDepthIntrinsic``, or the colour ones scaled by the size ratio when absent);
  ``"color"`` upsamples depth to the colour size (nearest neighbour, no invented depths) and uses the
  colour intrinsics.
- Objects: each ``segGroup``'s oriented box (``normalizedAxes`` = three consecutive unit axis
  vectors in the order of ``axesLengths``) becomes the world AABB of its 8 corners. Node ids are
  ``"<label>|<instance id>"`` (reference instance ids; instance ids are consistent across a scene's
  scans), ``"<label>|<instance id>|rescan"`` for instances that exist only in the rescan.

Changes mapped to dsg-env's three states (the rescan-stage graph of :meth:`ThreeRScanPair.rescan_graph`):

- ``removed`` reference instance -> ``missing`` at its reference box.
- ``rigid`` change ``instance_reference -> instance_rescan`` -> the reference instance becomes
  ``missing`` at its old box and a twin node ``appeared`` at the rescan box (``attrs["twin"]`` links
  them both ways). The rescan box comes from the rescan's ``semseg.v2.json``; without it, from the
  reference box moved by the rigid ``transform`` (reference -> rescan, same units as above).
- ``nonrigid`` instance -> ``stable`` (deformed in place, not relocated), ``attrs["nonrigid"] = True``.
- a rescan instance unknown to the reference and not a rigid target -> ``appeared``.
- everything else -> ``stable`` (box from the rescan when it annotates the instance, else the reference).

Ground-truth relations: 3DSSG's predicates are mapped to the project vocabulary by
:data:`RELATION_MAP` (``supported by`` / ``standing on`` / ``lying on`` -> ``on``; ``inside`` /
``standing in`` / ``lying in`` / ``hanging in`` -> ``in``; ``close by`` -> ``next to``); the others
(``left``, ``bigger than``, ...) have no counterpart and stay available unmapped via
:meth:`ThreeRScanScan.relationships`.

The modules: :mod:`.formats` (config, the file formats, the records), :mod:`.scan` (one scan's
frames and objects), :mod:`.dataset` (the dataset and its reference/rescan pairs with their graphs).
"""

from dsg_env.data.threerscan.dataset import ThreeRScan, ThreeRScanPair
from dsg_env.data.threerscan.formats import (
    RELATION_MAP,
    RescanChange,
    ScanObject,
    ThreeRScanConfig,
    parse_info,
    transform_from_json,
)
from dsg_env.data.threerscan.scan import ThreeRScanScan

__all__ = [
    "RELATION_MAP",
    "RescanChange",
    "ScanObject",
    "ThreeRScan",
    "ThreeRScanConfig",
    "ThreeRScanPair",
    "ThreeRScanScan",
    "parse_info",
    "transform_from_json",
]
