"""Polycam raw export: keyframes/images + keyframes/cameras (or their corrected_* versions)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vole_mvs.errors import InputError
from vole_mvs.scene.common import (
    check_c2w,
    find_mask,
    finite_float,
    first_few,
    fit_intrinsics,
    frame_from_c2w,
    gl_to_cv,
    image_size,
    list_images,
    natural_key,
    read_json,
    require_dir,
)
from vole_mvs.scene.model import Frame, Intrinsics

HAS_AR = True

_FIX = "re-export the capture from Polycam with 'raw data' enabled"
_KEYS = ("fx", "fy", "cx", "cy", "width", "height")


def _folders(root: Path) -> tuple[Path, Path]:
    kf = require_dir(root / "keyframes", "keyframes folder", fix=_FIX)
    ci, cc = kf / "corrected_images", kf / "corrected_cameras"
    # Polycam's corrected poses come from its own bundle adjustment and beat the raw
    # ARKit ones; use them only as a pair so images and poses never come from different runs.
    if ci.is_dir() and cc.is_dir() and list_images(ci) and any(cc.glob("*.json")):
        return ci, cc
    return (require_dir(kf / "images", "keyframes/images folder", fix=_FIX),
            require_dir(kf / "cameras", "keyframes/cameras folder", fix=_FIX))


def _camera(path: Path, image: Path) -> tuple[np.ndarray, Intrinsics]:
    cam = read_json(path, fix=_FIX)
    if not isinstance(cam, dict):
        raise InputError("is not a Polycam camera (JSON object expected)", path=path, fix=_FIX)
    need = [*_KEYS] + [f"t_{r}{c}" for r in range(3) for c in range(4)]
    lacking = [k for k in need if k not in cam]
    if lacking:
        raise InputError(f"lacks {first_few(lacking, 4)}", path=path, fix=_FIX)
    v = {k: finite_float(cam[k], path, k, _FIX) for k in need}
    m = np.eye(4)
    for r in range(3):
        for c in range(4):
            m[r, c] = v[f"t_{r}{c}"]
    c2w_gl = check_c2w(m, path, "camera pose t_00..t_23", fix=_FIX)
    w, h = int(v["width"]), int(v["height"])
    if v["fx"] <= 0 or v["fy"] <= 0 or w <= 0 or h <= 0:
        raise InputError("fx, fy, width and height must be positive", path=path, fix=_FIX)
    intr = Intrinsics(v["fx"], v["fy"], v["cx"], v["cy"], w, h)
    iw, ih = image_size(image)
    intr = fit_intrinsics(intr, iw, ih, image, fix=f"use the images that belong to {path.name}")
    return c2w_gl, intr


def load_frames(root: Path, *, work_dir: Path | None = None) -> list[Frame]:
    img_dir, cam_dir = _folders(root)
    images = {p.stem: p for p in list_images(img_dir)}
    cams = {p.stem: p for p in cam_dir.glob("*.json") if not p.name.startswith(".")}
    if not images:
        raise InputError("holds no images", path=img_dir, fix=_FIX)
    no_cam = sorted(set(images) - set(cams), key=natural_key)
    if no_cam:
        raise InputError(f"{len(no_cam)} of {len(images)} images have no camera file in "
                         f"{cam_dir.name}/: {first_few(no_cam)}", path=img_dir,
                         fix=f"restore their {cam_dir.name}/<stem>.json or remove those images")
    no_img = sorted(set(cams) - set(images), key=natural_key)
    if no_img:
        raise InputError(f"{len(no_img)} camera files have no image in {img_dir.name}/: "
                         f"{first_few(no_img)}", path=cam_dir,
                         fix="restore the images or remove those camera files")
    frames = []
    # Stems are capture timestamps; natural order sorts them numerically.
    for stem in sorted(images, key=natural_key):
        img = images[stem]
        c2w_gl, intr = _camera(cams[stem], img)
        frames.append(frame_from_c2w(img.name, img, gl_to_cv(c2w_gl), intrinsics=intr,
                                     mask_path=find_mask(root / "masks", stem)))
    return frames
