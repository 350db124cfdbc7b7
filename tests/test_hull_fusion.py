"""Graph cut + visual hull fusion on synthetic solids with known volumes."""

import numpy as np
import pytest
import trimesh

from vole_mvs.mvs.hull_fusion import SeenPoints, fuse
from vole_mvs.mvs.settings import FusionSettings
from vole_mvs.mvs.support import Plane
from vole_mvs.mvs.voxels import Grid, coarse_surface, occupancy, surface


def _unseen(points):
    """Points that no view saw: no free-space evidence."""
    return SeenPoints(points, np.zeros_like(points), np.zeros(len(points) + 1, np.int64),
                      np.zeros(0, np.int32))

R = 0.03
CUT = 0.022
"""The ball's centre height: it stands on a flat 8 mm below its equator."""


def standing_ball() -> trimesh.Trimesh:
    """A ball of radius R whose lowest R - CUT is cut off by the table (y = 0)."""
    a0 = np.arcsin(-CUT / R)
    a = np.linspace(a0, np.pi / 2, 60)
    profile = np.vstack([[0.0, 0.0], np.stack([R * np.cos(a), CUT + R * np.sin(a)], 1)])
    profile[-1, 0] = 0.0
    mesh = trimesh.creation.revolve(profile, sections=96)  # about z, profile (radius, z)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def volume_above(mesh: trimesh.Trimesh, y: float) -> float:
    grid = Grid.around(*mesh.bounds, 0.0004)
    occ = occupancy(mesh, grid)
    return float(occ[:, grid.axes()[1] > y].sum() * grid.h**3)


def chord_cut(true: trimesh.Trimesh) -> trimesh.Trimesh:
    """What the graph cut makes of it when no points lie below the equator: the convex hull
    of the upper half and its footprint on the table, a chord where the lower bulge was."""
    up = true.vertices[true.vertices[:, 1] >= CUT]
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    foot = np.stack([0.019 * np.cos(ang), np.zeros_like(ang), 0.019 * np.sin(ang)], axis=1)
    return trimesh.convex.convex_hull(np.vstack([up, foot]))


def plane() -> Plane:
    return Plane(normal=np.array([0.0, 1.0, 0.0]), offset=0.0)


def test_occupancy_and_surface_keep_the_volume():
    true = standing_ball()
    grid = Grid.around(*true.bounds, 0.0005)
    occ = occupancy(true, grid)
    assert occ.sum() * grid.h**3 == pytest.approx(true.volume, rel=0.003)
    mesh = surface(occ, grid)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(true.volume, rel=0.005)


def test_underside_band_comes_from_the_hull():
    true = standing_ball()
    gc = chord_cut(true)
    assert gc.volume < 0.93 * true.volume  # the chord loses the band under the equator
    hull = true.copy()
    hull.apply_scale(1.005)  # a visual hull is a little larger than the food
    food = true.vertices[true.vertices[:, 1] >= CUT]
    r = fuse(gc, hull, [], plane(), food, _unseen(food))
    assert r.mesh.is_watertight
    assert r.added_ml > 0.7 * (true.volume - gc.volume) * 1e6
    assert r.mesh.volume == pytest.approx(true.volume, rel=0.02)
    # nothing is added above the equator: the hull's top is left to the cut
    assert volume_above(r.mesh, CUT + 0.002) == pytest.approx(
        volume_above(gc, CUT + 0.002), rel=0.01)


def test_coarse_surface_keeps_the_volume_of_flat_and_round_items():
    """Meshing at twice the voxel size: a quarter of the faces, closed, and the volume of
    the fine mesh; a flat item's faces stay put (sampling every second voxel of the blurred
    grid instead measured +3.2 % against the fine mesh on the slab, coarse −0.3 %)."""
    slab = trimesh.creation.box([0.08, 0.01, 0.08])  # a cookie, faces along the grid
    for solid in (slab, standing_ball()):
        grid = Grid.around(*solid.bounds, 0.0006)
        occ = occupancy(solid, grid)
        fine, coarse = surface(occ, grid), coarse_surface(occ, grid)
        assert coarse.is_watertight and coarse.is_winding_consistent
        assert len(coarse.faces) < 0.3 * len(fine.faces)
        assert coarse.volume == pytest.approx(fine.volume, rel=0.004)


def test_a_mesh_over_the_face_budget_is_meshed_coarser():
    """Over the refinement's face budget the fused grid is meshed at twice the voxel size:
    a quarter of the faces, closed, and the volume of the full-resolution mesh."""
    true = standing_ball()
    gc = chord_cut(true)
    food = true.vertices[true.vertices[:, 1] >= CUT]
    full = fuse(gc, true, [], plane(), food, _unseen(food))
    coarse = fuse(gc, true, [], plane(), food, _unseen(food),
                max_faces=len(full.mesh.faces) - 1)
    assert "coarse_mesh" not in full.stats and coarse.stats["coarse_mesh"]
    assert coarse.mesh.is_watertight
    assert len(coarse.mesh.faces) < 0.3 * len(full.mesh.faces)
    assert coarse.mesh.volume == pytest.approx(full.mesh.volume, rel=0.003)
    assert coarse.added_ml == full.added_ml  # the same voxels: only the meshing differs
    same = fuse(gc, true, [], plane(), food, _unseen(food), max_faces=len(full.mesh.faces))
    assert len(same.mesh.faces) == len(full.mesh.faces)


