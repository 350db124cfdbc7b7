"""Visual hull of noisy masks: the outline noise found from the masks' own disagreement.

The sphere of test_hull, its exact pixel masks degraded as the scene generator draws faulty
ones (a per-view erosion or dilation of up to ``px`` pixels, a smooth wave and pixel grain
along the outline), against the exact (continuous) hull of the exact silhouettes.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_hull import Sphere, exact_hull_ml, render, ring
from tools.render_scene import degrade_mask
from vole_mvs.mvs.hull import carve_visual_hull
from vole_mvs.mvs.hull_noise import noisy_hull, outline_offset
from vole_mvs.mvs.settings import HullSettings
from vole_mvs.mvs.views import View

SETTINGS = HullSettings(resolution=64)


@pytest.fixture(scope="module")
def sphere():
    sph = Sphere((0.0, 0.05, 0.0), 0.04)
    cams = ring(sph.centre, 0.35, (-20, 15, 50), 8)
    lo, hi = sph.centre - 1.1 * sph.r, sph.centre + 1.1 * sph.r
    return render(cams, {1: sph}), exact_hull_ml(sph, cams, lo, hi)


def degraded(views: list[View], px: float, seed: int) -> list[View]:
    rng = np.random.default_rng([seed, 5])
    return [View(**{**v.__dict__, "mask": degrade_mask(v.mask, px, rng)}) for v in views]


def test_exact_masks_keep_the_exact_hull(sphere):
    views, exact = sphere
    plain = carve_visual_hull(views, label=1, settings=SETTINGS)
    res = noisy_hull(views, label=1, settings=SETTINGS)
    # the hull of pixel masks lies a few hundredths of a pixel inside them (measured -0.03)
    assert abs(outline_offset(plain, views, 1)) < 0.1
    assert res.stats["edge_noise_px"] == 0.0
    assert res.volume_ml == plain.volume_ml


@pytest.mark.parametrize("px", [2.0, 3.0])
def test_noisy_masks_recover_the_exact_hull(sphere, px):
    views, exact = sphere
    bad = degraded(views, px, seed=0)
    plain = carve_visual_hull(bad, label=1, settings=SETTINGS)
    res = noisy_hull(bad, label=1, settings=SETTINGS)
    # the intersection follows the most eroded view everywhere: measured -13 % (2 px) and
    # -23 % (3 px); with the noise found, -0.6 % and -2.0 %
    assert plain.volume_ml < 0.9 * exact
    assert res.stats["edge_noise_px"] > 0.5 * px
    assert abs(res.stats["outline_offset_px"]) <= 0.25
    assert res.volume_ml == pytest.approx(exact, rel=0.03)
    assert res.mesh.is_watertight
