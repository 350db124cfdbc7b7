"""Generalisation suite: the pipeline on procedurally drawn captures (tools.scene_generator).

Two modes.  `scale` runs load → frame selection → SfM and then aligns the same model to
the AR centres with both scale estimators (the plain robust Sim3, the baseline, and the
drift-aware GLS fit of vole_mvs/metric/drift.py), comparing each scale with the one that
maps the model onto the true camera centres.  `full` runs the whole pipeline and records
the volume error.  Either writes a per-factor breakdown, so that the weak factor shows.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from tools.gt_compare import camera_errors
from tools.scene_generator import SETS, _capped, draw_factors, render_scene, scene_name

from . import observability
from .common import log
from .generalisation_full import full_run, full_section, remesh_run
from .report import fmt, stamp, table

MODES = {"scale": " (rendered, SfM, both scale estimators)",
         "ar": " (no images: the renderer's orbits and AR errors, the SfM taken as exact)",
         "full": " (the whole pipeline)",
         "observability": " (no images: what the true cameras cannot see of the true food)"}
ESTIMATORS = ("sim3", "drift_gls")
"""sim3 = the baseline (plain robust similarity); drift_gls = white noise + random walk."""
BINS = {
    "ar_walk_mm": (0, 7, 14, 21),
    "ar_noise_mm": (1, 2.5, 4, 6.1),
    "contrast": (0, 0.15, 0.4, 1.01),
    "mask_error_px": (0, 0.01, 2.5, 4.1),
}
"""Factor -> bin edges of the breakdown (left-closed)."""


def _scale_run(scene_dir: Path, gt_dir: Path, work: Path) -> dict:
    from vole_mvs.colmap.model import read_model
    from vole_mvs.config import build_conf
    from vole_mvs.errors import ReconstructionError
    from vole_mvs.frames import select_frames
    from vole_mvs.scene import load_scene
    from vole_mvs.stages import sfm
    from vole_mvs.stages.scale import align_to_ar
    from vole_mvs.workspace import Workspace

    conf = build_conf("default")
    ws = Workspace(work)
    ws.prepare()
    ws.lock()
    try:
        t0 = time.perf_counter()
        scene = load_scene(scene_dir, None, mask_invert=False, work_dir=ws.root / "input")
        fc = conf.frames
        scene, _ = select_frames(scene, every=fc.every, hamming=fc.hamming,
                                 blur_threshold=fc.blur_threshold, min_frames=fc.min_frames)
        sfm_res = sfm.main(scene, ws, conf.sfm, preset=conf.preset)
        rec: dict = {"sfm_s": round(time.perf_counter() - t0, 1)}
        model = read_model(sfm_res.model_path)
        names = sfm_res.names
        rec["registered"] = len(model.images)
        rec["frames"] = len(names)
        for est in ESTIMATORS:
            t1 = time.perf_counter()
            try:
                sim, info = align_to_ar(model, scene, names, replace(conf.align, estimator=est))
            except ReconstructionError as e:
                rec[est] = {"error": e.message}
                continue
            cam = camera_errors(model.transformed(sim.s, sim.R, sim.T), gt_dir)
            rec[est] = {"scale_error_pct": round(cam["scale_error_pct"], 4),
                        "center_rms_mm": round(cam["center_rms_mm"], 2),
                        "seconds": round(time.perf_counter() - t1, 3),
                        **{k: info[k] for k in ("scale_se_pct", "ar_noise_mm",
                                                "ar_walk_mm_per_frame", "scale_rms_mm")
                           if k in info}}
        return rec
    finally:
        ws.unlock()


EXTENT_PER_CBRT_VOLUME = {"superquadric": 1.63, "blob": 1.52, "donut": 1.86, "loaf": 1.72,
                          "apple": 1.29, "cookie": 2.55, "banana": 3.0, "concave": 1.39,
                          "tall": 1.48, "mushroom": 1.5, "bowl": 1.76}
"""Largest extent / volume^(1/3) of one draw per family: the `ar` mode sizes the orbit with
it instead of meshing every solid (the scale error depends on the orbit, not the mesh)."""


BOUND_NOTE = (
    "Bound = the Cramér–Rao bound of the scale (`vole_mvs.metric.drift.scale_bound`) for "
    "the scene's true orbit and the renderer's own white-noise and random-walk levels, the "
    "SfM taken as exact: no unbiased estimator from the AR centres has a smaller standard "
    "error, and the renderer's smooth one-way drift and the SfM's own error only add to "
    "it. \"bound mean abs\" = √(2/π) × that SE: the mean |error| of an estimator that "
    "reaches it.")


def _ar_run(f: dict) -> dict:
    """The scene's true orbit and AR poses as the renderer draws them, without images: the
    SfM model is taken as exact (the true centres under a random similarity), so only the
    AR errors reach the two estimators."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from tools.render_scene import CaptureSpec, ar_poses, true_intrinsics, true_poses
    from vole_mvs.metric.drift import fit_scale_with_drift, scale_bound
    from vole_mvs.metric.sim3 import robust_sim3

    size = EXTENT_PER_CBRT_VOLUME[f["family"]] * (f["volume_ml"] * 1e-6) ** (1 / 3)
    spec = CaptureSpec(shapes=("apple",), seed=f["seed"], frames=f["frames"],
                       radius_m=float(np.clip(size * f["radius_factor"], 0.15, 0.6)),
                       elevation_deg=f["elevation_deg"],
                       elevation_swing_deg=f["elevation_swing_deg"], loops=f["loops"],
                       ar_noise_mm=f["ar_noise_mm"], ar_walk_mm=f["ar_walk_mm"],
                       ar_drift_mm=f["ar_drift_mm"], ar_rot_deg=f["ar_rot_deg"])
    mesh = SimpleNamespace(extents=np.array([size, 0.6 * size, size]))
    world = SimpleNamespace(centre=np.array([0.0, -0.7, 0.0]), table_y=-0.7, board=None,
                            plate=None, items=[SimpleNamespace(mesh=mesh)])
    poses = true_poses(spec, world)
    ar, _ = ar_poses(spec, poses, true_intrinsics(spec))
    rng = np.random.default_rng([f["seed"], 55])
    s_true = float(rng.uniform(0.2, 3.0))
    R = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    src = (poses[:, :3, 3] - rng.normal(size=3)) @ R / s_true
    dst = ar[:, :3, 3]
    rec: dict = {"registered": len(src), "frames": len(src)}
    plain = robust_sim3(src, dst, max_error=0.03).sim3.s
    fit = fit_scale_with_drift(src, dst, np.arange(len(src), dtype=float), max_error=0.03)
    rec["sim3"] = {"scale_error_pct": round((plain / s_true - 1) * 100, 4)}
    rec["drift_gls"] = {"scale_error_pct": round((fit.sim3.s / s_true - 1) * 100, 4),
                        "scale_se_pct": round(fit.scale_se_rel * 100, 4)}
    # the renderer's own error levels (ar_poses): white noise and walk, per axis
    n = len(src)
    bound = scale_bound(poses[:, :3, 3], np.arange(n, dtype=float),
                        f["ar_noise_mm"] / 1000 / np.sqrt(3),
                        f["ar_walk_mm"] / 1000 / np.sqrt(3 * max(n - 1, 1)))
    rec["bound_se_pct"] = round(bound * 100, 4)
    return rec


