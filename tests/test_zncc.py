"""The dense stage's ZNCC windows: the plain one and the one split at a mask's outline."""

from __future__ import annotations

import numpy as np

from vole_mvs.mvs.zncc import BoxMean, PlainWindow, RegionWindow

WIN = 7


def _pearson_own_side(ref, img, region, y, x, r=WIN // 2):
    ys, xs = np.mgrid[y - r:y + r + 1, x - r:x + r + 1]
    own = region[ys, xs] == region[y, x]
    return np.corrcoef(ref[ys, xs][own], img[ys, xs][own])[0, 1]


def test_region_window_is_the_correlation_of_the_centres_side() -> None:
    rng = np.random.default_rng(0)
    ref = rng.random((40, 50)).astype(np.float32)
    img = (0.5 * ref + 0.2 + 0.1 * rng.random(ref.shape)).astype(np.float32)
    region = np.zeros(ref.shape, bool)
    region[:, :25] = True
    region[10:18, 30:34] = True  # an island on the other side
    region[35, 10:12] = False  # a sliver
    win = RegionWindow(ref, region, BoxMean(WIN), min_share=1 / 3)
    z = win.zncc(img)
    for y, x in [(20, 22), (20, 24), (20, 25), (20, 27), (14, 31), (9, 32), (30, 40)]:
        assert abs(z[y, x] - _pearson_own_side(ref, img, region, y, x)) < 1e-4
    # away from the outline it is the plain window
    plain = PlainWindow(ref, BoxMean(WIN)).zncc(img)
    np.testing.assert_allclose(z[:28, 4:20], plain[:28, 4:20], atol=1e-5)
    np.testing.assert_allclose(z[25:, 40:46], plain[25:, 40:46], atol=1e-5)
    # a pixel whose own side holds a sliver of the window is not matched
    assert win.ok[20, 20] and win.ok[14, 31] and not win.ok[35, 10]


def test_weak_food_at_the_outline_matches_its_own_shift() -> None:
    """A weakly textured food (left) beside a strongly textured table (right), each moved by
    its own disparity in the other view: near the outline the plain window is pulled off the
    food's disparity by the table, the region window finds it."""
    rng = np.random.default_rng(3)
    h, w, edge = 30, 120, 60
    food = 0.5 + 0.03 * rng.standard_normal((h, w + 20))
    table = 0.5 + 0.3 * rng.standard_normal((h, w + 20))
    d_food, d_table = 2, 6
    region = np.zeros((h, w), bool)
    region[:, :edge] = True
    ref = np.where(region, food[:, 10:10 + w], table[:, 10:10 + w]).astype(np.float32)
    other = np.where(region, food[:, 10 + d_food:10 + d_food + w],
                     table[:, 10 + d_table:10 + d_table + w])
    box = BoxMean(WIN)
    windows = {"plain": PlainWindow(ref, box), "region": RegionWindow(ref, region, box, 1 / 3)}
    cols = slice(edge - 3, edge)  # food pixels whose window reaches onto the table
    best = {}
    for name, win in windows.items():
        scores = []
        for d in range(9):
            # the other view sampled at disparity d (columns shifted back by d)
            shifted = np.roll(other, d, axis=1).astype(np.float32)
            scores.append(win.zncc(shifted)[5:-5, cols])
        best[name] = np.argmax(np.stack(scores), axis=0)
    assert np.mean(best["region"] == d_food) > 0.9
    assert np.mean(best["plain"] == d_food) < 0.5
