"""Delaunay + graph-cut meshing on analytic shapes with known volume.

Points are sampled uniformly on the true surface with 0.5 mm Gaussian noise; a point's
visibility is the set of cameras in front of it (and, for the torus, not hidden by the
torus itself), as a dense stage would report.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.meshing import (
    MeshStats,
    closed_surface,
    footprint_points,
    graphcut_mesh,
    visibility_pairs,
)
from vole_mvs.mvs.settings import MeshSettings
from vole_mvs.mvs.support import Plane, fit_support_plane
from vole_mvs.mvs.views import View

NOISE = 0.0005


def look_at(eye, target=(0.0, 0.0, 0.0), name="v") -> View:
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    return View(name=name, K=K, R=R, t=-R @ eye, width=640, height=480)


def ring(n, radius, heights, target=(0.0, 0.0, 0.0)):
    """n cameras on a circle, cycling through ``heights``, aimed at ``target``."""
    return [
        look_at(
            [
                radius * np.cos(2 * np.pi * i / n),
                heights[i % len(heights)],
                radius * np.sin(2 * np.pi * i / n),
            ],
            target,
            name=f"v{i}",
        )
        for i in range(n)
    ]


def front_visibility(P, N, views):
    C = np.array([v.center for v in views])
    return [np.flatnonzero((C - p) @ n > 0) for p, n in zip(P, N, strict=True)]


def sphere(rng, n, r, centre=(0.0, 0.0, 0.0)):
    N = rng.normal(size=(n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return np.asarray(centre) + r * N + rng.normal(scale=NOISE, size=(n, 3)), N


@pytest.fixture(scope="module")
def sphere_case():
    rng = np.random.default_rng(0)
    r = 0.05
    P, N = sphere(rng, 6000, r)
    views = ring(20, 0.3, (0.1, -0.1))
    return P, front_visibility(P, N, views), views, 4 / 3 * np.pi * r**3


def test_sphere_closed_and_accurate(sphere_case):
    P, vis, views, true_volume = sphere_case
    stats = MeshStats()
    mesh = graphcut_mesh(P, vis, views, plane=None, settings=MeshSettings(), stats=stats)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert mesh.euler_number == 2  # one sphere-like shell
    assert abs(mesh.volume / true_volume - 1) < 0.03  # measured: +0.1 %
    # The surface interpolates the points: every vertex is a sample, within the noise.
    radii = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(radii - 0.05).max() < 6 * NOISE
    assert stats.rays_dropped < 0.02 * stats.rays
    assert set(stats.seconds) >= {"delaunay", "walk_front", "walk_back", "graphcut", "total"}


def test_visibility_forms_agree(sphere_case):
    P, vis, views, _ = sphere_case
    P, vis = P[:2000], vis[:2000]
    counts = np.array([len(v) for v in vis])
    offsets = np.concatenate([[0], np.cumsum(counts)])
    csr = (offsets, np.concatenate(vis))
    matrix = np.zeros((len(P), len(views)), dtype=bool)
    for i, v in enumerate(vis):
        matrix[i, v] = True
    pi_l, vi_l = visibility_pairs(vis, len(P))
    pi_c, vi_c = visibility_pairs(csr, len(P))
    assert np.array_equal(pi_l, pi_c) and np.array_equal(vi_l, vi_c)
    volumes = [graphcut_mesh(P, v, views).volume for v in (vis, csr, matrix)]
    assert volumes[0] == pytest.approx(volumes[1], rel=1e-12)
    assert volumes[0] == pytest.approx(volumes[2], rel=1e-12)
    with pytest.raises(ValueError):
        visibility_pairs(vis[:-1], len(P))


@pytest.fixture(scope="module")
def dome_case():
    """Hemisphere r = 5 cm standing on the table y = 0; no point on its (unseen) bottom."""
    rng = np.random.default_rng(1)
    r = 0.05
    P, N = sphere(rng, 12000, r)
    up = (P[:, 1] > 0) & (N[:, 1] > 0)
    P, N = P[up], N[up]
    views = ring(16, 0.3, (0.08, 0.2))
    vis = front_visibility(P, N, views)
    # Table around the dome, for the plane fit; a few of its points next to the dome's foot
    # leak through the masks into the food points, as they do in real captures.
    a = rng.uniform(0, 2 * np.pi, 4000)
    rad = r + 0.003 + rng.uniform(0, 0.12, 4000)
    table = np.c_[rad * np.cos(a), rng.normal(scale=NOISE, size=4000), rad * np.sin(a)]
    leak = table[rad < r + 0.01][:100]
    leak_vis = front_visibility(leak, np.tile([0.0, 1.0, 0.0], (len(leak), 1)), views)
    return P, vis, views, table, leak, leak_vis, 2 / 3 * np.pi * r**3


def test_dome_closed_on_the_support_plane(dome_case):
    P, vis, views, table, leak, leak_vis, true_volume = dome_case
    C = np.array([v.center for v in views])
    plane = fit_support_plane(table, cameras=C)
    stats = MeshStats()
    mesh = graphcut_mesh(np.concatenate([P, leak]), vis + leak_vis, views, plane=plane, stats=stats)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert abs(mesh.volume / true_volume - 1) < 0.03  # measured: -0.2 %
    assert stats.plane_points > 500
    # Flat bottom exactly on the plane, facing down; nothing below it.
    h = plane.signed_distance(mesh.vertices)
    assert h.min() > -1e-9
    on_plane = np.all(np.abs(h[mesh.faces]) < 1e-9, axis=1)
    bottom_normals = mesh.face_normals[on_plane]
    assert np.all(bottom_normals @ plane.normal < -0.999)
    # The bottom covers the dome's foot (area π r²) up to the footprint's shrink margin.
    assert 0.85 < mesh.area_faces[on_plane].sum() / (np.pi * 0.05**2) <= 1.0
    # The leaked table points (and the dome's own foot) go with the plane margin.
    margin = MeshSettings().plane_margin
    assert stats.points_used == (plane.signed_distance(P) >= margin).sum()


@pytest.fixture(scope="module")
def torus_case():
    rng = np.random.default_rng(2)
    R, r, n = 0.04, 0.015, 5000
    # Uniform on the surface: accept angle v with probability ∝ the local ring radius.
    u = rng.uniform(0, 2 * np.pi, 4 * n)
    v = rng.uniform(0, 2 * np.pi, 4 * n)
    keep = rng.uniform(0, 1, 4 * n) < (R + r * np.cos(v)) / (R + r)
    u, v = u[keep][:n], v[keep][:n]
    P = np.c_[(R + r * np.cos(v)) * np.cos(u), r * np.sin(v), (R + r * np.cos(v)) * np.sin(u)]
    N = np.c_[np.cos(v) * np.cos(u), np.sin(v), np.cos(v) * np.sin(u)]
    P = P + rng.normal(scale=NOISE, size=P.shape)
    views = ring(16, 0.3, (0.15, -0.15)) + ring(4, 0.05, (0.3, -0.3))
    C = np.array([c.center for c in views])

    def solid(X):
        q = np.hypot(X[..., 0], X[..., 2]) - R
        return q * q + X[..., 1] ** 2 < r * r

    # Occlusion by the torus itself, by sampling each segment point → camera.
    ts = np.linspace(0.0, 1.0, 120)[1:]
    vis = []
    for p, nn in zip(P, N, strict=True):
        front = np.flatnonzero((C - p) @ nn > 0)
        seg = C[front] - p
        samples = p + seg[:, None, :] * ts[None, :, None]
        far_enough = ts[None, :] * np.linalg.norm(seg, axis=1)[:, None] > 0.002
        vis.append(front[~(solid(samples) & far_enough).any(axis=1)])
    return P, vis, views, 2 * np.pi**2 * R * r * r


def test_torus_keeps_its_hole(torus_case):
    P, vis, views, true_volume = torus_case
    mesh = graphcut_mesh(P, vis, views)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.euler_number == 0  # genus 1
    assert not mesh.contains([[0.0, 0.0, 0.0]])[0]  # the hole's centre is outside
    assert mesh.contains([[0.04, 0.0, 0.0]])[0]  # the tube's core is inside
    assert abs(mesh.volume / true_volume - 1) < 0.05  # measured: +0.5 %


def test_no_points_or_no_evidence_raises():
    views = ring(8, 0.3, (0.1,))
    with pytest.raises(ReconstructionError):
        graphcut_mesh(np.zeros((0, 3)), [], views)
    rng = np.random.default_rng(5)
    P, _ = sphere(rng, 200, 0.05)
    with pytest.raises(ReconstructionError):
        graphcut_mesh(P, [np.zeros(0, dtype=int)] * len(P), views)  # nobody saw them
    with pytest.raises(ReconstructionError):
        plane = Plane(np.array([0.0, 1.0, 0.0]), -1.0)  # everything is under the table
        graphcut_mesh(P, [np.arange(8)] * len(P), views, plane=plane)
    flat = np.c_[rng.uniform(size=(100, 2)), np.zeros(100)]
    with pytest.raises(ReconstructionError):
        graphcut_mesh(flat, [np.arange(8)] * len(flat), views)  # no volume to enclose


def test_outliers_do_not_leave_islands(sphere_case):
    P, vis, views, true_volume = sphere_case
    rng = np.random.default_rng(6)
    outliers = rng.uniform(-0.08, 0.08, size=(200, 3))
    out_vis = [rng.choice(len(views), size=3, replace=False) for _ in outliers]
    mesh = graphcut_mesh(np.concatenate([P, outliers]), vis + out_vis, views)
    assert mesh.is_watertight and mesh.euler_number == 2
    assert abs(mesh.volume / true_volume - 1) < 0.03


def _grid_delaunay():
    rng = np.random.default_rng(7)
    g = np.stack(np.meshgrid(*[np.arange(6.0)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    return Delaunay(g + rng.uniform(-0.2, 0.2, size=g.shape))


def _pair(tri, shared):
    """Two cells sharing exactly ``shared`` vertices and no facet."""
    S = np.sort(tri.simplices, axis=1)
    for a in range(0, len(S), 7):
        common = (S[a][None, :, None] == S[:, None, :]).any(axis=2).sum(axis=1)
        for b in np.flatnonzero(common == shared):
            if b != a:
                return a, b
    raise AssertionError("no such pair")


@pytest.mark.parametrize("shared", [1, 2])
def test_pinched_cells_give_a_watertight_surface(shared):
    tri = _grid_delaunay()
    a, b = _pair(tri, shared)
    inside = np.zeros(len(tri.simplices), dtype=bool)
    inside[[a, b]] = True
    stats = MeshStats()
    mesh = closed_surface(
        tri, inside, settings=MeshSettings(min_component_fraction=0.0), stats=stats
    )
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    if shared == 1:
        assert stats.vertices_split == 1 and len(mesh.faces) == 8  # two tetrahedra, apart
    else:
        assert stats.nonmanifold_edges_fixed >= 1  # the cells around the edge were filled


def test_footprint_keeps_a_ring_hole():
    rng = np.random.default_rng(8)
    a = rng.uniform(0, 2 * np.pi, 6000)
    rad = rng.uniform(0.025, 0.055, 6000)
    P = np.c_[rad * np.cos(a), rng.uniform(0.003, 0.03, 6000), rad * np.sin(a)]
    plane = Plane(np.array([0.0, 1.0, 0.0]), 0.0)
    fp = footprint_points(P, plane, 0.002)
    assert np.allclose(fp[:, 1], 0.0)
    r_fp = np.hypot(fp[:, 0], fp[:, 2])
    assert r_fp.min() > 0.024 and r_fp.max() < 0.055
    # One point per 2 mm cell; the region is shrunk by about a cell on either edge.
    area = len(fp) * 0.002**2
    assert area == pytest.approx(np.pi * (0.053**2 - 0.027**2), rel=0.05)


def test_table_points_carve_the_undercut_of_a_ball():
    """A ball touching the table: only rays to the table under its bulge can tell that the
    space there is empty; without them the cut fills it like a visual hull would."""
    rng = np.random.default_rng(9)
    r = 0.04
    c = np.array([0.0, r, 0.0])
    views = ring(16, 0.3, (0.1, 0.25))
    C = np.array([v.center for v in views])
    P, N = sphere(rng, 5000, r, centre=c)
    vis = front_visibility(P, N, views)
    keep = np.array([len(v) >= 2 for v in vis]) & (P[:, 1] > 0.0005)
    P, vis = P[keep], [v for v, k in zip(vis, keep, strict=True) if k]
    a = rng.uniform(0, 2 * np.pi, 4000)
    rho = np.sqrt(rng.uniform(0, 0.1**2, 4000))
    table = np.c_[rho * np.cos(a), np.zeros(4000), rho * np.sin(a)]
    # Table point → camera segments that miss the ball (analytic ray–sphere test).
    d = C[None, :, :] - table[:, None, :]
    length = np.linalg.norm(d, axis=2)
    d /= length[..., None]
    oc = (table - c)[:, None, :]
    b = np.einsum("tcj,tcj->tc", d, oc)
    disc = b * b - (np.einsum("tcj,tcj->tc", oc, oc) - r * r)
    t_hit = -b - np.sqrt(np.maximum(disc, 0))
    seen = ~((disc > 0) & (t_hit > 0) & (t_hit < length))
    t_vis = [np.flatnonzero(s) for s in seen]
    table[:, 1] += rng.normal(scale=NOISE, size=len(table))
    plane = fit_support_plane(table, cameras=C)
    true_volume = 4 / 3 * np.pi * r**3

    stats = MeshStats()
    mesh = graphcut_mesh(P, vis, views, plane=plane, support=(table, t_vis), stats=stats)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert abs(mesh.volume / true_volume - 1) < 0.03  # measured: +0.1 %
    assert stats.support_points > 300
    assert plane.signed_distance(mesh.vertices).min() < 1e-6  # still standing on the table
    # Without them the unseen space under the bulge can only be filled, never carved
    # (measured: +1.7 % here, +5 % with 9k points).
    filled = graphcut_mesh(P, vis, views, plane=plane)
    assert filled.volume > mesh.volume


def test_large_clouds_stay_watertight():
    """Vertex indices past 46341 overflow int32 edge keys (a * n + b): a regression test."""
    rng = np.random.default_rng(5)
    P, N = sphere(rng, 52000, 0.05)
    views = ring(12, 0.3, (0.1, -0.1))
    mesh = graphcut_mesh(P, front_visibility(P, N, views), views, settings=MeshSettings())
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert abs(mesh.volume / (4 / 3 * np.pi * 0.05**3) - 1) < 0.02


def test_sigma_is_never_below_the_points_scatter():
    """σ is the larger of the spacing and the measured scatter (noise_factor 1): with 2 mm
    noise on points ~1 mm apart it is the scatter; at 0 it is the spacing."""
    rng = np.random.default_rng(1)
    r, noise = 0.03, 0.002
    n = rng.normal(size=(12000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pts = r * n + rng.normal(scale=noise, size=(len(n), 1)) * n
    views = ring(20, 0.2, (0.07, -0.07))
    vis = front_visibility(pts, n, views)
    on, off = MeshStats(), MeshStats()
    graphcut_mesh(pts, vis, views, plane=None, settings=MeshSettings(noise_factor=1.0), stats=on)
    graphcut_mesh(pts, vis, views, plane=None, settings=MeshSettings(noise_factor=0.0),
                  stats=off)
    assert on.point_noise == pytest.approx(noise, rel=0.25)  # read through a 6 mm ball
    assert on.sigma == pytest.approx(on.point_noise) and on.sigma > 1.3 * off.sigma
    assert off.point_noise == 0.0 and off.sigma < 0.0012  # the spacing
