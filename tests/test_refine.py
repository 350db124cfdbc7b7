"""Mesh refinement: steps logged, closed meshes keep their volume, defects repaired."""

from __future__ import annotations

import numpy as np
import pymeshlab
import pytest
import trimesh

from vole_mvs.mvs.refine import _plan, preset, refine_mesh, to_meshset
from vole_mvs.mvs.settings import REFINE_PRESETS, RefineSettings

R = 0.04


def noisy_sphere(subdivisions: int = 4, noise: float = 3e-4, seed: int = 0) -> trimesh.Trimesh:
    """An icosphere of radius 4 cm with 0.3 mm Gaussian vertex noise (dense-stage-like)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=R)
    rng = np.random.default_rng(seed)
    m.vertices = m.vertices + rng.normal(0.0, noise, m.vertices.shape)
    return m


def change(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    return b.volume / a.volume - 1.0


def test_default_keeps_volume_and_logs_every_step():
    m = noisy_sphere()
    out, log = refine_mesh(m, RefineSettings())
    assert out.is_watertight
    # Measured: Taubin (10 steps) moves this mesh's volume by +0.07 %; the bound is 0.5 %.
    assert abs(change(m, out)) < 0.005
    names = [e["name"] for e in log]
    assert names == ["remove_small_components", "clean", "repair_non_manifold", "close_holes",
                     "reorient", "smooth_taubin"]
    for e in log:
        assert {"filters", "faces_before", "faces_after", "volume_before_ml",
                "volume_after_ml", "closed_before", "closed_after", "seconds"} <= set(e)
        for filt, params in e["filters"]:
            assert hasattr(pymeshlab.MeshSet, filt)
            assert isinstance(params, dict)
    assert log[-1]["volume_after_ml"] == pytest.approx(out.volume * 1e6, rel=1e-9)


@pytest.mark.parametrize("name", sorted(REFINE_PRESETS))
def test_presets_keep_volume(name):
    m = noisy_sphere(subdivisions=3)
    out, log = refine_mesh(m, REFINE_PRESETS[name])
    assert out.is_watertight
    # Measured on this coarse 1280-face sphere: fast +0.12 %, default +0.24 %, accurate -0.03 %.
    assert abs(change(m, out)) < 0.005, [(e["name"], e["volume_after_ml"]) for e in log]


def test_laplacian_shrinks_taubin_does_not():
    m = noisy_sphere(subdivisions=3)
    lap, _ = refine_mesh(m, RefineSettings(smoothing="laplacian"))
    tau, _ = refine_mesh(m, RefineSettings(smoothing="taubin"))
    assert change(m, lap) < -0.05  # measured -25 % on this 1280-face mesh
    assert abs(change(m, tau)) < 0.005


def test_small_components_removed():
    m = noisy_sphere(subdivisions=3)
    speck = trimesh.creation.icosphere(subdivisions=1, radius=0.002)
    speck.apply_translation((0.1, 0.0, 0.0))
    out, log = refine_mesh(trimesh.util.concatenate([m, speck]), RefineSettings(smoothing="none"))
    assert out.body_count == 1
    step = log[0]
    assert step["name"] == "remove_small_components"
    assert step["faces_before"] - step["faces_after"] == len(speck.faces)


def test_hole_closed():
    m = noisy_sphere(subdivisions=3)
    ring = np.unique(m.faces[np.any(m.faces == 0, axis=1)])
    m.update_faces(~np.any(np.isin(m.faces, ring), axis=1))
    m.remove_unreferenced_vertices()
    assert not m.is_watertight
    out, log = refine_mesh(m, RefineSettings(smoothing="none"))
    assert out.is_watertight
    step = next(e for e in log if e["name"] == "close_holes")
    assert not step["closed_before"] and step["closed_after"]
    assert step["faces_after"] > step["faces_before"]


def test_non_manifold_fin_repaired():
    m = trimesh.creation.icosphere(subdivisions=3, radius=R)
    a, b = m.edges_unique[0]
    apex = len(m.vertices)
    fin = trimesh.Trimesh(np.vstack([m.vertices, m.vertices[[a, b]].mean(0) * 1.5]),
                          np.vstack([m.faces, [a, b, apex]]), process=False)
    assert not fin.is_watertight
    out, log = refine_mesh(fin, RefineSettings(smoothing="none"))
    assert out.is_watertight
    assert out.volume == pytest.approx(m.volume, rel=0.01)


def test_simplify_to_target():
    m = noisy_sphere()
    out, log = refine_mesh(m, RefineSettings(target_faces=2000, smoothing="none"))
    assert len(out.faces) <= 2000
    assert out.is_watertight
    assert abs(change(m, out)) < 0.01  # measured -0.18 % at 2000 faces
    assert any(e["name"] == "simplify" for e in log)


def test_simplify_within_target_is_skipped_and_changes_nothing():
    m = noisy_sphere()
    budget = 10 * len(m.faces)
    out, log = refine_mesh(m, RefineSettings(target_faces=budget, smoothing="none"))
    step = next(e for e in log if e["name"] == "simplify")
    assert step["skipped"] and step["filters"] == [] and step["faces_after"] == len(m.faces)
    # what the step's own filter makes of the same mesh: nothing moves
    ref, _ = refine_mesh(m, RefineSettings(smoothing="none"))
    ms = to_meshset(ref)
    ((filt, params),) = dict(_plan(RefineSettings(target_faces=budget), ms))["simplify"]
    getattr(ms, filt)(**params)
    assert np.array_equal(ms.current_mesh().vertex_matrix(), out.vertices)
    assert np.array_equal(ms.current_mesh().face_matrix(), out.faces)


def test_settings_validation_and_preset_override():
    with pytest.raises(ValueError):
        RefineSettings(smoothing="gaussian")
    s = preset("fast", smoothing_steps=2)
    assert s.smoothing_steps == 2 and s.target_faces == REFINE_PRESETS["fast"].target_faces
    with pytest.raises(ValueError):
        preset("ultra")


def test_inward_mesh_turned_outward():
    m = noisy_sphere(subdivisions=3)
    m.invert()
    out, log = refine_mesh(m, RefineSettings(smoothing="none"))
    assert out.volume > 0
    step = next(e for e in log if e["name"] == "reorient")
    assert step["volume_before_ml"] < 0 < step["volume_after_ml"]
    assert step["filters"][-1][0] == "meshing_invert_face_orientation"
