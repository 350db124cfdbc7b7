"""Scale from AR centres with white noise plus random-walk drift: analytic orbits, known truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vole_mvs.errors import ReconstructionError
from vole_mvs.metric.drift import fit_scale_with_drift, scale_bound
from vole_mvs.metric.sim3 import Sim3, robust_sim3

RANSAC = 200  # the orbits below have few outliers; 200 draws find the consensus every time


def _orbit(n: int, rng: np.random.Generator, radius: float = 0.3) -> np.ndarray:
    """A hand-held orbit: one loop, elevation swinging 25–45°, radius ±5 %, 8 mm wobble."""
    s = np.arange(n) / n
    az = rng.uniform(0, 2 * np.pi) + 2 * np.pi * s
    el = np.radians(35 + 10 * np.sin(2 * np.pi * s + rng.uniform(0, 2 * np.pi)))
    r = radius * (1 + 0.05 * np.sin(4 * np.pi * s + rng.uniform(0, 2 * np.pi)))
    ring = r[:, None] * np.stack([np.cos(el) * np.cos(az), np.sin(el),
                                  np.cos(el) * np.sin(az)], 1)
    raw = rng.normal(size=(n + 14, 3))
    k = np.hanning(15) / np.hanning(15).sum()
    wobble = np.stack([np.convolve(raw[:, i], k, "valid") for i in range(3)], 1)
    return ring + 0.008 * wobble / wobble.std() + rng.normal(0, 0.0015, (n, 3))


def _capture(seed: int, *, n: int = 80, noise_m: float = 0.004, walk_m: float = 0.015):
    """(model centres, AR centres, true Sim3): AR = truth + white noise + a random walk whose
    3-D RMS at the last frame is `walk_m`; the model frame is the truth under a random Sim3."""
    rng = np.random.default_rng(seed)
    world = _orbit(n, rng)
    truth = Sim3(float(rng.uniform(0.2, 3.0)),
                 Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(size=3))
    src = (world - truth.T) @ truth.R / truth.s
    steps = rng.normal(0, walk_m / np.sqrt(3 * (n - 1)), (n, 3))
    steps[0] = 0
    dst = world + rng.normal(0, noise_m / np.sqrt(3), (n, 3)) + np.cumsum(steps, 0)
    return src, dst, truth


def _errors(seeds, **kw):
    """Relative scale errors of the plain Sim3 and the drift fit, and the drift fits."""
    plain, fits, truths = [], [], []
    for seed in seeds:
        src, dst, truth = _capture(seed, **kw)
        plain.append(robust_sim3(src, dst, iterations=RANSAC).sim3.s / truth.s - 1)
        fits.append(fit_scale_with_drift(src, dst, np.arange(len(src)), iterations=RANSAC))
        truths.append(truth)
    drift = np.array([f.sim3.s / t.s - 1 for f, t in zip(fits, truths, strict=True)])
    return np.array(plain), drift, fits, truths


@pytest.fixture(scope="module")
def drifting():
    return _errors(range(40), walk_m=0.015)


def test_drift_model_lowers_the_scale_error(drifting):
    plain, drift, _, _ = drifting
    # the walk's slow part looks like a change of orbit size; the GLS fit down-weights it
    assert np.abs(drift).mean() < 0.85 * np.abs(plain).mean()


def test_standard_error_covers_the_truth(drifting):
    _, _, fits, truths = drifting
    inside = [abs(f.sim3.s - t.s) < 2 * f.scale_se for f, t in zip(fits, truths, strict=True)]
    assert np.mean(inside) >= 0.8
    # and it is not vacuous: a few tenths of a percent for 15 mm of walk around a 30 cm orbit
    assert np.median([f.scale_se_rel for f in fits]) < 0.01


def test_the_fit_reaches_the_cramer_rao_bound(drifting):
    """No unbiased estimator has a smaller SE than the bound; the GLS fit is at it."""
    _, drift, fits, truths = drifting
    n = 80
    bounds = []
    for seed, truth in zip(range(40), truths, strict=True):
        src, _, _ = _capture(seed, walk_m=0.015)
        bounds.append(scale_bound(truth.apply(src), np.arange(n), 0.004 / np.sqrt(3),
                                  0.015 / np.sqrt(3 * (n - 1))))
    bounds = np.array(bounds)
    # 40 draws give the spread of e / bound to about ±11 % (1σ)
    assert 0.75 < np.std(drift / bounds) < 1.3
    # the fit's own SE, made with its estimated σ_n and σ_w, is the bound's
    assert np.median([f.scale_se_rel for f in fits] / bounds) == pytest.approx(1, abs=0.2)
    # and a walk is what limits it: without one the bound falls several-fold
    world = truths[0].apply(_capture(0, walk_m=0.015)[0])
    assert scale_bound(world, np.arange(n), 0.004 / np.sqrt(3), 0.0) < 0.35 * bounds[0]


def test_noise_and_walk_levels_are_recovered(drifting):
    _, _, fits, _ = drifting
    noise = np.median([f.sigma_noise for f in fits])
    walk = np.median([f.sigma_walk for f in fits])
    assert noise == pytest.approx(0.004 / np.sqrt(3), rel=0.2)
    assert walk == pytest.approx(0.015 / np.sqrt(3 * 79), rel=0.35)


def test_without_drift_it_matches_the_plain_fit():
    plain, drift, fits, _ = _errors(range(100, 115), walk_m=0.0)
    assert np.abs(drift).mean() == pytest.approx(np.abs(plain).mean(), rel=0.1)
    se = np.array([f.scale_se_rel for f in fits])
    # most draws find no walk and give the plain fit; where noise mimics a little walk the
    # two still agree within the standard error
    assert np.median(np.abs(drift - plain) / se) < 0.1
    assert (np.abs(drift - plain) < se).all()


def test_exact_similarity_is_recovered():
    src, dst, truth = _capture(7, noise_m=1e-9, walk_m=0.0)
    fit = fit_scale_with_drift(src, dst, np.arange(len(src)), iterations=RANSAC)
    assert fit.sim3.s == pytest.approx(truth.s, rel=1e-6)
    assert np.allclose(fit.sim3.R, truth.R, atol=1e-6)
    assert fit.inliers.all()


def test_outliers_are_rejected_under_drift():
    src, dst, truth = _capture(3, walk_m=0.015)
    rng = np.random.default_rng(9)
    bad = np.array([5, 6, 30, 52, 53, 70])
    dst[bad] += rng.normal(0, 0.2, (len(bad), 3))
    fit = fit_scale_with_drift(src, dst, np.arange(len(src)), max_error=0.02, iterations=RANSAC)
    assert not fit.inliers[bad].any()
    assert fit.inliers.sum() >= len(src) - len(bad) - 2
    assert abs(fit.sim3.s - truth.s) < 3 * fit.scale_se


def test_gaps_in_frame_order_are_a_longer_walk():
    # every other frame unregistered: the same capture fitted on frame indices 0, 2, 4, ...
    src, dst, truth = _capture(11, n=120, walk_m=0.015)
    keep = np.arange(0, 120, 2)
    fit = fit_scale_with_drift(src[keep], dst[keep], keep.astype(float), iterations=RANSAC)
    assert fit.sigma_walk == pytest.approx(0.015 / np.sqrt(3 * 119), rel=0.6)
    assert abs(fit.sim3.s - truth.s) < 3 * fit.scale_se


def test_a_bent_model_is_not_explained_away_as_drift():
    # the model's second half bends away by up to 25 cm: no AR walk does that
    src, dst, truth = _capture(5, walk_m=0.005)
    bend = np.clip(np.arange(80) - 40, 0, None)[:, None] * np.array([0.006, 0.0, 0.0])
    dst = dst + bend
    with pytest.raises(ReconstructionError, match="drift up to"):
        fit_scale_with_drift(src, dst, np.arange(80), iterations=RANSAC, max_drift=0.06)


def test_smooth_one_way_drift_is_taken_out():
    # the renderer's default AR drift: a ramp s^1.3 in one direction, 25 mm at the end
    plain, drift = [], []
    for seed in range(200, 220):
        src, dst, truth = _capture(seed, walk_m=0.0, noise_m=0.003)
        rng = np.random.default_rng(seed)
        way = rng.normal(size=3)
        dst = dst + 0.025 * np.linspace(0, 1, len(dst))[:, None] ** 1.3 * way / np.linalg.norm(way)
        plain.append(robust_sim3(src, dst, iterations=RANSAC).sim3.s / truth.s - 1)
        fit = fit_scale_with_drift(src, dst, np.arange(len(src)), iterations=RANSAC)
        drift.append(fit.sim3.s / truth.s - 1)
    assert np.abs(drift).mean() < 0.5 * np.abs(plain).mean()
