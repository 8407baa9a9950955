"""The 3RScan dataset (:class:`ThreeRScan`: ``3RScan.json``, the optional 3DSSG files) and its
reference/rescan pairs with their stage graphs (:class:`ThreeRScanPair`, the state mapping of
:mod:`dsg_env.data.threerscan`)."""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np

from dsg_env.data.io import DataError, read_json
from dsg_env.data.threerscan.formats import RescanChange, ThreeRScanConfig, transform_from_json
from dsg_env.data.threerscan.scan import ThreeRScanScan
from dsg_env.geometry import aabb_from_points
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState

__all__ = ["ThreeRScan", "ThreeRScanPair"]


class ThreeRScanPair:
    """A reference scan and one rescan, both in the reference's world frame, with the change GT."""

    def __init__(self, dataset: ThreeRScan, change: RescanChange):
        self.dataset = dataset
        self.change = change
        self.reference = ThreeRScanScan(dataset, change.reference, np.eye(4), "reference")
        self.rescan = ThreeRScanScan(dataset, change.scan_id, change.T_rescan_to_ref, "rescan")

    def __repr__(self) -> str:
        return f"ThreeRScanPair(reference={self.reference.scan_id!r}, rescan={self.rescan.scan_id!r})"

    def _keep(self, label: str) -> bool:
        return label not in self.dataset.config.exclude_labels

    def _add_edges(self, g: SceneGraph, scan: ThreeRScanScan, id_of: dict[int, str]) -> int:
        """Add the mapped GT relations of ``scan``; returns how many raw relations had no mapping."""
        rmap = self.dataset.config.relation_map
        skipped = 0
        for s, o, name in scan.relationships():
            p = rmap.get(" ".join(name.lower().split()))
            if p is None or s not in id_of or o not in id_of or id_of[s] == id_of[o]:
                skipped += 1
                continue
            g.add_edge(id_of[s], p, id_of[o], confidence=1.0, source="gt", attrs={"3dssg": name})
        return skipped

    @staticmethod
    def node_id(label: str, instance_id: int, rescan_only: bool = False) -> str:
        return f"{label}|{instance_id}" + ("|rescan" if rescan_only else "")

    def reference_graph(self) -> SceneGraph:
        """Stage ``"reference"``: every reference object ``stable``, with the reference relations."""
        g = SceneGraph(name=f"3rscan:{self.reference.scan_id}",
                       meta={"dataset": "3rscan", "reference": self.reference.scan_id,
                             "rescan": self.rescan.scan_id})
        g.begin_stage("reference")
        id_of = {}
        for iid, ob in sorted(self.reference.objects().items()):
            if not self._keep(ob.label):
                continue
            nid = self.node_id(ob.label, iid)
            g.add_node(nid, ob.label, state=NodeState.STABLE, box=ob.box,
                       attrs={"instance_id": iid, "global_id": ob.global_id, "attributes": ob.attributes})
            id_of[iid] = nid
        g.meta["unmapped_relations"] = {"reference": self._add_edges(g, self.reference, id_of)}
        return g

    def rescan_graph(self) -> SceneGraph:
        """The reference graph carried into stage ``"rescan"`` with the change states applied.

        The returned graph's :attr:`~SceneGraph.history` holds both stages; its edges are the
        rescan's relations only (the reference relations describe the old layout).
        """
        ch = self.change
        g = self.reference_graph()
        ref_objs = {i: o for i, o in self.reference.objects().items() if self._keep(o.label)}
        res_objs = {i: o for i, o in self.rescan.objects().items() if self._keep(o.label)}
        for t in g.edges():
            g.remove_edge(*t)
        g.begin_stage("rescan")
        rigid_targets = {v[0]: r for r, v in ch.rigid.items()}
        id_of: dict[int, str] = {}  # rescan instance id -> node id
        for iid, ob in sorted(ref_objs.items()):
            nid = self.node_id(ob.label, iid)
            if iid in ch.removed:
                g.update_node(nid, state=NodeState.MISSING, attrs={"change": "removed"})
            elif iid in ch.rigid:
                s_iid, T_ref_to_rescan, sym = ch.rigid[iid]
                if s_iid in res_objs:
                    box = res_objs[s_iid].box
                else:  # move the reference box by the rigid transform (in the reference frame)
                    corners = ob.box.corners() @ T_ref_to_rescan[:3, :3].T + T_ref_to_rescan[:3, 3]
                    box = aabb_from_points(corners)
                label = res_objs[s_iid].label if s_iid in res_objs else ob.label
                twin = self.node_id(label, s_iid, rescan_only=True)
                g.update_node(nid, state=NodeState.MISSING, attrs={"change": "rigid", "twin": twin})
                g.add_node(twin, label, state=NodeState.APPEARED, box=box,
                           attrs={"instance_id": s_iid, "change": "rigid", "twin": nid, "symmetry": sym,
                                  "global_id": ob.global_id})
                id_of[s_iid] = twin
            else:
                attrs = {"nonrigid": True} if iid in ch.nonrigid else {}
                if iid in res_objs and iid not in rigid_targets:
                    g.update_node(nid, box=res_objs[iid].box, attrs=attrs)
                    id_of[iid] = nid
                else:
                    g.update_node(nid, attrs={**attrs, "unobserved_in_rescan": True})
        for iid, ob in sorted(res_objs.items()):
            if iid in id_of or iid in rigid_targets or iid in ref_objs:
                continue
            nid = self.node_id(ob.label, iid, rescan_only=True)
            g.add_node(nid, ob.label, state=NodeState.APPEARED, box=ob.box,
                       attrs={"instance_id": iid, "change": "new", "global_id": ob.global_id,
                              "attributes": ob.attributes})
            id_of[iid] = nid
        g.meta["unmapped_relations"]["rescan"] = self._add_edges(g, self.rescan, id_of)
        return g


