"""The observability floor (benchmarks/observability.py) on solids whose unseen space has a
closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from benchmarks.observability import (
    _grid,
    hidden_space,
    lowest_elevation_deg,
    measure,
    section_lines,
    twin_floor_pct,
)
from tools.render_scene import look_at

A, Z0, T, POST = 0.04, 0.02, 0.005, 0.002
"""Square slab side, height of its underside, thickness, and its post's side (metres)."""


def _ring(elevation_deg: float, radius: float = 20.0, step_deg: float = 5.0):
    """Far cameras all round at one elevation, looking at the origin: their rays reach the
    solid at very nearly that elevation. Azimuths include the slab's edge normals."""
    el = math.radians(elevation_deg)
    poses = [look_at(radius * np.array([math.cos(el) * math.cos(az), math.sin(el),
                                        math.cos(el) * math.sin(az)]), np.zeros(3))
             for az in np.radians(np.arange(0, 360, step_deg))]
    f = 640 / 2 / math.tan(math.radians(0.5))  # a 1° field of view holds the solid
    return np.stack(poses), np.array([[f, 0, 320], [0, f, 240], [0, 0, 1.0]]), (640, 480)


def _slab_on_post() -> trimesh.Trimesh:
    slab = trimesh.creation.box([A, T, A])
    slab.apply_translation([0, Z0 + T / 2, 0])
    post = trimesh.creation.box([POST, Z0 - 1e-4, POST])  # apart from the slab: one solid each
    post.apply_translation([0, (Z0 - 1e-4) / 2, 0])
    return trimesh.util.concatenate([slab, post])


@pytest.mark.parametrize("elevation", [20.0, 30.0, 45.0])
def test_space_under_a_slab_is_hidden_as_the_pyramid_the_elevation_leaves(elevation):
    # At height y under the slab a point is seen only if its nearest edge is within
    # (Z0 - y) / tan(elevation): the hidden space is a square pyramid under the slab.
    tan = math.tan(math.radians(elevation))
    depth = min(Z0, A * tan / 2)
    pyramid = tan / 6 * (A**3 - (A - 2 * depth / tan) ** 3)
    post_inside = POST**2 * depth
    poses, k, size = _ring(elevation)
    r = hidden_space(_slab_on_post(), poses, k, size, 0.0, cells=96)
    assert r["hidden_ml"] == pytest.approx((pyramid - post_inside) * 1e6, rel=0.04)
    assert r["grid_ml"] == pytest.approx((A * A * T + POST**2 * Z0) * 1e6, rel=0.03)
    # what no camera sees, no silhouette carves (but for rays that graze the slab's edges
    # here, and fall either way)
    assert r["hull_excess_ml"] >= 0.97 * r["hidden_ml"]


def test_a_box_on_the_floor_hides_nothing():
    box = trimesh.creation.box([0.03, 0.02, 0.03])
    box.apply_translation([0, 0.01, 0])
    poses, k, size = _ring(30.0)
    r = hidden_space(box, poses, k, size, 0.0, cells=64)
    assert r["hidden_ml"] < 0.01 * r["grid_ml"]
    assert r["hull_excess_ml"] < 0.03 * r["grid_ml"]


def test_cameras_that_cannot_see_the_space_do_not_count():
    # the same ring, but looking away from the solid: nothing is in view, nothing is seen
    poses, k, size = _ring(30.0)
    away = poses.copy()
    away[:, :3, 2] *= -1  # forward axis reversed (the handedness does not matter here)
    r = hidden_space(_slab_on_post(), away, k, size, 0.0, cells=48)
    assert r["hidden_ml"] == r["hull_excess_ml"]
    assert r["hidden_ml"] > (A * A - POST**2) * Z0 * 1e6


def test_lowest_elevation():
    poses, _, _ = _ring(30.0)
    assert lowest_elevation_deg(poses, np.zeros(3)) == pytest.approx(30.0, abs=1e-6)


def test_a_drawn_scene_is_measured_from_its_truth():
    from tools.scene_generator import _capped, draw_factors

    f = _capped(draw_factors("tuning", 0), 20, (320, 240))
    r = measure(f, cells=48)
    assert r["grid_ml"] == pytest.approx(r["true_ml"], rel=0.05)
    assert 0 <= r["hidden_ml"] <= r["hull_excess_ml"]
    assert r["lowest_elevation_deg"] < f["elevation_deg"]


@pytest.mark.parametrize("hidden", [0.0, 4.0, 13.0])
def test_no_estimate_is_closer_to_both_twins_than_the_twin_floor(hidden):
    h = hidden / 100
    estimates = np.linspace(1.0, 1.0 + h, 2001)  # V = 1, the twin V (1 + h)
    worst = np.maximum(np.abs(estimates - 1), np.abs(estimates - 1 - h) / (1 + h))
    assert 100 * worst.min() == pytest.approx(twin_floor_pct(hidden), abs=1e-3)


def test_the_section_names_the_scenes_over_the_worst_scene_bar():
    recs = [{"scene": f"s{i}", "factors": {"family": fam}, "true_ml": 100.0,
             "lowest_elevation_deg": 30.0, "hidden_pct": h, "hull_excess_pct": 2 * h,
             "cell_mm": 0.5}
            for i, (fam, h) in enumerate([("cookie", 7.0), ("mushroom", 13.0), ("loaf", 0.0)])]
    text = "\n".join(section_lines(recs))
    assert "closing the unseen as food: MAPE 6.67 %" in text
    assert "2 of 3 scenes above 4.0 % (the bar's worst scene): s0, s1." in text
    assert "1 scenes above 4.0 % as themselves or as their twin: s1." in text


def test_a_dish_hides_what_is_behind_it_and_is_no_food_in_the_silhouettes():
    # a wide roof over a box: every camera looks at the box's surroundings through it
    box = trimesh.creation.box([0.02, 0.01, 0.02])
    box.apply_translation([0, 0.005, 0])
    roof = trimesh.creation.box([0.4, 0.004, 0.4])
    roof.apply_translation([0, 0.03, 0])
    poses, k, size = _ring(30.0)
    r = hidden_space(box, poses, k, size, 0.0, dish=roof, cells=40)
    _, h = _grid(box, 0.0, 40)
    total_ml = len(_grid(box, 0.0, 40)[0]) * h**3 * 1e6
    assert r["hidden_ml"] == pytest.approx(total_ml - r["grid_ml"], rel=1e-9)
    assert r["hull_excess_ml"] == 0.0  # the masks show the roof, not food, in every view
    clear = hidden_space(box, poses, k, size, 0.0, cells=40)
    assert clear["hidden_ml"] < 0.01 * r["hidden_ml"]
