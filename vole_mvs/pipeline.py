"""One capture, start to end: load → sfm → scale → masks → dense → mesh → report."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from .config import ReconstructConf
from .errors import InputError, ReconstructionError
from .focal_check import refit_with_given_focal
from .frames import select_frames
from .present import foods_of, present
from .progress import Stages
from .report import RunResults, build_report, checked, write_outputs
from .scene import load_scene
from .scene.checks import validate_scene
from .scene.load import preload, scene_root
from .scene.metric import require_scale_source
from .sfm_ladder import run_ladder
from .stages import STAGE_ORDER
from .workspace import Workspace, out_path, write_json

if TYPE_CHECKING:
    from .stages.dense import DenseResult


def run(scene_path: Path, out: Path, conf: ReconstructConf, *, fmt: str | None = None,
        mask_invert: bool = False, force: str | None = None, quiet: bool = False,
        console=None, sparse_model: Path | None = None, food: str | None = None) -> dict:
    """Reconstruct the capture at `scene_path` into the workspace `out`; the report dict.

    `sparse_model`: an existing COLMAP model of the capture's images, reused instead of SfM.
    `food`: what the items are (a name for all, or "1=apple,2=bread"), for mass and energy.
    """
    t_start = time.perf_counter()
    # Every check of the arguments, OUT and the capture comes before OUT is created or
    # anything in it is deleted.
    forced = _forced(force)
    ws = Workspace(out_path(out))
    ws.check(scene=scene_root(Path(scene_path)))
    early = preload(Path(scene_path), fmt, mask_invert=mask_invert, limits=conf.limits,
                    min_frames=conf.frames.min_frames, sparse=sparse_model)
    if early is not None:
        require_scale_source(early[0], conf.align.scale_from)
    load_s = time.perf_counter() - t_start
    ws.prepare()
    ws.lock()
    try:
        ws.remove_stages(forced)
        with Stages(console, quiet) as st:
            st.seconds["load"] = round(load_s, 2)  # the checks before OUT was touched
            report, write_page = _run(Path(scene_path), ws, conf, fmt, mask_invert, st, early,
                                      food)
            report["seconds"] = {**st.seconds, "total": round(time.perf_counter() - t_start, 2)}
        write_page(ws.pending(ws.root / "report.html"))  # it shows the stage times
        write_json(ws.pending(ws.report), checked(report))
        ws.publish()
        return report
    finally:
        ws.unlock()


def _forced(stage: str | None) -> tuple[str, ...]:
    """`stage` and every stage after it: what --force reruns."""
    if stage is None:
        return ()
    if stage not in STAGE_ORDER:
        raise InputError(f"unknown stage {stage!r} for --force",
                         fix=f"use one of {', '.join(STAGE_ORDER)}")
    return STAGE_ORDER[STAGE_ORDER.index(stage):]


def _run(scene_path: Path, ws: Workspace, conf: ReconstructConf, fmt, mask_invert,
         st: Stages, early, food: str | None):
    # The stages load the mesh libraries (a second or more): only once the capture and the
    # arguments have passed their checks, so that a bad one is refused at once.
    from .stages import dense, masks, mesh

    with st.stage("load"):
        if early is None:  # a capture whose frames are decoded into the workspace (Stray)
            scene = load_scene(scene_path, fmt, mask_invert=mask_invert,
                               work_dir=ws.input_dir, limits=conf.limits)
            require_scale_source(scene, conf.align.scale_from)
            warnings = validate_scene(scene, min_frames=conf.frames.min_frames)
        else:
            scene, warnings = early[0], list(early[1])
        foods = foods_of(food, scene, ws.root)  # a misspelt food fails before any stage
        fc = conf.frames
        scene, selection = select_frames(scene, every=fc.every, hamming=fc.hamming,
                                         blur_threshold=fc.blur_threshold,
                                         min_frames=fc.min_frames)
    if conf.mvs == "openmvs":
        from .mvs.openmvs import require_openmvs

        require_openmvs()
    conf, sfm_res, scale_res = _sfm_and_scale(scene, ws, conf, st, warnings)
    with st.stage("masks"):
        masks_res = masks.main(scene, sfm_res, scale_res, ws, conf)
    with st.stage("dense", f"{len(masks_res.views)} views"):
        dense_res = dense.main(masks_res, scale_res, ws, conf, progress=st.count)
    with st.stage("mesh", f"{masks_res.n_items} item(s)"):
        mesh_res = mesh.main(dense_res, masks_res, scale_res, ws, conf)
    results = RunResults(scene, selection, conf, sfm_res, scale_res, masks_res, dense_res,
                         mesh_res, warnings)
    report = build_report(results, ws)
    write_outputs(ws, results)
    with st.stage("report", "interval, preview"):
        write_page = present(report, meshes=mesh_res.meshes, views=masks_res.views, scene=scene,
                             names=sfm_res.names, points=_preview_points(dense_res),
                             preview_path=ws.pending(ws.preview), foods=foods)
    return report, write_page


def _preview_points(result: DenseResult):
    """At most ~20k of the food points, evenly taken, for the page's 3D view."""
    obj = result.object_cloud
    return obj.points[:: max(1, len(obj) // 20000)]


def _sfm_and_scale(scene, ws: Workspace, conf: ReconstructConf, st: Stages,
                   warnings: list[str]):
    """The sparse model and its metric scale; a model the AR positions contradict (bundle
    adjustments cut short can bend one) is mapped again with COLMAP's full adjustment."""
    from .stages import scale, sfm

    with st.stage("sfm", f"{len(scene.frames)} frames"):
        # weak registration escalates; the first rung is the preset itself
        sfm_res, sfm_conf, ladder = run_ladder(sfm.main, scene, ws, conf.sfm,
                                               preset=conf.preset, progress=st.note)
    conf = replace(conf, sfm=sfm_conf)
    conf, why = refit_with_given_focal(sfm_res.folder, scene, sfm_res.names, conf)
    if why:
        warnings.append(why)
        with st.stage("sfm", "again, focal length fixed"):
            sfm_res = sfm.main(scene, ws, conf.sfm, preset=conf.preset, progress=st.note,
                               matches_from=sfm_res.folder)
    sfm_res = replace(sfm_res, info={**sfm_res.info, "ladder": ladder})
    try:
        with st.stage("scale", conf.align.scale_from):
            return conf, sfm_res, scale.main(sfm_res, scene, ws, conf.align)
    except ReconstructionError as e:
        if not (conf.sfm.fast_ba and conf.align.scale_from == "ar"):
            raise
        warnings.append(f"the SfM model disagreed with the AR positions ({e.message}); "
                        "mapped again with COLMAP's full bundle adjustment")
    conf = replace(conf, sfm=replace(conf.sfm, fast_ba=False))
    with st.stage("sfm", "again, full bundle adjustment"):
        sfm_res = sfm.main(scene, ws, conf.sfm, preset=conf.preset, progress=st.note,
                           matches_from=sfm_res.folder)
    sfm_res = replace(sfm_res, info={**sfm_res.info, "ladder": ladder})
    with st.stage("scale", conf.align.scale_from):
        return conf, sfm_res, scale.main(sfm_res, scene, ws, conf.align)
