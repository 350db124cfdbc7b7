"""Point-cloud masking on a synthetic scene: balls on a table, a ring of cameras, exact masks.

Masks are rasterised from the balls' true silhouettes (per pixel ray–sphere test, the nearer
ball wins), then degraded the way real masks are: eroded, or plain wrong in one view.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vole_mvs.errors import InputError
from vole_mvs.mvs.point_labels import labels_from_votes, mask_labels, mask_vote_stats
from vole_mvs.mvs.views import View

W, H = 640, 480


def look_at(eye, target=(0.0, 0.04, 0.0), f=2000.0, name="v") -> View:
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    return View(name=name, K=K, R=R, t=-R @ eye, width=W, height=H)


def camera_ring(n=12, f=2000.0) -> list[View]:
    """Cameras at 35 cm, alternately 15 and 30 cm above the table, all aimed at the ball.

    f = 2000 px makes the 4 cm ball ~180 px in radius, the size a phone capture gives a food
    item: the width of a few pixels of mask error relative to the silhouette is realistic.
    """
    views = []
    for i in range(n):
        a = 2 * np.pi * i / n
        height = 0.15 if i % 2 else 0.3
        views.append(look_at([0.35 * np.cos(a), height, 0.35 * np.sin(a)], f=f, name=f"v{i}"))
    return views


def rasterise(view: View, balls) -> np.ndarray:
    """Label image of the balls (centre, radius, label) seen by ``view``; nearer ball wins."""
    Kinv = np.linalg.inv(view.K)
    C = view.center
    depth = np.full((H, W), np.inf)
    out = np.zeros((H, W), dtype=np.uint8)
    for centre, radius, label in balls:
        centre = np.asarray(centre, float)
        # Only the pixels around the projected ball: a generous box, perspective included.
        uv, _ = view.project(centre[None])
        cu, cv = uv[0]
        dist = np.linalg.norm(centre - C)
        half = 1.5 * view.K[0, 0] * radius / np.sqrt(dist**2 - radius**2) + 2
        u0, u1 = int(max(cu - half, 0)), int(min(cu + half + 1, W))
        v0, v1 = int(max(cv - half, 0)), int(min(cv + half + 1, H))
        v, u = np.mgrid[v0:v1, u0:u1]
        # Rays through pixel centres: View.K puts the centre of pixel (i, j) at (j, i).
        pix = np.stack([u, v, np.ones_like(u, dtype=float)], axis=-1)
        d = pix.reshape(-1, 3) @ Kinv.T @ view.R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        oc = C - centre
        b = d @ oc
        disc = b * b - (oc @ oc - radius * radius)
        hit = disc >= 0
        t = (-b - np.sqrt(np.where(hit, disc, 0.0))).reshape(v.shape)
        hit = hit.reshape(v.shape) & (t > 0) & (t < depth[v0:v1, u0:u1])
        depth[v0:v1, u0:u1][hit] = t[hit]
        out[v0:v1, u0:u1][hit] = label
    return out


def ball_points(rng, centre, radius, n):
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p = np.asarray(centre) + radius * p
    return p[p[:, 1] > 0.002]  # the part touching the table is not reconstructed


def table_points(rng, balls, n, reach=0.05):
    """Table points 3 mm to ``reach`` from the balls' feet: the hard ones, that hide behind a
    ball in some views."""
    pts = []
    for centre, radius, _ in balls:
        a = rng.uniform(0, 2 * np.pi, n)
        r = radius + rng.uniform(0.003, reach, n)
        pts.append(np.c_[centre[0] + r * np.cos(a), np.zeros(n), centre[2] + r * np.sin(a)])
    pts = np.concatenate(pts)
    clear = np.ones(len(pts), dtype=bool)
    for centre, radius, _ in balls:
        clear &= np.hypot(pts[:, 0] - centre[0], pts[:, 2] - centre[2]) > radius + 0.003
    return pts[clear]


BALL = ((0.0, 0.04, 0.0), 0.04, 1)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    views = camera_ring()
    masks = [rasterise(v, [BALL]) for v in views]
    ball = ball_points(rng, BALL[0], BALL[1], 2000)
    table = table_points(rng, [BALL], 2000)
    return views, masks, ball, table


def with_masks(views, masks):
    return [
        View(v.name, v.K, v.R, v.t, v.width, v.height, mask=m)
        for v, m in zip(views, masks, strict=True)
    ]


def eroded(mask, px):
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.erode(mask, kernel)


def test_exact_masks_separate_ball_from_table(scene):
    views, masks, ball, table = scene
    vs = with_masks(views, masks)
    assert (mask_labels(ball, vs, rule="fraction") == 1).mean() >= 0.99
    # Even exact masks cost the paper's rule the points within half a pixel of a silhouette
    # in any one of the 12 views.
    assert 0.5 <= (mask_labels(ball, vs, rule="all") == 1).mean() < 0.9
    for rule in ("all", "fraction"):
        # Table points right at the ball's foot hide behind it in most views: a few pass.
        assert (mask_labels(table, vs, rule=rule) != 0).mean() <= 0.05, rule


def test_fraction_rule_survives_eroded_and_wrong_masks(scene):
    views, masks, ball, table = scene
    bad = [eroded(m, 3) for m in masks]
    bad[5] = np.roll(masks[5], 60, axis=1)  # one mask badly misplaced
    vs = with_masks(views, bad)
    keep_fraction = (mask_labels(ball, vs, rule="fraction") == 1).mean()
    keep_all = (mask_labels(ball, vs, rule="all") == 1).mean()
    assert keep_fraction >= 0.95
    assert keep_all <= 0.2  # the paper's rule deletes most of the surface
    assert (mask_labels(table, vs, rule="fraction") != 0).mean() <= 0.05
    # Without the abstention band the same masks delete a third of the surface.
    assert (mask_labels(ball, vs, rule="fraction", edge_px=0) == 1).mean() < 0.8


def test_dilation_recovers_eroded_masks_for_rule_all(scene):
    views, masks, ball, table = scene
    vs = with_masks(views, [eroded(m, 3) for m in masks])
    assert (mask_labels(ball, vs, rule="all") == 1).mean() < 0.2
    assert (mask_labels(ball, vs, rule="all", dilate_px=4) == 1).mean() >= 0.97
    assert (mask_labels(table, vs, rule="all", dilate_px=4) != 0).mean() <= 0.05


def test_two_balls_two_labels():
    rng = np.random.default_rng(1)
    a = ((-0.05, 0.03, 0.0), 0.03, 1)
    b = ((0.05, 0.025, 0.01), 0.025, 2)
    views = camera_ring(f=800.0)  # both balls in frame
    vs = with_masks(views, [rasterise(v, [a, b]) for v in views])
    pa = ball_points(rng, a[0], a[1], 1500)
    pb = ball_points(rng, b[0], b[1], 1500)
    table = table_points(rng, [a, b], 800)
    la = mask_labels(pa, vs)
    lb = mask_labels(pb, vs)
    assert (la == 1).mean() >= 0.95 and (la == 2).mean() <= 0.01
    assert (lb == 2).mean() >= 0.95 and (lb == 1).mean() <= 0.01
    assert (mask_labels(table, vs) != 0).mean() <= 0.05


def test_vote_stats_counts_and_min_views(scene):
    views, masks, ball, _ = scene
    vs = with_masks(views, masks)
    far = np.array([[0.0, 0.04, 0.0], [0.0, 5.0, 0.0], [np.nan, 0.0, 0.0]])
    votes = mask_vote_stats(far, vs)
    assert votes.labels.tolist() == [1]
    assert votes.seen.tolist() == [len(vs), 0, 0]  # above every camera: behind or off-image
    assert votes.inside[0, 0] == len(vs)
    assert votes.fraction[1, 0] == 0.0
    # A point seen by one masked view only is not trusted.
    one = with_masks(views[:1], masks[:1]) + views[1:]
    assert mask_labels(ball[:50], one, min_views=2).max() == 0
    assert (mask_labels(ball[:50], one, min_views=1) == 1).mean() > 0.9
    lab = labels_from_votes(mask_vote_stats(ball, vs), rule="fraction", min_fraction=1.0)
    assert np.array_equal(lab, mask_labels(ball, vs, rule="all"))
    # Abstentions leave the voting views out of the denominator.
    edge = mask_vote_stats(ball, with_masks(views, [eroded(m, 3) for m in masks]), edge_px=3)
    assert edge.abstain.sum() > 0
    assert np.all(edge.voting[:, 0] == edge.seen - edge.abstain[:, 0])
    assert np.all(edge.inside + edge.abstain <= edge.seen[:, None])


def test_half_resolution_masks_are_scaled(scene):
    views, masks, ball, table = scene
    half = [cv2.resize(m, (W // 2, H // 2), interpolation=cv2.INTER_NEAREST) for m in masks]
    vs = with_masks(views, half)
    assert (mask_labels(ball, vs) == 1).mean() >= 0.97
    assert (mask_labels(table, vs) != 0).mean() <= 0.05


def test_bad_arguments(scene):
    views, masks, ball, _ = scene
    with pytest.raises(InputError):
        mask_labels(ball, views)  # no masks at all
    vs = with_masks(views, masks)
    with pytest.raises(ValueError):
        mask_labels(ball, vs, rule="most")
    with pytest.raises(ValueError):
        mask_labels(ball, vs, min_fraction=0.0)


@pytest.mark.parametrize("px", [1, 3, 5])
def test_grown_mask_is_every_pixel_within_px_of_an_item(px):
    """One item is grown by a disk dilation, several by the distance transform: both give
    every background pixel within px (Euclidean) of an item that item's label."""
    from scipy import ndimage

    from vole_mvs.mvs.point_labels import _grown

    rng = np.random.default_rng(px)
    blobs = ndimage.gaussian_filter(rng.random((120, 160)), 6)
    one = np.where(blobs > 0.52, 255, 0).astype(np.uint8)
    two = one.copy()
    two[:, 80:][two[:, 80:] > 0] = 7  # a second item on the right half
    for mask in (one, two):
        dist, (ri, ci) = ndimage.distance_transform_edt(mask == 0, return_indices=True)
        want = np.where((mask == 0) & (dist <= px), mask[ri, ci], mask)
        assert np.array_equal(_grown(mask, px), want)
