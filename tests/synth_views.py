"""A tiny analytic scene for the dense stage: a textured sphere resting on a textured table.

Ray-cast in numpy (ray–sphere and ray–plane), so the true surface is known exactly and the
tests do not depend on the project's renderer. World is metric with +y up, the table is the
plane y = 0 and the sphere rests on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from vole_mvs.mvs.views import View


@dataclass
class SynthScene:
    views: list[View]
    center: np.ndarray
    radius: float
    bounds: tuple[np.ndarray, np.ndarray]

    def surface_distance(self, X: np.ndarray) -> np.ndarray:
        """Unsigned distance (m) of points X (N, 3) to the nearer of sphere and table."""
        d_sphere = np.abs(np.linalg.norm(X - self.center, axis=1) - self.radius)
        d_table = np.abs(X[:, 1])
        return np.minimum(d_sphere, d_table)

    def on_sphere(self, X: np.ndarray, tol: float = 0.003) -> np.ndarray:
        """Points that belong to the sphere rather than the table (excludes the contact zone)."""
        d_sphere = np.abs(np.linalg.norm(X - self.center, axis=1) - self.radius)
        return (d_sphere < tol) & (X[:, 1] > tol)


def _look_at(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, -1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def _noise(shape: tuple[int, ...], rng: np.random.Generator, sigma: float) -> np.ndarray:
    """Band-limited noise mapped to [0, 1] (4 std wide): it neither aliases nor clips much."""
    n = ndimage.gaussian_filter(rng.standard_normal(shape), sigma, mode="wrap")
    n = (n - n.mean()) / (4.0 * n.std()) + 0.5
    return np.clip(n, 0.0, 1.0)


def make_scene(
    n_views: int = 16,
    width: int = 224,
    height: int = 168,
    *,
    radius: float = 0.04,
    distance: float = 0.2,
    elevation_deg: float = 35.0,
    arc_deg: float = 360.0,
    focal: float | None = None,
    contrast: float = 1.0,
    noise_sigma: float = 0.0,
    with_masks: bool = True,
    seed: int = 0,
    supersample: int = 2,
) -> SynthScene:
    """Render `n_views` views on a ring (looking at the sphere centre) with exact K, R, t and masks.

    `contrast` scales the albedo texture (1 = full range, 0.15 = a smooth, low-texture item);
    `noise_sigma` is additive Gaussian image noise in 8-bit levels.
    """
    rng = np.random.default_rng(seed)
    center = np.array([0.0, radius, 0.0])
    # Solid 3-D texture for the sphere (no pole/seam artefacts), 2-D for the table; ~1 mm texels
    # so a pixel (≈0.8 mm here) sees texture at about its own scale.
    sph_texel = 0.001
    sph_n = int(np.ceil(2 * radius / sph_texel)) + 3
    sph_tex = _noise((sph_n,) * 3, rng, 1.0)
    tab_texel, tab_half = 0.0015, 0.3
    tab_n = int(2 * tab_half / tab_texel) + 3
    tab_tex = _noise((tab_n, tab_n), rng, 1.0)
    light = np.array([0.3, 1.0, 0.4])
    light /= np.linalg.norm(light)

    f = focal if focal is not None else 1.05 * width
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    Kinv = np.linalg.inv(K)
    s = supersample
    us = (np.arange(width * s) + 0.5) / s - 0.5
    vs = (np.arange(height * s) + 0.5) / s - 0.5
    uu, vv = np.meshgrid(us, vs)
    pix = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)
    rays_cam = pix @ Kinv.T
    rays_cam /= np.linalg.norm(rays_cam, axis=1, keepdims=True)

    el = np.radians(elevation_deg)
    views = []
    for i in range(n_views):
        az = np.radians(arc_deg) * i / n_views if arc_deg >= 360 else (
            np.radians(arc_deg) * (i / max(n_views - 1, 1) - 0.5)
        )
        eye = center + distance * np.array([np.cos(el) * np.cos(az), np.sin(el),
                                            np.cos(el) * np.sin(az)])
        R, t = _look_at(eye, center)
        d = rays_cam @ R  # world directions (rows): R.T @ d_cam
        oc = eye - center
        b = d @ oc
        disc = b * b - (oc @ oc - radius**2)
        hit_s = disc > 0
        s_sph = np.where(hit_s, -b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
        hit_s &= s_sph > 0
        s_sph = np.where(hit_s, s_sph, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            s_tab = np.where(d[:, 1] < 0, -eye[1] / d[:, 1], np.inf)
        P_tab = eye + s_tab[:, None] * d
        on_table = (np.abs(P_tab[:, 0]) < tab_half) & (np.abs(P_tab[:, 2]) < tab_half)
        s_tab = np.where(on_table, s_tab, np.inf)
        sphere_first = s_sph < s_tab
        table_first = ~sphere_first & np.isfinite(s_tab)

        rgb = np.full((uu.size, 3), 60.0)  # untextured far background
        P = eye + s_sph[sphere_first, None] * d[sphere_first]
        nrm = (P - center) / radius
        g = (P - (center - radius)) / sph_texel + 1.0
        alb = ndimage.map_coordinates(sph_tex, g.T, order=1, mode="nearest")
        alb = (1.0 - contrast) + contrast * alb
        shade = 0.3 + 0.7 * np.clip(nrm @ light, 0.0, 1.0)
        rgb[sphere_first] = (235.0 * alb * shade)[:, None] * np.array([1.0, 0.75, 0.55])
        P = P_tab[table_first]
        g = (P[:, [2, 0]] + tab_half) / tab_texel + 1.0
        alb = ndimage.map_coordinates(tab_tex, g.T, order=1, mode="nearest")
        alb = (1.0 - contrast) + contrast * alb
        shade = 0.3 + 0.7 * light[1]
        rgb[table_first] = (220.0 * alb * shade)[:, None] * np.array([0.8, 0.9, 1.0])

        big = rgb.reshape(height * s, width * s, 3).astype(np.float32)
        img = cv2.resize(big, (width, height), interpolation=cv2.INTER_AREA)
        if noise_sigma > 0:
            img = img + rng.normal(0.0, noise_sigma, img.shape)
        image = np.clip(np.round(img), 0, 255).astype(np.uint8)
        cover = cv2.resize(sphere_first.reshape(height * s, width * s).astype(np.float32),
                           (width, height), interpolation=cv2.INTER_AREA)
        mask = (cover >= 0.5).astype(np.uint8) if with_masks else None
        views.append(View(name=f"v{i:02d}", K=K.copy(), R=R, t=t, width=width, height=height,
                          image=image, mask=mask))

    pad = 0.01
    lo = center - radius - pad
    hi = center + radius + pad
    return SynthScene(views=views, center=center, radius=radius, bounds=(lo, hi))