def run(set_name: str, gen_dir: Path, work: Path, *, count: int | None = None,
        mode: str = "scale", max_frames: int | None = 60,
        max_size: tuple[int, int] | None = (640, 480), deadline: float | None = None) -> dict:
    """Render (if missing) and run the first `count` scenes of a set; stops at `deadline`
    (time.time()) between scenes, so that a long suite can be cut to the time there is."""
    if mode == "remesh":
        return _remesh(set_name, gen_dir, work, deadline)
    records: list[dict] = []
    work.mkdir(parents=True, exist_ok=True)
    for i in range(count or SETS[set_name][1]):  # ar mode: count may exceed the set
        if deadline and time.time() > deadline:
            log(f"generalisation: deadline reached after {len(records)} scenes")
            break
        f = _capped(draw_factors(set_name, i), max_frames, max_size)
        if mode == "ar":
            records.append({"scene": scene_name(f), "factors": f, **_ar_run(f)})
            continue
        if mode == "observability":
            log(f"generalisation: {scene_name(f)} (observability)")
            records.append({"scene": scene_name(f), "factors": f, **observability.measure(f)})
            (work / f"records-{set_name}-{mode}.json").write_text(json.dumps(records, indent=1))
            continue
        folder = gen_dir / scene_name(f)
        _wait_for_other_renderer(folder)
        if not (folder / "factors.json").exists():
            render_scene(f, folder)
        log(f"generalisation: {scene_name(f)} ({mode})")
        ws = work / scene_name(f)
        try:
            res = (_scale_run(folder / "scene", folder / "gt", ws) if mode == "scale"
                   else {"variants": full_run(folder, f, ws)})
        except Exception as e:  # noqa: BLE001 - one failed scene is a result, not the end
            res = {"failed": f"{type(e).__name__}: {getattr(e, 'message', e)}"}
        records.append({"scene": scene_name(f), "factors": f, **res})
        # the suite runs for an hour or more: what is done survives an interruption
        (work / f"records-{set_name}-{mode}.json").write_text(json.dumps(records, indent=1))
    return {"set": set_name, "mode": mode, "max_frames": max_frames,
            "max_size": list(max_size) if max_size else None, "records": records}


