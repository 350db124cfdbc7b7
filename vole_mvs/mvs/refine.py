"""Mesh refinement with pymeshlab: clean, repair, close, simplify, smooth; every step logged.

Each step is optional, named, and recorded with the exact pymeshlab filters and parameters
it ran, the face counts and the enclosed volume before and after, so a volume that moved can
be traced to the step that moved it. Defaults are chosen to leave the volume of a closed mesh
within 0.5 %: Taubin smoothing (which does not shrink) rather than plain Laplacian (which does,
by several percent on a coarse mesh).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pymeshlab
import trimesh

from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.settings import REFINE_PRESETS, RefineSettings
from vole_mvs.mvs.topology import is_closed


def to_meshset(mesh: trimesh.Trimesh) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(
        vertex_matrix=np.asarray(mesh.vertices, dtype=np.float64),
        face_matrix=np.asarray(mesh.faces, dtype=np.int32),
    ))
    return ms


def from_meshset(ms: pymeshlab.MeshSet) -> trimesh.Trimesh:
    m = ms.current_mesh()
    return trimesh.Trimesh(m.vertex_matrix().copy(), m.face_matrix().astype(np.int64),
                           process=False)


def signed_volume_m3(V: np.ndarray, F: np.ndarray) -> float:
    """Divergence-theorem volume; meaningful only for a closed, coherently oriented mesh."""
    if len(F) == 0:
        return 0.0
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c))) / 6.0


def _state(ms: pymeshlab.MeshSet) -> dict:
    m = ms.current_mesh()
    V, F = m.vertex_matrix(), m.face_matrix()
    return {"faces": int(len(F)), "volume_ml": signed_volume_m3(V, F) * 1e6,
            "closed": is_closed(F)}


def _diag(ms: pymeshlab.MeshSet) -> float:
    return float(ms.current_mesh().bounding_box().diagonal())


def _plan(s: RefineSettings, ms: pymeshlab.MeshSet) -> list[tuple[str, list[tuple[str, dict]]]]:
    """(step name, [(filter, parameters), ...]) in order, for the steps switched on."""
    steps: list[tuple[str, list[tuple[str, dict]]]] = []
    if s.remove_small_components:
        steps.append(("remove_small_components", [(
            "meshing_remove_connected_component_by_diameter",
            {"mincomponentdiag": pymeshlab.PercentageValue(100.0 * s.min_component_fraction),
             "removeunref": True},
        )]))
    if s.clean:
        steps.append(("clean", [
            ("meshing_remove_duplicate_vertices", {}),
            ("meshing_remove_duplicate_faces", {}),
            ("meshing_remove_null_faces", {}),
            ("meshing_remove_unreferenced_vertices", {}),
        ]))
    if s.repair_non_manifold:
        steps.append(("repair_non_manifold", [
            ("meshing_repair_non_manifold_edges", {"method": "Remove Faces"}),
            ("meshing_repair_non_manifold_vertices", {"vertdispratio": 0.0}),
            ("meshing_remove_unreferenced_vertices", {}),
        ]))
    if s.close_holes:
        steps.append(("close_holes", [(
            "meshing_close_holes",
            {"maxholesize": int(s.max_hole_edges), "selfintersection": True,
             "newfaceselected": False},
        )]))
    if s.reorient:
        steps.append(("reorient", [("meshing_re_orient_faces_coherently", {})]))
    if s.target_faces is not None:
        steps.append(("simplify", [(
            "meshing_decimation_quadric_edge_collapse",
            # Topology and normals preserved so a closed mesh stays closed and does not fold;
            # the planar term keeps flat regions from collapsing into slivers.
            {"targetfacenum": int(s.target_faces), "qualitythr": 0.3, "preserveboundary": True,
             "preservenormal": True, "preservetopology": True, "optimalplacement": True,
             "planarquadric": True, "autoclean": True},
        )]))
    if s.remesh:
        edge = s.remesh_edge_fraction * _diag(ms)
        steps.append(("remesh", [(
            "meshing_isotropic_explicit_remeshing",
            {"iterations": int(s.remesh_iterations), "targetlen": pymeshlab.PureValue(edge),
             "featuredeg": 30.0, "checksurfdist": True,
             "maxsurfdist": pymeshlab.PureValue(0.5 * edge)},
        )]))
    if s.flip_edges:
        steps.append(("flip_edges", [(
            "meshing_edge_flip_by_planar_optimization",
            {"planartype": "area/max side", "iterations": 1, "pthreshold": 1.0},
        )]))
    if s.denoise:
        steps.append(("denoise", [(
            "apply_coord_two_steps_smoothing",
            {"stepsmoothnum": int(s.denoise_steps),
             "normalthr": float(s.denoise_normal_threshold_deg),
             "stepnormalnum": 20, "stepfitnum": 20},
        )]))
    if s.smoothing == "taubin" and s.smoothing_steps > 0:
        steps.append(("smooth_taubin", [(
            "apply_coord_taubin_smoothing",
            {"lambda_": float(s.taubin_lambda), "mu": float(s.taubin_mu),
             "stepsmoothnum": int(s.smoothing_steps)},
        )]))
    elif s.smoothing == "laplacian" and s.smoothing_steps > 0:
        steps.append(("smooth_laplacian", [(
            "apply_coord_laplacian_smoothing",
            {"stepsmoothnum": int(s.smoothing_steps), "boundary": True, "cotangentweight": True},
        )]))
    return steps


def _loggable(params: dict) -> dict:
    out = {}
    for k, v in params.items():
        if isinstance(v, pymeshlab.PercentageValue):
            out[k] = {"percent_of_bbox_diagonal": float(v.value())}
        elif isinstance(v, pymeshlab.PureValue):
            out[k] = float(v.value())
        else:
            out[k] = v
    return out


_FIELD = {"simplify": "target_faces", "smooth_taubin": "smoothing",
          "smooth_laplacian": "smoothing"}
"""Step name -> the RefineSettings field that switches it, where they differ."""


def _run(ms: pymeshlab.MeshSet, name: str, filt: str, params: dict) -> None:
    try:
        getattr(ms, filt)(**params)
    except pymeshlab.PyMeshLabException as e:
        raise ReconstructionError(
            f"refinement step {name} failed in pymeshlab {filt}: {e}",
            fix=f"switch RefineSettings.{_FIELD.get(name, name)} off or repair the mesh first",
        ) from e


def _skipped(name: str, state: dict, why: str) -> dict:
    return {"name": name, "filters": [], "skipped": why,
            "faces_before": state["faces"], "faces_after": state["faces"],
            "volume_before_ml": state["volume_ml"], "volume_after_ml": state["volume_ml"],
            "closed_before": state["closed"], "closed_after": state["closed"], "seconds": 0.0}


def refine_mesh(mesh: trimesh.Trimesh, settings: RefineSettings = RefineSettings()
                ) -> tuple[trimesh.Trimesh, list[dict]]:
    """Refined copy of `mesh` and one log entry per step.

    Each entry: name, filters [(filter, parameters)], faces_before/after, volume_before/after_ml
    (divergence theorem, meaningful when closed_before/after), seconds; a step with nothing to
    do (a simplification of a mesh already within ``target_faces``) has no filters and says
    why under ``skipped``.
    """
    if len(mesh.faces) == 0:
        raise ReconstructionError("mesh to refine has no faces",
                                  fix="check the meshing stage's output")
    ms = to_meshset(mesh)
    log: list[dict] = []
    # Steps whose parameters depend on the current mesh (remesh edge length) are planned one
    # at a time, after the steps before them have run.
    names = [name for name, _ in _plan(settings, ms)]
    after = _state(ms)
    for name in names:
        step = list(dict(_plan(settings, ms))[name])
        before = after
        if name == "simplify" and before["faces"] <= settings.target_faces:
            # Nothing to collapse: the filter would only build its quadrics (half a second
            # on 150k faces) and give the mesh back as it was.
            log.append(_skipped(name, before, "within target_faces"))
            continue
        t0 = time.perf_counter()
        for filt, params in step:
            _run(ms, name, filt, params)
        if name == "reorient" and signed_volume_m3(
                ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix()) < 0:
            # Coherent is not outward: a closed mesh facing in has a negative volume.
            flip = ("meshing_invert_face_orientation", {"forceflip": True})
            _run(ms, name, *flip)
            step.append(flip)
        after = _state(ms)
        if after["faces"] == 0:
            raise ReconstructionError(
                f"refinement step {name} removed every face",
                fix=f"switch RefineSettings.{_FIELD.get(name, name)} off or loosen it",
            )
        log.append({
            "name": name,
            "filters": [(f, _loggable(p)) for f, p in step],
            "faces_before": before["faces"], "faces_after": after["faces"],
            "volume_before_ml": before["volume_ml"], "volume_after_ml": after["volume_ml"],
            "closed_before": before["closed"], "closed_after": after["closed"],
            "seconds": time.perf_counter() - t0,
        })
    return from_meshset(ms), log


def preset(name: str, **overrides) -> RefineSettings:
    """A named preset, optionally with some fields replaced."""
    try:
        base = REFINE_PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown refine preset {name!r}: {', '.join(REFINE_PRESETS)}") from None
    return replace(base, **overrides)
