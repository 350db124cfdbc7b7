"""Stage mesh: one closed, refined mesh and its volume per food item.

Each item's dense points (thinned) and the table ring around them go to the Delaunay +
graph-cut mesher, closed on the support plane and fused with the item's visual hull where the
food faces the table (`vole_mvs.mvs.item_volume`); the volume is that of the watertight-checked
mesh. Output folder ``mesh-<method>-<hash>/``: ``mesh_<k>.ply`` per item, ``result.json``
(volumes, methods, alternatives, refinement logs) and ``done.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from ..config import ReconstructConf
from ..errors import ReconstructionError
from ..mvs.item_volume import ItemEvidence, item_volume, thin_cloud
from ..mvs.settings import VolumeSettings
from ..workspace import Workspace, settings_tag, write_json
from .dense import DenseResult
from .masks import MasksResult
from .scale import ScaleResult

ON_TABLE_M = 0.003
"""Background points this close to the plane are the table ring the mesher closes on."""


@dataclass(frozen=True)
class MeshResult:
    folder: Path
    items: list[dict]
    """Per item: label, volume_ml, method, watertight, repaired, points, faces."""
    meshes: list[trimesh.Trimesh]
    """The chosen closed mesh of each item (metres)."""
    alternatives: dict
    """Per item label: the other methods' volumes and figures."""
    refine_log: dict
    """Per item label: the refinement steps."""
    warnings: list[str]

    @property
    def volume_ml(self) -> float:
        return round(sum(r["volume_ml"] for r in self.items), 3)

    @property
    def method(self) -> str:
        methods = {r["method"] for r in self.items}
        return methods.pop() if len(methods) == 1 else "mixed"


def volume_settings(conf: ReconstructConf) -> VolumeSettings:
    return VolumeSettings(conf.method, conf.mesh, conf.refine, conf.fusion)


def folder_name(dense: DenseResult, conf: ReconstructConf) -> str:
    key = {"dense": dense.folder.name, "volume": volume_settings(conf),
           "max_points": conf.mesh_max_points, "mvs": conf.mvs}
    return f"{conf.method}-{settings_tag(key)}"


def main(dense: DenseResult, masks: MasksResult, scale: ScaleResult, ws: Workspace,
         conf: ReconstructConf) -> MeshResult:
    """Mesh and volume of every item (reused when done)."""
    out = ws.stage_dir("mesh", folder_name(dense, conf))
    if ws.is_done(out):
        return load(out)
    tmp = ws.begin(out)
    warnings: list[str] = []
    cloud, plane = dense.cloud, dense.plane
    on_table = (dense.labels == 0) & (np.abs(plane.signed_distance(cloud.points)) < ON_TABLE_M)
    support = cloud.subset(on_table)
    external = (_openmvs_mesh(masks, scale, plane, tmp / "openmvs", ws)
                if conf.mvs == "openmvs" else None)
    results = []
    for k in range(1, masks.n_items + 1):
        area = dense.hulls[k].mesh.area
        ev = ItemEvidence(k, thin_cloud(cloud.subset(dense.labels == k), area,
                                        conf.mesh_max_points),
                          thin_cloud(support, 4 * area, conf.mesh_max_points // 3),
                          dense.hulls[k], masks.views, plane, cloud)
        results.append(item_volume(ev, volume_settings(conf), warnings, external))
    for r in results:
        r.pop("mesh").export(tmp / f"mesh_{r['label']}.ply")
    write_json(tmp / "result.json", {
        "items": [{k: v for k, v in r.items() if k not in ("alternatives", "refine_log")}
                  for r in results],
        "alternatives": {str(r["label"]): r["alternatives"] for r in results},
        "refine_log": {str(r["label"]): r["refine_log"] for r in results},
        "warnings": warnings})
    ws.commit(tmp, out, {"stage": "mesh", "items": len(results)})
    return load(out)


def load(folder: Path) -> MeshResult:
    """A finished mesh stage (meshes read back from their PLY files)."""
    r = json.loads((folder / "result.json").read_text())
    meshes = [trimesh.load(folder / f"mesh_{it['label']}.ply", process=False)
              for it in r["items"]]
    return MeshResult(folder, r["items"], meshes, r["alternatives"], r["refine_log"],
                      r["warnings"])


def _openmvs_mesh(masks: MasksResult, scale: ScaleResult, plane, work: Path, ws: Workspace):
    """The paper's OpenMVS chain (DensifyPointCloud → ReconstructMesh → RefineMesh) on the
    masked views, closed on the support plane, in place of the built-in graph cut."""
    from ..mvs import openmvs

    if masks.n_items > 1:
        raise ReconstructionError("--mvs openmvs reconstructs one food item per capture",
                                  fix="use the built-in --mvs builtin for label masks")
    return openmvs.closed_mesh(scale.model, masks.views, work, ws.logs, plane)