def _remesh(set_name: str, gen_dir: Path, work: Path, deadline: float | None) -> dict:
    """The `full` records of a set, each run again from its mesh stage (`remesh_run`)."""
    path = work / f"records-{set_name}-full.json"
    records = json.loads(path.read_text())
    for r in records:
        if deadline and time.time() > deadline:
            log("generalisation: deadline reached; the rest keep their first runs")
            break
        if "variants" not in r:
            continue
        log(f"generalisation: {r['scene']} (remesh)")
        r["variants"] = remesh_run(gen_dir / r["scene"], r["factors"], work / r["scene"],
                                   r["variants"])
        path.write_text(json.dumps(records, indent=1))
    return {"set": set_name, "mode": "full", "max_frames": 60, "max_size": [640, 480],
            "records": records}


def _wait_for_other_renderer(folder: Path, timeout_s: float = 900) -> None:
    """A generator started beside the suite may be rendering this scene right now."""
    t0 = time.time()
    while (folder / ".scene.partial").exists() and not (folder / "factors.json").exists():
        if time.time() - t0 > timeout_s:
            return
        time.sleep(5)


def _errors(recs: list[dict], est: str) -> np.ndarray:
    return np.array([r[est]["scale_error_pct"] for r in recs
                     if "scale_error_pct" in r.get(est, {})])


def _summary_row(label: str, recs: list[dict], bound: bool = False) -> list:
    row: list = [label, len(recs)]
    for est in ESTIMATORS:
        e = _errors(recs, est)
        row += [fmt(np.abs(e).mean() if len(e) else None, 3),
                fmt(np.abs(e).max() if len(e) else None, 3)]
    ok = [r for r in recs if "scale_se_pct" in r.get("drift_gls", {})]
    cover = [abs(r["drift_gls"]["scale_error_pct"]) <= 2 * r["drift_gls"]["scale_se_pct"]
             for r in ok]
    row.append(f"{sum(cover)}/{len(cover)}" if cover else "–")
    row.append(fmt(np.mean([r["drift_gls"]["scale_se_pct"] for r in ok]) if ok else None, 3))
    if bound:
        b = np.array([r["bound_se_pct"] for r in recs if "bound_se_pct" in r])
        # an unbiased estimator with normal errors at the bound: E|e| = sqrt(2/pi) SE
        row += [fmt(b.mean() if len(b) else None, 3),
                fmt(np.sqrt(2 / np.pi) * b.mean() if len(b) else None, 3)]
    return row


def _breakdown(recs: list[dict], bound: bool = False) -> list[list]:
    rows = [_summary_row("all", recs, bound)]
    for fam in sorted({r["factors"]["family"] for r in recs}):
        rows.append(_summary_row(f"family {fam}",
                                 [r for r in recs if r["factors"]["family"] == fam], bound))
    for key, edges in BINS.items():
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sub = [r for r in recs if lo <= r["factors"][key] < hi]
            if sub:
                rows.append(_summary_row(f"{key} {lo}–{hi:g}", sub, bound))
    return rows


