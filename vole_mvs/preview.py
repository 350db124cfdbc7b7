"""preview.png: the meshes rendered with shading from three viewpoints, cameras beside them."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

VIEWS = ((35, -60, "front-left"), (35, 30, "front-right"), (88, -90, "top"))
"""(elevation, azimuth, title) of each panel, in matplotlib's 3D axes (z up = world +y)."""


def coarse(mesh, cells: int = 32):
    """Vertex clustering on a grid of `cells` along the longest side: a few thousand faces
    that look like the mesh, in milliseconds (quadric decimation took seconds)."""
    v = np.asarray(mesh.vertices, float)
    f = np.asarray(mesh.faces)
    if len(v) == 0:
        return v, f
    step = max(np.ptp(v, axis=0).max() / cells, 1e-9)
    keys = np.floor((v - v.min(0)) / step).astype(np.int64)
    _, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    sums = np.zeros((len(first), 3))
    np.add.at(sums, inv, v)
    verts = sums / np.bincount(inv, minlength=len(first))[:, None]
    faces = inv[f]
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[ok]
    keep = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)[1]
    return verts, faces[np.sort(keep)]


def _shaded(verts: np.ndarray, faces: np.ndarray, colour) -> np.ndarray:
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    light = np.array([0.4, 0.8, 0.45])
    light /= np.linalg.norm(light)
    k = 0.35 + 0.65 * np.abs(n @ light)  # two-sided: face winding of a repaired mesh varies
    return np.clip(np.asarray(colour)[None, :3] * k[:, None], 0, 1)


def write_preview(path: Path, *, meshes: list, cameras: np.ndarray, title: str) -> None:
    """Three shaded renderings of the meshes (metres, +y up) and the camera centres."""
    # A Figure of its own renders with Agg and leaves pyplot's backend, which a notebook
    # calling the library has chosen, alone.
    from matplotlib import colormaps
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    colours = colormaps["tab10"]
    fig = Figure(figsize=(15, 5.2))
    parts = [coarse(m) for m in meshes]
    allv = np.vstack([p[0] for p in parts if len(p[0])] or [np.zeros((1, 3))])
    lo, hi = allv.min(0), allv.max(0)
    centre, half = (lo + hi) / 2, max(np.ptp(allv, axis=0).max() / 2, 1e-3) * 1.1
    for i, (elev, azim, name) in enumerate(VIEWS):
        ax = fig.add_subplot(1, 3, i + 1, projection="3d")
        for k, (v, f) in enumerate(parts):
            if not len(f):
                continue
            xyz = v[:, [0, 2, 1]]  # world +y up → matplotlib z up
            ax.add_collection3d(Poly3DCollection(xyz[f], facecolors=_shaded(xyz, f, colours(k)),
                                                 edgecolors="none"))
        c = np.asarray(cameras, float)
        near = np.linalg.norm(c - centre, axis=1) < 6 * half
        if near.any():
            ax.scatter(c[near, 0], c[near, 2], c[near, 1], s=6, c="tab:blue", marker="^")
        mid = centre[[0, 2, 1]]
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(name)
        ax.set_axis_off()
    fig.suptitle(title, parse_math=False)  # the scene's name: "$" must not start mathtext
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    os.replace(tmp, path)
