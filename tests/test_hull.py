"""Visual hull: synthetic cameras, masks rasterised exactly, volumes against the exact hull.

The exact (continuous) visual hull is measured by Monte Carlo with the analytic silhouette
tests (a point is in a view's cone iff its projection is inside the object's exact outline),
so the comparison isolates the carving from the shape's own concavities.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.hull import carve_visual_hull
from vole_mvs.mvs.settings import HullSettings
from vole_mvs.mvs.views import View

W, H, F = 320, 240, 300.0  # 1 px is about 1.2 mm at 35 cm


@dataclass
class Plane:
    normal: np.ndarray
    offset: float


TABLE = Plane(np.array([0.0, 1.0, 0.0]), 0.0)


def look_at(C, target):
    z = np.asarray(target, float) - C
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0])
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    R = np.stack([np.cross(y, z), y, z])
    return R, -R @ C


def ring(target, radius, elevations_deg, per_ring, seed=0):
    """Cameras on rings around `target`, aimed near it (a few mm of jitter, like a phone)."""
    rng = np.random.default_rng(seed)
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])
    cams = []
    for j, el in enumerate(np.radians(elevations_deg)):
        for i in range(per_ring):
            az = 2 * np.pi * (i + 0.5 * j) / per_ring
            C = np.asarray(target) + radius * np.array(
                [np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])
            R, t = look_at(C, np.asarray(target) + rng.normal(0, 0.005, 3))
            cams.append((K, R, t))
    return cams


class Sphere:
    def __init__(self, centre, r):
        self.centre, self.r = np.asarray(centre, float), r

    def inside_cone(self, K, R, t, P):
        """Which points P (N, 3) lie in the cone of rays from the camera that hit the sphere."""
        C = -R.T @ t
        to = self.centre - C
        dist = np.linalg.norm(to)
        d = P - C
        cos = d @ to / (dist * np.linalg.norm(d, axis=1))
        return cos >= np.sqrt(1 - (self.r / dist) ** 2)

    def mask(self, K, R, t):
        ys, xs = np.mgrid[0:H, 0:W]
        pix = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3).astype(float)
        C = -R.T @ t
        rays = (R.T @ (np.linalg.inv(K) @ pix.T)).T  # world directions through pixel centres
        return self.inside_cone(K, R, t, C + rays).reshape(H, W)

    @property
    def volume_ml(self):
        return 4 / 3 * np.pi * self.r**3 * 1e6


class Box:
    """A box standing on the table (y = 0), turned about the vertical axis."""

    def __init__(self, centre_xz, size, yaw_deg):
        a = size / 2
        corners = np.array([[x, y, z] for x in (-a, a) for y in (0, size) for z in (-a, a)])
        c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
        Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        self.verts = corners @ Ry.T + np.array([centre_xz[0], 0.0, centre_xz[1]])
        self.centre = self.verts.mean(0)
        self.size = size

    def outline(self, K, R, t):
        Xc = (R @ self.verts.T).T + t
        uv = Xc[:, :2] / Xc[:, 2:] @ K[:2, :2].T + K[:2, 2]
        return cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(float)

    @staticmethod
    def _in_polygon(poly, uv):
        pos = np.ones(len(uv), bool)
        neg = np.ones(len(uv), bool)
        for a, b in zip(poly, np.roll(poly, -1, 0), strict=True):
            cr = (b[0] - a[0]) * (uv[:, 1] - a[1]) - (b[1] - a[1]) * (uv[:, 0] - a[0])
            pos &= cr >= 0
            neg &= cr <= 0
        return pos | neg

    def inside_cone(self, K, R, t, P):
        Xc = (R @ P.T).T + t
        uv = Xc[:, :2] / Xc[:, 2:] @ K[:2, :2].T + K[:2, 2]
        return (Xc[:, 2] > 0) & self._in_polygon(self.outline(K, R, t), uv)

    def mask(self, K, R, t):
        ys, xs = np.mgrid[0:H, 0:W]
        uv = np.stack([xs.ravel(), ys.ravel()], 1).astype(float)
        return self._in_polygon(self.outline(K, R, t), uv).reshape(H, W)

    @property
    def volume_ml(self):
        return self.size**3 * 1e6


def render(cams, objects):
    """Label images, nearer object painted over farther (objects are convex and apart)."""
    views = []
    for i, (K, R, t) in enumerate(cams):
        C = -R.T @ t
        m = np.zeros((H, W), np.uint8)
        order = sorted(objects.items(), key=lambda kv: -np.linalg.norm(kv[1].centre - C))
        for label, obj in order:
            m[obj.mask(K, R, t)] = label
        views.append(View(name=f"v{i:02d}", K=K, R=R, t=t, width=W, height=H, mask=m))
    return views


def exact_hull_ml(obj, cams, lo, hi, n=300_000, seed=1, plane=None):
    rng = np.random.default_rng(seed)
    P = lo + rng.random((n, 3)) * (hi - lo)
    if plane is not None:
        P = P[P @ plane.normal + plane.offset >= 0]
    for K, R, t in cams:
        P = P[obj.inside_cone(K, R, t, P)]
    return len(P) / n * np.prod(hi - lo) * 1e6


@pytest.fixture(scope="module")
def sphere_scene():
    sph = Sphere((0.0, 0.05, 0.0), 0.04)
    cams = ring(sph.centre, 0.35, (-20, 15, 50), 8)
    lo, hi = sph.centre - 1.1 * sph.r, sph.centre + 1.1 * sph.r
    return sph, cams, render(cams, {1: sph}), exact_hull_ml(sph, cams, lo, hi)


def test_sphere_matches_exact_hull(sphere_scene):
    sph, cams, views, exact = sphere_scene
    t0 = time.perf_counter()
    res = carve_visual_hull(views, label=1, settings=HullSettings(resolution=80))
    seconds = time.perf_counter() - t0
    print(f"\nsphere: {len(views)} views {W}x{H}, grid {res.grid_shape}: {seconds:.2f} s, "
          f"{res.volume_ml:.2f} mL vs exact hull {exact:.2f} mL "
          f"({100 * (res.volume_ml / exact - 1):+.2f} %), sphere {sph.volume_ml:.2f} mL")
    # Measured -0.9 %: the pixelated masks' silhouettes wobble by a fraction of a pixel and
    # the hull keeps the minimum over views.
    assert res.volume_ml == pytest.approx(exact, rel=0.02)
    assert -0.02 < res.volume_ml / sph.volume_ml - 1 < 0.03
    assert res.mesh.is_watertight and res.mesh.is_winding_consistent
    assert res.mesh.volume * 1e6 == pytest.approx(res.volume_ml, rel=1e-9)
    assert res.stats["fractional_volume_ml"] == pytest.approx(res.volume_ml, rel=0.01)
    assert not res.stats["touches_bounds"]
    assert np.allclose(res.mesh.centroid, sph.centre, atol=1e-3)
    assert res.voxel_size_m == pytest.approx((res.bounds[1] - res.bounds[0]).max() / 80)
    # The default bounds hug the item: the sphere spans most of them.
    assert np.all(res.bounds[1] - res.bounds[0] < 2.6 * sph.r)


def test_min_fraction_survives_one_bad_mask(sphere_scene):
    sph, cams, views, exact = sphere_scene
    bad = [View(**{**v.__dict__, "mask": v.mask.copy()}) for v in views]
    bad[5].mask[: H // 2] = 0  # a segmentation that lost the top half of the item
    s = HullSettings(resolution=64)
    strict = carve_visual_hull(bad, label=1, settings=s)
    tolerant = carve_visual_hull(bad, label=1, settings=HullSettings(resolution=64,
                                                                      min_fraction=0.95))
    assert strict.volume_ml < 0.8 * exact
    assert tolerant.volume_ml == pytest.approx(exact, rel=0.03)


def test_box_on_table():
    box = Box((0.0, 0.0), 0.05, yaw_deg=20)
    cams = ring((0.0, 0.025, 0.0), 0.35, (15, 40, 65), 8)
    views = render(cams, {1: box})
    lo, hi = np.array([-0.045, 0.0, -0.045]), np.array([0.045, 0.07, 0.045])
    exact = exact_hull_ml(box, cams, lo, hi, plane=TABLE)
    t0 = time.perf_counter()
    res = carve_visual_hull(views, label=1, plane=TABLE, settings=HullSettings(resolution=80))
    seconds = time.perf_counter() - t0
    print(f"\nbox: {seconds:.2f} s, {res.volume_ml:.2f} mL vs exact hull {exact:.2f} mL "
          f"({100 * (res.volume_ml / exact - 1):+.2f} %), box {box.volume_ml:.2f} mL")
    assert res.volume_ml == pytest.approx(exact, rel=0.02)
    # 24 views leave wedges along the box's top edges that no silhouette removes (+8.5 %).
    assert box.volume_ml < exact < 1.12 * box.volume_ml
    assert res.mesh.is_watertight
    # Closed flat on the table, not below it.
    assert res.mesh.vertices[:, 1].min() > -res.voxel_size_m
    assert res.mesh.vertices[:, 1].min() < res.voxel_size_m
    # Without the table the cameras, all above it, cannot carve a wedge beneath the box.
    loose = carve_visual_hull(views, label=1, settings=HullSettings(resolution=48))
    assert loose.mesh.vertices[:, 1].min() < -0.003
    assert loose.volume_ml > res.volume_ml


def test_label_selection_with_occluding_items():
    sph = Sphere((-0.045, 0.03, 0.0), 0.03)
    box = Box((0.045, 0.0), 0.04, yaw_deg=30)
    cams = ring((0.0, 0.03, 0.0), 0.4, (15, 40, 65), 8)
    views = render(cams, {1: sph, 2: box})
    box_alone = exact_hull_ml(box, cams, np.array([0.01, 0.0, -0.035]),
                              np.array([0.08, 0.05, 0.035]), plane=TABLE)
    sph_alone = exact_hull_ml(sph, cams, sph.centre - 1.1 * sph.r, sph.centre + 1.1 * sph.r,
                              plane=TABLE)
    s = HullSettings(resolution=64)
    r1 = carve_visual_hull(views, label=1, plane=TABLE, settings=s)
    r2 = carve_visual_hull(views, label=2, plane=TABLE, settings=s)
    assert np.allclose(r1.mesh.centroid, sph.centre, atol=2e-3)
    assert np.allclose(r2.mesh.centroid[[0, 2]], box.centre[[0, 2]], atol=2e-3)
    assert r1.volume_ml == pytest.approx(sph_alone, rel=0.03)
    assert r2.volume_ml == pytest.approx(box_alone, rel=0.03)
    # Treating the other item as background lets the sphere, where it hides the box, carve
    # the box away.
    strict = carve_visual_hull(views, label=2, plane=TABLE,
                               settings=HullSettings(resolution=64, other_labels_occlude=False))
    assert strict.volume_ml < r2.volume_ml
    with pytest.raises(ReconstructionError, match="label 3"):
        carve_visual_hull(views, label=3, settings=s)


def test_item_running_off_the_frame():
    sph = Sphere((0.0, 0.05, 0.0), 0.04)
    # At 12 cm the sphere runs off the top or bottom of a few frames: those views must not
    # carve beyond the frame.
    cams = ring(sph.centre, 0.12, (-20, 15, 50), 8)
    views = render(cams, {1: sph})
    cut = sum(bool(v.mask[0].any() or v.mask[-1].any()) for v in views)
    assert 0 < cut < len(views)
    exact = exact_hull_ml(sph, cams, sph.centre - 1.1 * sph.r, sph.centre + 1.1 * sph.r)
    res = carve_visual_hull(views, label=1, settings=HullSettings(resolution=64))
    assert res.volume_ml == pytest.approx(exact, rel=0.02)
    assert res.stats["views_complete"] == len(views) - cut
    # At 10 cm it is cut in every frame: nothing bounds it above and below.
    cams = ring(sph.centre, 0.10, (-20, 15, 50), 8)
    with pytest.raises(ReconstructionError, match="not enclosed"):
        carve_visual_hull(render(cams, {1: sph}), label=1, settings=HullSettings(resolution=32))
