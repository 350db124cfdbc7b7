"""Metric scale from AR camera centres whose errors are white noise plus a random-walk drift.

Visual-inertial odometry reports each camera centre with a per-frame error (white, σ_n per
axis) and a slowly accumulating drift (a random walk over frame order, σ_w per axis per
step).  A plain least-squares similarity treats both as white and soaks the part of the
drift that looks like the orbit into the scale.  Here the residuals of the similarity
dst ≈ s R src + T get the covariance σ_n² I + σ_w² min(tᵢ, tⱼ) per axis; the similarity is
the generalised-least-squares solution under that covariance (a Procrustes problem on
whitened rows, closed form), σ_n and σ_w are chosen by maximising the profile likelihood,
and the scale's standard error comes from the GLS covariance of the seven parameters.
Outliers are found as in `robust_sim3` (RANSAC, then a threshold on the residual that is
left after the fitted drift is taken out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import ReconstructionError
from .sim3 import Sim3, robust_sim3

_LOG_RATIO_BOUNDS = (-14.0, 8.0)
"""Search range of ln(σ_w² / σ_n²): from no drift at all to drift far above the noise."""


@dataclass(frozen=True)
class DriftFit:
    sim3: Sim3
    inliers: np.ndarray
    """Cameras used in the fit (bool, per camera)."""
    residuals: np.ndarray
    """Per camera, metres: |dst - sim3(src) - fitted drift| (the white part of the error)."""
    drift: np.ndarray
    """(n, 3) the random walk's best estimate per camera (metres)."""
    rms_m: float
    """RMS of `residuals` over the inliers."""
    scale_se: float
    """Standard error of sim3.s (same units as s), from the GLS covariance."""
    sigma_noise: float
    """Fitted white AR position noise, metres per axis."""
    sigma_walk: float
    """Fitted random-walk step, metres per axis per unit of `times`."""

    @property
    def scale_se_rel(self) -> float:
        return self.scale_se / self.sim3.s


@dataclass(frozen=True)
class _Basis:
    """Eigen-decomposition of the walk kernel K = V diag(lam) Vᵀ with the data rotated into
    it: every covariance I + ratio·K is then diagonal, so a likelihood costs a few products."""

    vecs: np.ndarray
    lam: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    ones: np.ndarray

    @classmethod
    def of(cls, src: np.ndarray, dst: np.ndarray, times: np.ndarray) -> _Basis:
        lam, vecs = np.linalg.eigh(_walk_kernel(times))
        lam = np.maximum(lam, 0.0)
        return cls(vecs, lam, vecs.T @ src, vecs.T @ dst, vecs.T @ np.ones(len(src)))

    def solve(self, ratio: float, m: np.ndarray) -> np.ndarray:
        """(I + ratio·K)⁻¹ m."""
        return self.vecs @ ((self.vecs.T @ m) / (1.0 + ratio * self.lam)[:, None])


@dataclass(frozen=True)
class _Gls:
    sim3: Sim3
    sigma2: float
    """REML white-noise variance (per axis)."""
    nll: float
    ratio: float
    """σ_w² / σ_n²."""


def _walk_kernel(times: np.ndarray) -> np.ndarray:
    t = np.asarray(times, float)
    t = t - t.min()
    return np.minimum(t[:, None], t[None, :])


def _gls(basis: _Basis, ratio: float) -> _Gls:
    """GLS similarity for covariance σ² (I + ratio·K) ⊗ I₃ with σ² at its REML value."""
    n = len(basis.lam)
    # rotation acts on columns, the covariance on rows: whitening rows keeps it a Procrustes
    w = 1.0 / np.sqrt(1.0 + ratio * basis.lam)
    xw, dw, uw = basis.src * w[:, None], basis.dst * w[:, None], basis.ones * w
    uu = uw @ uw
    a = xw - np.outer(uw, uw @ xw) / uu
    b = dw - np.outer(uw, uw @ dw) / uu
    U, S, Vt = np.linalg.svd(b.T @ a)
    d = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        d[2] = -1
    R = U @ np.diag(d) @ Vt
    s = float((S * d).sum() / (a * a).sum())
    T = (uw @ (dw - s * xw @ R.T)) / uu
    rss = float(((b - s * a @ R.T) ** 2).sum())
    sim = Sim3(s, R, T)
    # restricted likelihood: the 7 fitted parameters take their share of the residual
    # variance, which matters for σ_w when the walk looks like part of the orbit
    dof = 3 * n - 7
    sigma2 = max(rss / dof, 1e-300)
    _, logdet_info = np.linalg.slogdet(_information(basis, sim, ratio))
    nll = 0.5 * (dof * np.log(sigma2) - 3 * np.log(w * w).sum() + logdet_info)
    return _Gls(sim, sigma2, nll, ratio)


def _skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def _information(basis: _Basis, sim: Sim3, ratio: float) -> np.ndarray:
    """Jᵀ (I + ratio·K)⁻¹ J for the 7 parameters (s, small rotation ω, T), in the eigenbasis
    (J is linear in the data, so it can be built from the rotated centres directly)."""
    s, R = sim.s, sim.R
    n = len(basis.lam)
    jac = np.empty((n, 3, 7))
    jac[:, :, 0] = basis.src @ R.T
    jac[:, :, 1:4] = -s * np.einsum("ij,njk->nik", R, _skew(basis.src))
    jac[:, :, 4:] = basis.ones[:, None, None] * np.eye(3)
    w2 = 1.0 / (1.0 + ratio * basis.lam)
    return np.einsum("nap,n,naq->pq", jac, w2, jac)


