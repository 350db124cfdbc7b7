"""Dense MVS on an analytic scene: a textured 4 cm sphere on a textured table, 16 views.

Tolerances (the scene is ~0.2 m from the cameras, ~0.85 mm per pixel at 224 x 168):
- textured: median distance to the true surface <= 0.5 mm, 90th percentile <= 1.5 mm,
  outliers (> 3 mm) < 1 %;
- low texture (albedo contrast 0.15, noise sigma 2 in 8-bit): median <= 0.7 mm, p90 <= 2 mm,
  outliers < 3 %;
- coverage: >= 90 % of the sphere's (12 azimuth x 3 elevation) bins above the equator hold
  >= 20 points.
Measured when written: median 0.12 mm / p90 0.41 mm (textured), 0.19 / 0.61 mm (low texture).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.synth_views import SynthScene, make_scene
from vole_mvs.errors import InputError, ReconstructionError
from vole_mvs.mvs.densify import DenseCloud, densify
from vole_mvs.mvs.settings import DenseSettings

SETTINGS = DenseSettings()


@pytest.fixture(scope="module")
def scene() -> SynthScene:
    return make_scene()


@pytest.fixture(scope="module")
def cloud(scene: SynthScene) -> DenseCloud:
    return densify(scene.views, bounds=scene.bounds, settings=SETTINGS)


def _coverage(scene: SynthScene, cloud: DenseCloud, min_pts: int = 20) -> float:
    on = scene.on_sphere(cloud.points)
    P = cloud.points[on] - scene.center
    az = np.degrees(np.arctan2(P[:, 2], P[:, 0])) % 360
    el = np.degrees(np.arcsin(np.clip(P[:, 1] / np.linalg.norm(P, axis=1), -1, 1)))
    H, _, _ = np.histogram2d(az, el, bins=[np.linspace(0, 360, 13), [0, 30, 60, 90]])
    return float(np.mean(H >= min_pts))


def _check_accuracy(scene: SynthScene, cloud: DenseCloud, median_mm: float, p90_mm: float,
                    outlier_frac: float) -> None:
    assert len(cloud) > 5000
    d = scene.surface_distance(cloud.points) * 1e3
    assert np.median(d) <= median_mm, np.median(d)
    assert np.percentile(d, 90) <= p90_mm, np.percentile(d, 90)
    assert np.mean(d > 3.0) < outlier_frac, np.mean(d > 3.0)


def test_textured_accuracy_and_coverage(scene: SynthScene, cloud: DenseCloud) -> None:
    _check_accuracy(scene, cloud, median_mm=0.5, p90_mm=1.5, outlier_frac=0.01)
    assert _coverage(scene, cloud) >= 0.9
    # The table ring around the food is kept (the support plane is fitted to it).
    on_table = (np.abs(cloud.points[:, 1]) < 0.002) & ~scene.on_sphere(cloud.points)
    assert on_table.sum() > 1000
    # Labels come from the masks: sphere points are food item 1, table ring is background.
    on = scene.on_sphere(cloud.points)
    assert np.mean(cloud.labels[on] == 1) > 0.97
    assert np.mean(cloud.labels[on_table] == 0) > 0.97


def test_cloud_arrays_and_visibility(scene: SynthScene, cloud: DenseCloud) -> None:
    n = len(cloud)
    assert cloud.points.shape == (n, 3) and cloud.points.dtype == np.float64
    assert cloud.normals.shape == (n, 3) and cloud.colors.shape == (n, 3)
    assert cloud.colors.dtype == np.uint8
    assert cloud.confidence.shape == (n,) and cloud.labels.shape == (n,)
    assert np.all((cloud.confidence >= 0) & (cloud.confidence <= 1))
    off, idx = cloud.vis_offsets, cloud.vis_indices
    assert off.shape == (n + 1,) and off[0] == 0 and off[-1] == idx.size
    counts = np.diff(off)
    assert counts.min() >= 1 + SETTINGS.min_consistent
    assert idx.min() >= 0 and idx.max() < len(scene.views)
    rng = np.random.default_rng(0)
    for i in rng.choice(n, 300, replace=False):
        vis = cloud.visibility(i)
        assert len(set(vis.tolist())) == vis.size
        for j in vis:
            v = scene.views[j]
            uv, z = v.project(cloud.points[i : i + 1])
            assert z[0] > 0
            assert -1 <= uv[0, 0] <= v.width and -1 <= uv[0, 1] <= v.height
        # Normals are unit and face the reference camera.
        ref = scene.views[vis[0]]
        assert abs(np.linalg.norm(cloud.normals[i]) - 1) < 1e-5
        assert cloud.normals[i] @ (ref.center - cloud.points[i]) > 0
    on = scene.on_sphere(cloud.points)
    true_n = cloud.points[on] - scene.center
    true_n /= np.linalg.norm(true_n, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip((cloud.normals[on] * true_n).sum(1), -1, 1)))
    assert np.median(ang) < 12.0, np.median(ang)


def test_low_texture_still_accurate() -> None:
    sc = make_scene(contrast=0.15, noise_sigma=2.0, seed=3)
    cl = densify(sc.views, bounds=sc.bounds, settings=SETTINGS)
    _check_accuracy(sc, cl, median_mm=0.7, p90_mm=2.0, outlier_frac=0.03)
    assert _coverage(sc, cl) >= 0.9


def test_region_windows_keep_accuracy_and_coverage() -> None:
    """Region windows on (opt-in): the weak-texture sphere's points stay as accurate and as
    complete, on the coarse level (forced on these small views) and at full resolution."""
    sc = make_scene(n_views=16, width=320, height=240, contrast=0.15, noise_sigma=2.0, seed=3)
    for coarse in (True, False):
        st = dataclasses.replace(SETTINGS, region_window=True, coarse_to_fine=coarse,
                                 coarse_min_size=120)
        cl = densify(sc.views, bounds=sc.bounds, settings=st)
        _check_accuracy(sc, cl, median_mm=0.7, p90_mm=2.0, outlier_frac=0.03)
        assert _coverage(sc, cl) >= 0.8


def test_without_masks_and_coarse_to_fine() -> None:
    # Small views would normally skip the coarse level; force it to exercise that path.
    sc = make_scene(n_views=12, width=224, height=168, with_masks=False, seed=5)
    st = dataclasses.replace(SETTINGS, coarse_min_size=120)
    cl = densify(sc.views, bounds=sc.bounds, settings=st)
    _check_accuracy(sc, cl, median_mm=0.6, p90_mm=2.0, outlier_frac=0.02)
    assert _coverage(sc, cl) >= 0.8
    assert np.all(cl.labels == 0)


def test_deterministic_and_thread_independent() -> None:
    sc = make_scene(n_views=8, width=160, height=120, arc_deg=120, seed=7)
    st1 = dataclasses.replace(SETTINGS, workers=1)
    st2 = dataclasses.replace(SETTINGS, workers=2)
    a = densify(sc.views, bounds=sc.bounds, settings=st1)
    b = densify(sc.views, bounds=sc.bounds, settings=st2)
    assert len(a) > 1000
    for name in ("points", "normals", "colors", "vis_offsets", "vis_indices", "confidence",
                 "labels"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_ref_subset_downscale_and_progress(scene: SynthScene) -> None:
    calls: list[tuple[int, int]] = []
    # 224 px views matched at 192 px: exercises the K scaling (a half-pixel slip would bias
    # every point).
    st = dataclasses.replace(SETTINGS, max_ref_views=8, max_resolution=192)
    cl = densify(scene.views, bounds=scene.bounds, settings=st,
                 progress=lambda d, t: calls.append((d, t)))
    assert cl.stats["ref_views"] == 8
    refs = {int(cl.visibility(i)[0]) for i in range(len(cl))}
    assert len(refs) <= 8
    assert calls and calls[-1][0] == calls[-1][1]
    assert [c[0] for c in calls] == list(range(1, len(calls) + 1))
    d = scene.surface_distance(cl.points) * 1e3
    assert np.median(d) <= 0.6
    on = scene.on_sphere(cl.points)
    signed = np.linalg.norm(cl.points[on] - scene.center, axis=1) - scene.radius
    assert abs(np.median(signed)) < 0.1e-3


def test_save_and_load_ply(cloud: DenseCloud, tmp_path) -> None:
    path = tmp_path / "dense" / "points.ply"
    cloud.save_ply(path)
    assert path.exists() and not list(path.parent.glob("*.tmp"))
    back = DenseCloud.load_ply(path)
    assert len(back) == len(cloud)
    np.testing.assert_allclose(back.points, cloud.points, atol=1e-6)
    np.testing.assert_allclose(back.normals, cloud.normals, atol=1e-6)
    assert np.array_equal(back.colors, cloud.colors)
    assert np.array_equal(back.vis_offsets, cloud.vis_offsets)
    assert np.array_equal(back.vis_indices, cloud.vis_indices)
    assert np.array_equal(back.labels, cloud.labels)
    import trimesh

    pc = trimesh.load(path)
    assert len(pc.vertices) == len(cloud)


def test_subset_repacks_visibility(cloud: DenseCloud) -> None:
    keep = np.zeros(len(cloud), bool)
    keep[::3] = True
    sub = cloud.subset(keep)
    assert len(sub) == keep.sum()
    for k, i in enumerate(np.flatnonzero(keep)[:50]):
        assert np.array_equal(sub.visibility(k), cloud.visibility(i))


def test_input_errors(scene: SynthScene) -> None:
    with pytest.raises(ReconstructionError):
        densify(scene.views[:1], bounds=scene.bounds, settings=SETTINGS)
    with pytest.raises(InputError):
        densify(scene.views, bounds=(scene.bounds[1], scene.bounds[0]), settings=SETTINGS)
    with pytest.raises(InputError):
        densify(scene.views, bounds=scene.bounds,
                settings=dataclasses.replace(SETTINGS, window=6))
    bare = [dataclasses.replace(v, image=None) for v in scene.views[:3]]
    with pytest.raises(InputError):
        densify(bare, bounds=scene.bounds, settings=SETTINGS)


def test_outside_matches_the_five_compares() -> None:
    from vole_mvs.mvs.densify import _outside

    rng = np.random.default_rng(3)
    shape = (40, 60)
    hz = rng.uniform(0.5, 2.0, shape).astype(np.float32)
    mx = rng.uniform(0.0, 99.0, shape).astype(np.float32)
    my = rng.uniform(0.0, 79.0, shape).astype(np.float32)
    assert _outside(hz, mx, my, (80, 100)) is None  # all inside: no mask at all
    mx[3, 4], my[5, 6], hz[7, 8], mx[9, 10] = 99.5, -0.01, -1.0, np.float32(99.0)
    got = _outside(hz, mx, my, (80, 100))
    want = ~((hz > 0) & (mx >= 0) & (mx <= 99) & (my >= 0) & (my <= 79))
    assert got is not None and np.array_equal(got, want)
    assert got.sum() == 3  # 99.0 is the last column: inside
