"""MetaFood / MTF layout: Original/ frames + Mask/ JPEG masks, no AR poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vole_mvs.errors import InputError
from vole_mvs.scene.common import find_mask, list_images
from vole_mvs.scene.model import Frame

# Scale must come from the checkerboard in view instead.
HAS_AR = False

_SUFFIX = "_segmented_mask"


def _folder(root: Path, name: str) -> Path | None:
    for cand in (name, name.lower()):
        if (root / cand).is_dir():
            return root / cand
    return None


def load_frames(root: Path, *, work_dir: Path | None = None) -> list[Frame]:
    orig = _folder(root, "Original")
    if orig is None:
        raise InputError("Original folder not found", path=root / "Original",
                         fix="put the frames in SCENE/Original/frame_XXXX_original.jpg")
    images = list_images(orig)
    if not images:
        raise InputError("holds no .jpg/.png images", path=orig,
                         fix="put the frames in Original/")
    mask_dir = _folder(root, "Mask")
    frames = []
    for p in images:
        mask = None
        if mask_dir is not None:
            for ext in (".jpg", ".jpeg", ".png", ".JPG", ".PNG"):
                cand = mask_dir / f"{p.stem}{_SUFFIX}{ext}"
                if cand.is_file():
                    mask = cand
                    break
        if mask is None:
            mask = find_mask(root / "masks", p.stem)
        frames.append(Frame(name=p.name, image_path=p, center=np.full(3, np.nan),
                            mask_path=mask))
    return frames
