"""Registered images and masks, undistorted to pinhole at a bounded working resolution."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from ..colmap.model import SparseCamera, SparseModel
from ..scene.model import Scene
from .views import View


def camera_matrix_and_dist(cam: SparseCamera) -> tuple[np.ndarray, np.ndarray]:
    p = cam.params
    m = cam.model
    if m == "SIMPLE_PINHOLE":
        f, cx, cy = p
        return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]]), np.zeros(4)
    if m == "PINHOLE":
        fx, fy, cx, cy = p
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), np.zeros(4)
    if m == "SIMPLE_RADIAL":
        f, cx, cy, k = p
        return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]]), np.array([k, 0, 0, 0])
    if m == "RADIAL":
        f, cx, cy, k1, k2 = p
        return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]]), np.array([k1, k2, 0, 0])
    if m == "OPENCV":
        fx, fy, cx, cy, k1, k2, p1, p2 = p
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), np.array([k1, k2, p1, p2])
    if m == "FULL_OPENCV":
        fx, fy, cx, cy, *d = p
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), np.array(d)
    raise ValueError(f"camera model {m} is not supported for dense reconstruction")


def working_size(width: int, height: int, max_size: int) -> tuple[int, int, float]:
    s = min(1.0, max_size / max(width, height))
    return max(1, round(width * s)), max(1, round(height * s)), s


def build_views(model: SparseModel, scene: Scene, names_by_frame: list[str], *, max_size: int,
                mask_reader: Callable[[int], np.ndarray | None] | None,
                threads: int = 2) -> list[View]:
    """One View per registered frame, in capture order; masks as label images (or None)."""
    todo = [(i, n) for i, n in enumerate(names_by_frame) if n in model.images]
    maps: dict[int, tuple] = {}

    def remap_for(cam_id: int):
        if cam_id not in maps:
            cam = model.cameras[cam_id]
            K, dist = camera_matrix_and_dist(cam)
            # COLMAP puts pixel centres at +0.5; OpenCV (and every View user) at integers.
            K[0, 2] -= 0.5
            K[1, 2] -= 0.5
            w, h, s = working_size(cam.width, cam.height, max_size)
            Kn = K.copy()
            Kn[:2] *= s
            Kn[0, 2] = (K[0, 2] + 0.5) * s - 0.5
            Kn[1, 2] = (K[1, 2] + 0.5) * s - 0.5
            if np.any(dist != 0):
                # undistort at full size (remap cannot average), then shrink with INTER_AREA
                m1, m2 = cv2.initUndistortRectifyMap(K, dist, None, K, (cam.width, cam.height),
                                                     cv2.CV_32FC1)
            else:
                m1 = m2 = None
            maps[cam_id] = (Kn, w, h, s, m1, m2)
        return maps[cam_id]

    for cid in {model.images[n].camera_id for _, n in todo}:
        remap_for(cid)

    def one(item):
        i, name = item
        im = model.images[name]
        Kn, w, h, s, m1, m2 = maps[im.camera_id]
        bgr = cv2.imread(str(scene.frames[i].image_path), cv2.IMREAD_COLOR)
        mask = mask_reader(i) if mask_reader is not None else None
        if m1 is not None:
            bgr = cv2.remap(bgr, m1, m2, cv2.INTER_LINEAR)
            if mask is not None:
                mask = cv2.remap(mask, m1, m2, cv2.INTER_NEAREST)
        if s < 1:
            bgr = cv2.resize(bgr, (w, h), interpolation=cv2.INTER_AREA)
            if mask is not None:
                mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return View(name, Kn, im.R.copy(), im.t.copy(), w, h, rgb, mask)

    with ThreadPoolExecutor(threads) as ex:
        return list(ex.map(one, todo))