# ---------------------------------------------------------------------------------------------
# The dataset
# ---------------------------------------------------------------------------------------------
class ThreeRScan:
    """A 3RScan root folder.

    Args:
        root: folder holding ``3RScan.json`` and the scan folders.
        config: :class:`ThreeRScanConfig`.

    Example:
        >>> ds = ThreeRScan("/data/3RScan")  # doctest: +SKIP
        >>> pair = ds.pair(ds.rescans(ds.references()[0])[0])  # doctest: +SKIP
        >>> for f in pair.rescan.frames(stride=10): ...  # doctest: +SKIP
        >>> gt = pair.rescan_graph()  # doctest: +SKIP
    """

    def __init__(self, root: str | Path, config: ThreeRScanConfig | None = None):
        self.root = Path(root)
        self.config = config or ThreeRScanConfig()
        meta_path = self.root / "3RScan.json"
        data = read_json(meta_path, "3RScan metadata file")
        if not isinstance(data, list):
            raise DataError(f"{meta_path}: expected a list of scenes, got {type(data).__name__}")
        self._scenes: dict[str, dict] = {}
        self._changes: dict[str, RescanChange] = {}
        for i, scene in enumerate(data):
            if not isinstance(scene, dict) or not isinstance(scene.get("reference"), str):
                raise DataError(f"{meta_path}: scene #{i} has no 'reference' id")
            ref = scene["reference"]
            self._scenes[ref] = scene
            for j, sc in enumerate(scene.get("scans") or []):
                where = f"{meta_path}: scene {ref} scans[{j}]"
                if not isinstance(sc, dict) or not isinstance(sc.get("reference"), str):
                    raise DataError(f"{where} has no 'reference' id")
                sid = sc["reference"]
                self._changes[sid] = self._parse_change(sc, ref, f"{meta_path}: rescan {sid}")

    def _parse_change(self, sc: dict, ref: str, where: str) -> RescanChange:
        unit = self.config.translation_unit
        T = (transform_from_json(sc["transform"], unit, f"{where} transform") if sc.get("transform")
             else np.eye(4))
        rigid = {}
        for k, r in enumerate(sc.get("rigid") or []):
            try:
                ri, si = int(r["instance_reference"]), int(r["instance_rescan"])
            except (KeyError, TypeError, ValueError) as e:
                raise DataError(f"{where} rigid[{k}] is malformed ({e})") from e
            Tr = (transform_from_json(r["transform"], unit, f"{where} rigid[{k}] transform")
                  if r.get("transform") else np.eye(4))
            rigid[ri] = (si, Tr, int(r.get("symmetry", 0) or 0))
        try:
            removed = [int(v) for v in sc.get("removed") or []]
            nonrigid = [int(v) for v in sc.get("nonrigid") or []]
        except (TypeError, ValueError) as e:
            raise DataError(f"{where}: 'removed'/'nonrigid' must be lists of instance ids ({e})") from e
        return RescanChange(scan_id=sc["reference"], reference=ref, T_rescan_to_ref=T, rigid=rigid,
                            removed=removed, nonrigid=nonrigid)

    def references(self) -> list[str]:
        """Reference scan ids, in file order."""
        return list(self._scenes)

    def rescans(self, reference: str) -> list[str]:
        """Rescan ids of a reference, in file order."""
        if reference not in self._scenes:
            raise KeyError(f"{reference!r} is not a reference scan in {self.root / '3RScan.json'}")
        return [s["reference"] for s in self._scenes[reference].get("scans") or []]

    def pairs(self) -> list[tuple[str, str]]:
        """All ``(reference, rescan)`` id pairs."""
        return [(r, s) for r in self._scenes for s in self.rescans(r)]

    def change(self, rescan: str) -> RescanChange:
        if rescan not in self._changes:
            raise KeyError(f"{rescan!r} is not a rescan in {self.root / '3RScan.json'}")
        return self._changes[rescan]

    def pair(self, rescan: str) -> ThreeRScanPair:
        """The reference/rescan pair of a rescan id."""
        return ThreeRScanPair(self, self.change(rescan))

    def scan(self, scan_id: str) -> ThreeRScanScan:
        """One scan in its reference's frame (a reference: identity)."""
        if scan_id in self._scenes:
            return ThreeRScanScan(self, scan_id, np.eye(4), "reference")
        ch = self.change(scan_id)
        return ThreeRScanScan(self, scan_id, ch.T_rescan_to_ref, "rescan")

    # -- 3DSSG files --------------------------------------------------------------------------
    def _find(self, explicit: str | None, name: str) -> Path | None:
        if explicit:
            p = Path(explicit)
            if not p.is_file():
                raise FileNotFoundError(f"3DSSG file not found: {p}")
            return p
        for p in (self.root / name, self.root / "3DSSG" / name):
            if p.is_file():
                return p
        return None

    @cached_property
    def _objects_cache(self) -> dict[str, dict[int, dict]]:
        p = self._find(self.config.objects_json, "objects.json")
        if p is None:
            return {}
        data = read_json(p, "3DSSG objects file")
        out: dict[str, dict[int, dict]] = {}
        try:
            for sc in data["scans"]:
                out[sc["scan"]] = {int(o["id"]): o for o in sc.get("objects", [])}
        except (KeyError, TypeError, ValueError) as e:
            raise DataError(f"{p}: malformed objects file ({type(e).__name__}: {e})") from e
        return out

    def _objects_by_scan(self) -> dict[str, dict[int, dict]]:
        return self._objects_cache

    @cached_property
    def _relationships_cache(self) -> dict[str, list[tuple[int, int, str]]]:
        p = self._find(self.config.relationships_json, "relationships.json")
        if p is None:
            return {}
        data = read_json(p, "3DSSG relationships file")
        out: dict[str, list[tuple[int, int, str]]] = {}
        try:
            for sc in data["scans"]:
                out.setdefault(sc["scan"], []).extend(
                    (int(r[0]), int(r[1]), str(r[3])) for r in sc.get("relationships", []))
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise DataError(f"{p}: malformed relationships file ({type(e).__name__}: {e})") from e
        return out

    def _relationships_by_scan(self) -> dict[str, list[tuple[int, int, str]]]:
        return self._relationships_cache