def test_unsupported_cut_outside_the_hull_is_removed():
    true = standing_ball()
    blob = trimesh.creation.box(extents=[0.01, 0.008, 0.01])
    blob.apply_translation([R + 0.01, 0.004, 0])  # filled from priors beside the food
    gc = trimesh.util.concatenate([true, blob])  # two closed pieces: still a closed surface
    food = true.vertices
    r = fuse(gc, true, [], plane(), food, _unseen(food))
    assert r.removed_ml == pytest.approx(blob.volume * 1e6, rel=0.15)
    assert r.mesh.volume == pytest.approx(true.volume, rel=0.01)


def test_cut_outside_the_hull_near_points_stays():
    """Masks a few pixels tight shrink the hull; the well-observed surface is kept."""
    true = standing_ball()
    hull = true.copy()
    hull.apply_transform(np.diag([0.97, 1.0, 0.97, 1.0]))  # silhouettes ~1 mm too tight
    food = true.vertices
    r = fuse(true, hull, [], plane(), food, _unseen(food),
             FusionSettings(support_radius_m=0.003))
    assert r.mesh.volume == pytest.approx(true.volume, rel=0.01)


def _camera_above(height: float):
    from vole_mvs.mvs.views import View

    # looking straight down: camera x = world x, camera y = world z, camera z = -world y
    R = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    c = np.array([0.0, height, 0.0])
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    return View("top.jpg", K, R, -R @ c, 640, 480)


def test_fill_seen_adds_only_what_no_view_sees_through():
    """With ``fill_seen`` a hull voxel in front of a point some view saw stays out."""
    gc = trimesh.creation.box(extents=[0.04, 0.02, 0.04])
    gc.apply_translation([0, 0.01, 0])
    tent = trimesh.creation.box(extents=[0.04, 0.03, 0.04])  # the hull: 1 cm higher
    tent.apply_translation([0, 0.015, 0])
    g = np.linspace(-0.0195, 0.0195, 40)
    top = np.stack(np.meshgrid(g, [0.02], g, indexing="ij"), -1).reshape(-1, 3)
    normals = np.tile([0.0, 1.0, 0.0], (len(top), 1))
    seen = (np.arange(len(top) + 1, dtype=np.int64), np.zeros(len(top), np.int32))
    views = [_camera_above(0.3)]
    on = FusionSettings(fill_seen=True, carve_margin_m=0.001)
    r = fuse(gc, tent, views, plane(), top, SeenPoints(top, normals, *seen), on)
    layer = (tent.volume - gc.volume) * 1e6
    # the 1 cm layer above the seen top is free but for the 1 mm margin and the rim
    assert r.added_ml < 0.25 * layer
    unseen = (np.zeros(len(top) + 1, np.int64), np.zeros(0, np.int32))
    r = fuse(gc, tent, views, plane(), top, SeenPoints(top, normals, *unseen), on)
    assert r.added_ml == pytest.approx(layer, rel=0.1)
    assert r.mesh.volume == pytest.approx(tent.volume, rel=0.03)


@pytest.mark.parametrize("cut_ml_ratio", [0.3, 0.9, 1.4])
def test_auto_keeps_the_fused_mesh_whatever_the_cut_to_hull_ratio(cut_ml_ratio):
    """A flat item's hull can be twice the food, a leaking cut larger than the hull: the
    volumes' ratio says something is off, not which is right, so auto warns and keeps the
    fused mesh (the hull only where there is no cut at all)."""
    from types import SimpleNamespace

    from vole_mvs.mvs.item_volume import choose
    from vole_mvs.volume import mesh_volume

    box = trimesh.creation.box([0.05, 0.05, 0.05])
    hull = SimpleNamespace(volume_ml=mesh_volume(box).volume_ml)
    cut = mesh_volume(box.copy().apply_scale(cut_ml_ratio ** (1 / 3)))
    fused = mesh_volume(box.copy().apply_scale(0.95))
    warnings: list[str] = []
    method, res = choose("auto", cut, fused, hull, {}, warnings, 1)
    assert method == "fused" and res is fused
    assert bool(warnings) == (not 0.5 <= cut_ml_ratio <= 1.05)
    assert choose("auto", None, None, hull, {}, [], 1) == ("hull", None)
    assert choose("graphcut", cut, fused, hull, {}, [], 1) == ("graphcut", cut)
