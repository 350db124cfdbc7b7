"""Closed-mesh volume: analytic shapes, repairs recorded, refusal of open meshes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from vole_mvs.errors import ReconstructionError
from vole_mvs.volume import mesh_volume

R = 0.05  # 5 cm: a food-sized sphere, in metres


def sphere(subdivisions: int = 4) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=R)


def sphere_ml() -> float:
    return 4.0 / 3.0 * math.pi * R**3 * 1e6


def test_icosphere_volume_close_to_analytic():
    res = mesh_volume(sphere())
    # An inscribed polyhedron with 5120 faces is 0.16 % short of the sphere.
    assert res.volume_ml == pytest.approx(sphere_ml(), rel=3e-3)
    assert res.volume_ml < sphere_ml()
    assert res.watertight and res.winding_consistent
    assert res.repaired == []
    assert res.components == 1 and res.euler == 2


def test_box_volume_exact():
    box = trimesh.creation.box(extents=(0.10, 0.05, 0.02))
    res = mesh_volume(box)
    assert res.volume_ml == pytest.approx(100.0, rel=1e-9)


def test_torus_volume_and_euler():
    major, minor = 0.05, 0.02
    torus = trimesh.creation.torus(major_radius=major, minor_radius=minor,
                                   major_sections=128, minor_sections=64)
    res = mesh_volume(torus)
    analytic = 2 * math.pi**2 * major * minor**2 * 1e6
    assert res.volume_ml == pytest.approx(analytic, rel=3e-3)
    # The 0.2 % shortfall is the inscribed polygons' (section area and sweep): sin(x)/x each.
    def polygon(n):
        return math.sin(2 * math.pi / n) / (2 * math.pi / n)

    assert res.volume_ml == pytest.approx(analytic * polygon(64) * polygon(128), rel=2e-4)
    assert res.euler == 0


def test_small_hole_repaired_and_recorded():
    m = sphere()
    closed = m.volume * 1e6
    m.update_faces(np.arange(1, len(m.faces)))  # a one-triangle hole
    assert not m.is_watertight
    res = mesh_volume(m)
    assert res.watertight
    assert any("hole" in r for r in res.repaired)
    assert res.volume_ml == pytest.approx(closed, rel=1e-6)


def test_polygonal_hole_closed_by_pymeshlab():
    m = sphere()
    closed = m.volume * 1e6
    # Remove the fan around one vertex and its neighbours' fans: a 12-to-18 edge hole that
    # trimesh's triangle/quad filler cannot close.
    v0 = 0
    ring = np.unique(m.faces[np.any(m.faces == v0, axis=1)])
    drop = np.any(np.isin(m.faces, ring), axis=1)
    m.update_faces(~drop)
    m.remove_unreferenced_vertices()
    res = mesh_volume(m)
    assert res.watertight
    assert any("pymeshlab" in r for r in res.repaired)
    assert res.volume_ml == pytest.approx(closed, rel=1e-3)
    assert 0 < res.patch_fraction < 0.01


def hemisphere() -> trimesh.Trimesh:
    m = sphere()
    keep = m.triangles_center[:, 1] > 0
    m.update_faces(keep)
    m.remove_unreferenced_vertices()
    return m


def test_big_hole_refused_by_default():
    with pytest.raises(ReconstructionError, match="not closed.*added"):
        mesh_volume(hemisphere())


def test_big_hole_closed_when_allowed():
    res = mesh_volume(hemisphere(), max_patch_fraction=0.5)
    # Cut along the jagged equator of the icosphere: within 1.5 % of the half ball.
    assert res.volume_ml == pytest.approx(sphere_ml() / 2, rel=0.015)
    assert res.watertight
    assert res.patch_fraction == pytest.approx(1 / 3, abs=0.03)


def test_open_mesh_without_repair_raises():
    m = sphere()
    m.update_faces(np.arange(1, len(m.faces)))
    with pytest.raises(ReconstructionError, match="not closed") as err:
        mesh_volume(m, repair=False)
    assert err.value.fix


def test_inverted_mesh():
    m = sphere()
    m.invert()
    res = mesh_volume(m)
    assert res.volume_ml == pytest.approx(m.volume * -1e6, rel=1e-9)
    assert res.volume_ml > 0
    assert any("inverted" in r for r in res.repaired)


def test_triangle_soup_is_merged():
    m = sphere(3)
    soup = trimesh.Trimesh(m.triangles.reshape(-1, 3),
                           np.arange(3 * len(m.faces)).reshape(-1, 3), process=False)
    assert not soup.is_watertight
    res = mesh_volume(soup)
    assert res.volume_ml == pytest.approx(m.volume * 1e6, rel=1e-9)
    assert any("merged" in r for r in res.repaired)


def test_two_pieces_counted_and_one_inverted_piece_flipped():
    a = sphere(3)
    b = sphere(3)
    b.apply_translation((0.2, 0, 0))
    b.invert()
    res = mesh_volume(trimesh.util.concatenate([a, b]))
    assert res.components == 2
    assert res.volume_ml == pytest.approx(2 * a.volume * 1e6, rel=1e-9)
    assert any("piece" in r for r in res.repaired)


def test_input_mesh_left_untouched():
    m = sphere(3)
    m.invert()
    faces = m.faces.copy()
    mesh_volume(m)
    assert np.array_equal(m.faces, faces)


def test_sheets_touching_along_an_edge_are_closed():
    """Two tetrahedra sharing one edge: four faces on that edge, yet every directed edge
    meets its reverse, so the union's volume is exact (what a tetrahedral graph cut gives)."""
    s = 0.01
    V = s * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0.0]])
    tet1 = trimesh.Trimesh(V[[0, 1, 2, 3]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
                           process=False)
    tet2 = trimesh.Trimesh(V[[0, 4, 5, 3]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
                           process=False)
    for t in (tet1, tet2):
        if t.volume < 0:
            t.invert()
    # one shared vertex list, so the edge 0-3 really is shared by four faces
    F = np.vstack([np.array([0, 1, 2, 3])[tet1.faces], np.array([0, 4, 5, 3])[tet2.faces]])
    mesh = trimesh.Trimesh(V, F, process=False)
    assert not mesh.is_watertight
    res = mesh_volume(mesh)
    assert res.watertight
    assert res.volume_ml == pytest.approx(2 * s**3 / 6 * 1e6, rel=1e-9)
    assert "sheets touch" in res.repaired[0]
