"""The sfm stage for a capture that brings its own COLMAP model: copy it, run nothing."""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import InputError
from ..scene.model import Scene
from ..workspace import Workspace, settings_tag
from .model import read_model
from .sfm import image_set


def import_model(scene: Scene, ws: Workspace, *, preset: str = "default",
                 min_registered: int = 6) -> Path:
    """sfm-import-<tag>/model: the scene's model restricted to the selected frames."""
    import pycolmap

    src = scene.sparse_model
    assert src is not None
    names = image_set(scene).names
    stamp = [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(src.iterdir())
             if p.is_file()]
    tag = settings_tag({"model": str(src), "files": stamp, "names": names})
    out = ws.stage_dir("sfm", f"import-{tag}")
    if ws.is_done(out):
        return out
    t0 = time.perf_counter()
    tmp = ws.begin(out)
    rec = pycolmap.Reconstruction(str(src))
    # the model names its images relative to its image folder, COLMAP's stages relative to
    # the frames' common folder (deeper when every image sits in one subfolder)
    wanted = {f.name: n for f, n in zip(scene.frames, names, strict=True)}
    by_name = {im.name: iid for iid, im in rec.images.items()}
    missing = [n for n in wanted if n not in by_name]
    if missing:
        raise InputError(f"{len(missing)} frames are not in the COLMAP model ({missing[0]}, ...)",
                         path=src, fix="pass the model these images were registered in")
    for name, iid in by_name.items():
        if name in wanted:
            rec.images[iid].name = wanted[name]
        elif rec.images[iid].has_pose:
            rec.deregister_frame(rec.images[iid].frame_id)
    (tmp / "model").mkdir()
    rec.write_binary(str(tmp / "model"))
    ws.new_log("import").write_text(f"reused the COLMAP model {src}: no feature extraction, "
                                    "matching or mapping\n")
    sm = read_model(tmp / "model")
    if len(sm.images) < min_registered:
        raise InputError(f"the COLMAP model registers only {len(sm.images)} of the frames",
                         path=src, fix="pass a model that registers the capture's images")
    info = {"stage": "sfm", "preset": preset, "image_root": str(image_set(scene).root),
            "images_total": len(names), "images_registered": len(sm.images),
            "points_sparse": int(len(sm.points)),
            "seconds": {"import": round(time.perf_counter() - t0, 2)},
            "colmap": "reused", "reused_model": str(src)}
    return ws.commit(tmp, out, info)