def _scale_se(basis: _Basis, fit: _Gls) -> float:
    """sqrt of the scale's entry of σ² (Jᵀ C⁻¹ J)⁻¹."""
    cov = fit.sigma2 * np.linalg.inv(_information(basis, fit.sim3, fit.ratio))
    return float(np.sqrt(max(cov[0, 0], 0.0)))


def _ml_fit(basis: _Basis) -> _Gls:
    """Profile restricted likelihood over ln(σ_w²/σ_n²): a coarse grid, then a 1-D search."""
    grid = np.linspace(*_LOG_RATIO_BOUNDS, 23)
    fits = [_gls(basis, np.exp(g)) for g in grid]
    k = int(np.argmin([f.nll for f in fits]))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    opt = minimize_scalar(lambda g: _gls(basis, np.exp(g)).nll, bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-3})
    return _gls(basis, float(np.exp(opt.x))) if opt.fun < fits[k].nll else fits[k]


def _walk_estimate(src, dst, times, basis: _Basis, fit: _Gls, rows: np.ndarray) -> np.ndarray:
    """Posterior mean of the random walk at every camera given the inliers' residuals."""
    t_all = np.asarray(times, float) - np.asarray(times, float)[rows].min()
    cross = fit.ratio * np.minimum(np.maximum(t_all, 0)[:, None], t_all[rows][None, :])
    resid = dst[rows] - fit.sim3.apply(src[rows])
    return cross @ basis.solve(fit.ratio, resid)


def fit_scale_with_drift(src: np.ndarray, dst: np.ndarray, times: np.ndarray, *,
                         max_error: float = 0.03, iterations: int = 2000,
                         seed: int = 0, max_rounds: int = 10,
                         max_drift: float | None = None) -> DriftFit:
    """Similarity dst ≈ s R src + T with AR errors = white noise + random walk over `times`.

    `times` orders the cameras (frame index or timestamp; a gap is a longer walk).  Cameras
    whose residual, after the fitted drift, exceeds `max_error` (metres) are left out.
    A fitted walk larger than `max_drift` (metres) raises ReconstructionError: no phone drifts
    that far in one capture, so the SfM model is bent (a walk would otherwise absorb it).
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    times = np.asarray(times, float)
    inl = robust_sim3(src, dst, max_error=max_error, iterations=iterations, seed=seed).inliers
    for _ in range(max_rounds):
        rows = np.flatnonzero(inl)
        basis = _Basis.of(src[rows], dst[rows], times[rows])
        fit = _ml_fit(basis)
        drift = _walk_estimate(src, dst, times, basis, fit, rows)
        err = np.linalg.norm(dst - fit.sim3.apply(src) - drift, axis=1)
        new = err < max_error
        if new.sum() < 3 or np.array_equal(new, inl):
            break
        inl = new
    inl = np.zeros(len(src), bool)
    inl[rows] = True
    walk_max = float(np.linalg.norm(drift[rows], axis=1).max())
    if max_drift is not None and walk_max > max_drift:
        raise ReconstructionError(
            f"the AR positions drift up to {walk_max * 1000:.0f} mm away from the SfM cameras "
            f"(more than {max_drift * 1000:.0f} mm)",
            fix="check that the locations belong to these images, or raise --align-max-error")
    sigma_n = float(np.sqrt(fit.sigma2))
    return DriftFit(sim3=fit.sim3, inliers=inl, residuals=err, drift=drift,
                    rms_m=float(np.sqrt(np.mean(err[rows] ** 2))),
                    scale_se=_scale_se(basis, fit), sigma_noise=sigma_n,
                    sigma_walk=sigma_n * float(np.sqrt(fit.ratio)))


def scale_bound(centres: np.ndarray, times: np.ndarray, sigma_noise: float,
                sigma_walk: float) -> float:
    """Cramér–Rao bound of the scale from AR centres: the smallest relative standard error
    any unbiased estimator can reach when the AR errors are white noise (σ_n per axis) plus
    a random walk over `times` (σ_w per axis per unit), the SfM model being exact.

    Any further error of the AR positions (a smooth one-way drift, outliers) or of the model
    only lowers the information, so the bound stays a floor under it. It is the GLS
    fit's own standard error at the true σ_n and σ_w.
    """
    centres = np.asarray(centres, float)
    basis = _Basis.of(centres, centres, times)
    ratio = (sigma_walk / sigma_noise) ** 2
    info = _information(basis, Sim3(1.0, np.eye(3), np.zeros(3)), ratio)
    return float(sigma_noise * np.sqrt(np.linalg.inv(info)[0, 0]))


def fit_info(fit: DriftFit) -> dict:
    """The fit's figures for alignment.json / report.json."""
    return {"scale_estimator": "drift_gls",
            "scale_se_pct": round(100 * fit.scale_se_rel, 4),
            "ar_noise_mm": round(1000 * fit.sigma_noise, 3),
            "ar_walk_mm_per_frame": round(1000 * fit.sigma_walk, 4),
            "ar_drift_max_mm": round(
                1000 * float(np.linalg.norm(fit.drift[fit.inliers], axis=1).max()), 3)}