def section(data: dict) -> str:
    recs = [r for r in data["records"] if "failed" not in r]
    failed = [r for r in data["records"] if "failed" in r]
    size = data.get("max_size")
    caps = f", frames capped at {data.get('max_frames')}" if data.get("max_frames") else ""
    caps += f", images at most {size[0]}x{size[1]}" if size else ""
    lines = [f"Set **{data['set']}**, mode `{data['mode']}`{MODES[data['mode']]}: "
             f"{len(data['records'])} scenes "
             f"drawn by tools/scene_generator.py{caps}; {len(failed)} failed"
             + (" (runs that failed count in the tables' ok/run)" if data["mode"] == "full"
                else "")
             + (" (the run was cut short for time: the first scenes of the set)."
                if data.get("partial") else "."), ""]
    remeshed = sum("remesh_s" in v for r in recs for v in r.get("variants", {}).values())
    if remeshed:
        lines[0] += (f" {remeshed} runs were made again from the mesh stage (mode `remesh`: "
                     "the same SfM, masks and dense points); their time and memory are the "
                     "first, whole runs'.")
    n_set = SETS[data["set"]][1]
    if len(data["records"]) > n_set:
        lines += [f"Scenes past the set's {n_set} are further draws from the same factor "
                  "distribution (seeds after the set's, never used for tuning).", ""]
    bound = any("bound_se_pct" in r for r in recs)
    if data["mode"] in ("scale", "ar"):
        lines += [
            "Scale error = the estimator's metric scale against the scale that maps the same "
            "SfM model onto the true camera centres, in %. sim3 is the baseline (plain robust "
            "Sim3, run on the same model in the same process); drift_gls models the AR error "
            "as white noise + a random walk. Cover = scenes whose |error| ≤ 2 × the reported "
            "standard error.", "",
            table(["scenes", "n", "sim3 mean abs %", "sim3 max abs %", "drift_gls mean abs %",
                   "drift_gls max abs %", "cover 2σ", "mean SE %"]
                  + (["bound SE %", "bound mean abs %"] if bound else []),
                  _breakdown(recs, bound))]
        if bound:
            lines += ["", BOUND_NOTE]
    if data["mode"] == "scale":
        lines += [
            "", "<details><summary>Per scene</summary>", "",
            table(["scene", "frames reg.", "walk mm", "noise mm", "sim3 %", "drift_gls %",
                   "SE %", "SfM s"],
                  [[r["scene"], f"{r.get('registered')}/{r.get('frames')}",
                    r["factors"]["ar_walk_mm"], r["factors"]["ar_noise_mm"],
                    fmt(r.get("sim3", {}).get("scale_error_pct"), 3),
                    fmt(r.get("drift_gls", {}).get("scale_error_pct"), 3),
                    fmt(r.get("drift_gls", {}).get("scale_se_pct"), 3), r.get("sfm_s")]
                   for r in recs]), "", "</details>"]
    elif data["mode"] == "full":
        lines += full_section(recs, BINS)
    elif data["mode"] == "observability":
        lines += observability.section_lines(recs)
    for r in failed:
        lines.append(f"- {r['scene']}: {r['failed']}")
    for r in recs:
        errs = [f"{est}: {r[est]['error']}" for est in ESTIMATORS if "error" in r.get(est, {})]
        if errs:
            # the pipeline would map such a model again with full bundle adjustment
            lines.append(f"- {r['scene']}, no scale (SfM model bent?): {'; '.join(errs)}")
    lines += ["", stamp(data["machine"])]
    return "\n".join(lines)


def load(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def from_records(work: Path, set_name: str, mode: str = "scale", max_frames: int | None = 60,
                 max_size: tuple[int, int] | None = (640, 480)) -> dict:
    """The suite's data from the per-scene records of a run that was cut short."""
    records = json.loads((work / f"records-{set_name}-{mode}.json").read_text())
    return {"set": set_name, "mode": mode, "max_frames": max_frames,
            "max_size": list(max_size) if max_size else None, "records": records,
            "partial": True}
