"""Issue 12: real photographs (the Middlebury templeRing) against plain COLMAP, same run.

Plain COLMAP is run as a user would script it, every step with COLMAP's own defaults:
`colmap feature_extractor` (8192 SIFT, first octave -1, one camera per image), then
`colmap sequential_matcher` or `colmap exhaustive_matcher` (for 47 images both are
plausible choices: one row each), then `colmap mapper`. Each step is its own measured child;
the features are extracted once and the database copied for the second matcher, the
extraction's time counted in both rows. A third row is what a user who only points COLMAP at
the photographs runs: `colmap automatic_reconstructor` with its defaults (individual photos,
high quality; sparse only in this build without CUDA), which matches fewer than 200 images
exhaustively (COLMAP's AutomaticReconstructionController). vole-mvs runs `reconstruct` with
its defaults on the native layout (camera centres), the transforms.json layout (full poses)
and the native layout without its masks (tools/strip_masks.py), and on the native layout
with `--preset fast`, each a measured child.

The one option given to COLMAP is `use_gpu 0` (for extraction and matching, or the automatic
reconstructor's own): this build has no CUDA, and its OpenGL SiftGPU aborts without a display
(`opengl_utils.cc: Check failed: context_.create()`), so a user on a headless machine has to
pass it too.

The truth is the published tight bounding box (tools/temple.PUBLISHED_BOX, in the world
tools/temple.py writes): the mesh's extents are checked per axis. Plain COLMAP's model has
no metric scale, so only its registration and time are compared.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from .common import VOLE, _last_error, env, fresh, log
from .proc import run_measured
from .report import fmt, stamp, table

MATCHERS = ("sequential", "exhaustive")
NO_GPU = {"feature_extractor": {"SiftExtraction.use_gpu": 0},
          "matcher": {"SiftMatching.use_gpu": 0}}
VOLE_ROWS = ("native", "transforms", "native-no-masks", "native-fast")
"""vole-mvs runs, in order; the ones after the first are skipped past the deadline."""
ROW_RUNS = {"native-fast": ("native", ("--preset", "fast"))}
"""Rows that run another row's capture with options: label -> (capture, extra arguments)."""
MAPPER_RERUNS = 2
"""Extra mapper runs per plain-COLMAP row, to show how much its registration varies."""
TARGET_TIME_RATIO = 0.5
EXTENT_TOLERANCE = 0.03


def registered_per_model(sparse_dir: Path) -> list[int]:
    """Registered images of each model the mapper wrote (0/, 1/, ...), most first."""
    import pycolmap

    counts = [int(pycolmap.Reconstruction(str(d)).num_reg_images())
              for d in sorted(sparse_dir.iterdir()) if (d / "images.bin").exists()]
    return sorted(counts, reverse=True)


def _colmap_step(command: str, options: dict, work: Path, name: str | None = None) -> dict:
    from vole_mvs.colmap.binary import build_argv, find_colmap

    argv = build_argv(find_colmap(), command, {"log_to_stderr": 1, **options})
    m = run_measured(argv, log=work / f"{name or command}.log", env=env())
    return {"rc": m.returncode, "seconds": round(m.seconds, 2), "peak_mb": round(m.peak_mb, 1)}


def _copy_db(src: Path, dst: Path) -> None:
    """A consistent copy of an SQLite database (its -wal file may still hold rows)."""
    import sqlite3

    with sqlite3.connect(src) as a, sqlite3.connect(dst) as b:
        a.backup(b)
    a.close()
    b.close()


def plain_colmap(images: Path, work: Path, matcher: str, *, extracted: Path | None = None
                 ) -> dict:
    """COLMAP's defaults on `images`; `extracted`: the folder of an earlier call whose
    extraction (its features-only database and record) is copied instead of extracting."""
    fresh(work)
    work.mkdir()
    db = work / "database.db"
    if extracted is not None:
        _copy_db(extracted / "extracted.db", db)
        steps = {"extract": json.loads((extracted / "extract.json").read_text())}
    else:
        steps = {"extract": _colmap_step("feature_extractor",
                                         {"database_path": db, "image_path": images,
                                          **NO_GPU["feature_extractor"]}, work)}
        (work / "extract.json").write_text(json.dumps(steps["extract"]) + "\n")
        if steps["extract"]["rc"] == 0:
            # the features alone, before this row's matches go into the database
            _copy_db(db, work / "extracted.db")
    if steps["extract"]["rc"] == 0:
        steps["match"] = _colmap_step(f"{matcher}_matcher",
                                      {"database_path": db, **NO_GPU["matcher"]}, work)
    if steps.get("match", {}).get("rc") == 0:
        steps["map"] = _colmap_step("mapper", {"database_path": db, "image_path": images,
                                               "output_path": _fresh_dir(work / "sparse")},
                                    work)
    models = registered_per_model(work / "sparse")
    rec = {"tool": "colmap", "matcher": matcher, "images_total": len(list(images.iterdir())),
           "images_registered": models[0] if models else 0, "models": len(models),
           "registered_per_model": models, "steps": steps,
           "seconds": round(sum(s["seconds"] for s in steps.values()), 2),
           "peak_mb": max(s["peak_mb"] for s in steps.values()),
           "extraction_reused": extracted is not None}
    if "map" in steps:
        rec["mapper_reruns"] = mapper_reruns(db, images, work, MAPPER_RERUNS)
    failed = [k for k, s in steps.items() if s["rc"] != 0]
    if failed == ["map"]:
        rec["failed"] = "mapper: no model" + _mapper_why(work / "mapper.log")
    elif failed or len(steps) < 3:
        rec["failed"] = f"colmap step {failed[0] if failed else 'missing'} failed"
    return rec


def automatic_colmap(images: Path, work: Path) -> dict:
    """`colmap automatic_reconstructor` with its defaults on `images`, one measured child."""
    from vole_mvs.colmap.binary import build_argv, find_colmap

    fresh(work)
    work.mkdir()
    argv = build_argv(find_colmap(), "automatic_reconstructor",
                      {"log_to_stderr": 1, "workspace_path": work, "image_path": images,
                       "use_gpu": 0})
    m = run_measured(argv, log=work / "automatic_reconstructor.log", env=env())
    step = {"rc": m.returncode, "seconds": round(m.seconds, 2), "peak_mb": round(m.peak_mb, 1)}
    sparse = work / "sparse"
    models = registered_per_model(sparse) if sparse.is_dir() else []
    rec = {"tool": "colmap", "matcher": "automatic", "images_total": len(list(images.iterdir())),
           "images_registered": models[0] if models else 0, "models": len(models),
           "registered_per_model": models, "steps": {"automatic": step},
           "seconds": step["seconds"], "peak_mb": step["peak_mb"], "extraction_reused": False}
    if m.returncode != 0:
        rec["failed"] = "automatic_reconstructor failed" + _mapper_why(
            work / "automatic_reconstructor.log")
    elif not models:
        rec["failed"] = "automatic_reconstructor: no model"
    return rec


def _fresh_dir(path: Path) -> Path:
    fresh(path).mkdir()
    return path


def _mapper_why(log_path: Path) -> str:
    """COLMAP's reason, e.g. '=> No good initial image pair found.', when it gives one."""
    why = [ln.strip() for ln in log_path.read_text(errors="replace").splitlines()
           if ln.strip().startswith("=>")]
    return f" ({why[-1].lstrip('=> ').rstrip('.')})" if why else ""


def mapper_reruns(db: Path, images: Path, work: Path, n: int) -> list[int]:
    """Registered images (largest model) of `n` more mapper runs on the same matches: its
    RANSAC and initial pair are random, a user's single run is one draw of them."""
    out = []
    for i in range(n):
        sparse = _fresh_dir(work / f"sparse-rerun{i + 1}")
        _colmap_step("mapper", {"database_path": db, "image_path": images,
                                "output_path": sparse}, work, name=f"mapper-rerun{i + 1}")
        models = registered_per_model(sparse)
        out.append(models[0] if models else 0)
    return out


def extent_errors(bounds: np.ndarray, box: np.ndarray) -> list[float]:
    """Per-axis (x, y, z) extent error of a mesh's bounds against the box, in %."""
    got, want = bounds[1] - bounds[0], box[1] - box[0]
    return [round(float(v), 2) for v in 100 * (got / want - 1)]


def vole_run(scene: Path, out: Path, label: str, box: np.ndarray, *args: str) -> dict:
    """`vole-mvs reconstruct` with its defaults as a measured child; what it reported."""
    import trimesh

    fresh(out)
    logf = out.with_name(out.name + ".log")
    argv = [str(VOLE), "reconstruct", str(scene), "--out", str(out), "--quiet", *args]
    m = run_measured(argv, log=logf, env=env())
    rec = {"tool": "vole-mvs", "layout": label, "args": list(args), "rc": m.returncode,
           "seconds": round(m.seconds, 2), "peak_mb": round(m.peak_mb, 1)}
    if m.returncode != 0 or not (out / "report.json").exists():
        return {**rec, "failed": _last_error(logf)}
    r = json.loads((out / "report.json").read_text())
    ladder = r.get("sfm", {}).get("ladder", {})
    bounds = trimesh.load(out / "mesh.ply", force="mesh").bounds
    rec.update({
        "images_total": r["images_total"], "images_registered": r["images_registered"],
        "sfm_seconds": r["seconds"].get("sfm"), "stage_seconds": r["seconds"],
        "ladder_rung": ladder.get("rung"),
        "ladder_tried": [(t["rung"], t["registered"]) for t in ladder.get("tried", [])],
        "volume_ml": r["volume_ml"], "method": r["method"], "mask_source": r.get("mask_source"),
        "extent_mm": [round(1000 * float(v), 1) for v in bounds[1] - bounds[0]],
        "extent_error_pct": extent_errors(bounds, box),
        "warnings": r.get("warnings", []),
    })
    return rec


def _scenes(src: Path, work: Path) -> tuple[dict[str, Path], np.ndarray]:
    from tools.strip_masks import strip_masks
    from tools.temple import convert

    scenes = convert(src, fresh(work / "scenes"))
    scenes["native-no-masks"] = strip_masks(scenes["native"], work / "scenes" / "no-masks")
    box = np.array(json.loads((scenes["native"] / "scene.json").read_text())["bbox_m"])
    return scenes, box


def run(src: Path, work: Path, *, deadline: float | None = None, partial: Path | None = None
        ) -> dict:
    """Both plain-COLMAP rows, then the vole-mvs rows (the later ones only before
    `deadline`, a time.time()); `partial` gets the records so far after each run."""
    scenes, box = _scenes(src, work)
    images = scenes["native"] / "images"
    data = {"data": str(src), "box_m": box.tolist(), "load_before": list(os.getloadavg()),
            "colmap": [], "vole": [], "skipped": []}

    def keep() -> None:
        if partial is not None:
            partial.parent.mkdir(parents=True, exist_ok=True)
            partial.write_text(json.dumps(data, indent=1, default=str) + "\n")

    first = None
    for matcher in MATCHERS:
        log(f"realphoto: plain colmap, {matcher} matcher")
        w = work / f"colmap-{matcher}"
        data["colmap"].append(plain_colmap(images, w, matcher, extracted=first))
        first = first or w
        keep()
    log("realphoto: colmap automatic_reconstructor")
    data["colmap"].append(automatic_colmap(images, work / "colmap-automatic"))
    keep()
    for i, label in enumerate(VOLE_ROWS):
        if i and deadline is not None and time.time() > deadline:
            data["skipped"].append(label)
            continue
        log(f"realphoto: vole-mvs, {label}")
        capture, args = ROW_RUNS.get(label, (label, ()))
        data["vole"].append(vole_run(scenes[capture], work / f"vole-{label}", label, box,
                                     *args))
        keep()
    data["load_after"] = list(os.getloadavg())
    data["ratios"] = ratios(data)
    return data


def ratios(data: dict) -> list[dict]:
    """Each vole-mvs row against each plain-COLMAP row: frames and time."""
    out = []
    for v in data["vole"]:
        for c in data["colmap"]:
            if "failed" in v or not c.get("seconds"):
                continue
            out.append({"vole": v["layout"], "colmap": c["matcher"],
                        "registered": [v["images_registered"], c["images_registered"]],
                        "at_least_as_many": v["images_registered"] >= c["images_registered"],
                        "sfm_over_colmap": round(v["sfm_seconds"] / c["seconds"], 3),
                        "total_over_colmap": round(v["seconds"] / c["seconds"], 3)})
    return out


def _colmap_rows(data: dict) -> list[list]:
    rows = []
    for c in data["colmap"]:
        st = c["steps"]
        if "automatic" in st:
            rows.append(["COLMAP automatic_reconstructor (exhaustive matcher)",
                         f"{c['images_registered']}/{c['images_total']}",
                         f"{c['models']} ({', '.join(map(str, c['registered_per_model']))})",
                         "–", "–", "–", "–", fmt(c["seconds"], 0), fmt(c["seconds"], 0),
                         fmt(c["peak_mb"], 0), "–", "–", c.get("failed", "")])
            continue
        ext = st["extract"]["seconds"]
        rows.append([f"COLMAP defaults, {c['matcher']} matcher",
                     f"{c['images_registered']}/{c['images_total']}",
                     f"{c['models']} ({', '.join(map(str, c['registered_per_model']))})",
                     "–", f"{ext:.0f}{' (shared)' if c['extraction_reused'] else ''}",
                     fmt(st.get("match", {}).get("seconds"), 0),
                     fmt(st.get("map", {}).get("seconds"), 0), fmt(c["seconds"], 0),
                     fmt(c["seconds"], 0), fmt(c["peak_mb"], 0), "–", "–",
                     "; ".join(n for n in (c.get("failed", ""), _reruns(c)) if n)])
    return rows


def _reruns(c: dict) -> str:
    again = c.get("mapper_reruns")
    return f"mapper run again: {', '.join(map(str, again))} registered" if again else ""


def _warnings(data: dict) -> list[tuple[str, list[str]]]:
    """The distinct warnings of the vole-mvs runs, in order, each with the runs that gave it."""
    seen: dict[str, list[str]] = {}
    for v in data["vole"]:
        for w in v.get("warnings", []):
            seen.setdefault(w, []).append(v["layout"])
    return list(seen.items())


def _vole_rows(data: dict) -> list[list]:
    rows = []
    index = {w: i + 1 for i, (w, _) in enumerate(_warnings(data))}
    for v in data["vole"]:
        if "failed" in v:
            rows.append([f"vole-mvs, {v['layout']}"] + ["–"] * 7 + [fmt(v["seconds"], 0),
                        fmt(v["peak_mb"], 0), "–", "–", v["failed"]])
            continue
        err = ", ".join(f"{e:+.1f}" for e in v["extent_error_pct"])
        rows.append([f"vole-mvs, {v['layout']}",
                     f"{v['images_registered']}/{v['images_total']}", "1",
                     v["ladder_rung"] or "–", "–", "–", "–", fmt(v["sfm_seconds"], 0),
                     fmt(v["seconds"], 0), fmt(v["peak_mb"], 0), err,
                     f"{fmt(v['volume_ml'], 1)} ({v['method']})",
                     "warnings " + ", ".join(f"[{index[w]}]" for w in v["warnings"])
                     if v.get("warnings") else ""])
    return rows


def _verdicts(data: dict) -> list[str]:
    lines = []
    def yes(ok: bool) -> str:
        return "yes" if ok else "**no**"

    for r in data["ratios"]:
        lines.append(f"- vole-mvs {r['vole']} vs COLMAP {r['colmap']}: registered "
                     f"{r['registered'][0]} vs {r['registered'][1]} (at least as many: "
                     f"{yes(r['at_least_as_many'])}); vole-mvs SfM stage "
                     f"{r['sfm_over_colmap']:.2f}× COLMAP's time (≤ {TARGET_TIME_RATIO}×: "
                     f"{yes(r['sfm_over_colmap'] <= TARGET_TIME_RATIO)}), whole vole-mvs run "
                     f"{r['total_over_colmap']:.2f}× (≤ {TARGET_TIME_RATIO}×: "
                     f"{yes(r['total_over_colmap'] <= TARGET_TIME_RATIO)}).")
    vols = {v["layout"]: v.get("volume_ml") for v in data["vole"]}
    for other in (k for k in vols if k != "native"):
        if vols.get("native") and vols[other]:
            d = 100 * (vols[other] / vols["native"] - 1)
            lines.append(f"- Volume, native {vols['native']:.2f} mL vs {other} "
                         f"{vols[other]:.2f} mL: {d:+.2f} %.")
    for v in data["vole"]:
        if "extent_error_pct" in v:
            bad = [e for e in v["extent_error_pct"] if abs(e) > 100 * EXTENT_TOLERANCE]
            lines.append(f"- {v['layout']}: extents {v['extent_mm']} mm, "
                         f"{'within' if not bad else '**outside**'} "
                         f"{100 * EXTENT_TOLERANCE:.0f} % of the published box on every axis.")
    if data.get("skipped"):
        lines.append(f"- Not run (time box): {', '.join(data['skipped'])}.")
    return lines


def section(data: dict) -> str:
    box = np.array(data["box_m"])
    head = ["run", "registered", "models (images each)", "ladder rung", "extract s",
            "match s", "map s", "SfM s", "total s", "peak MB", "extent error x, y, z %",
            "volume mL", "notes"]
    lb, la = data["load_before"], data.get("load_after", data["load_before"])
    return "\n".join([
        "### Real photographs (Middlebury templeRing, 47 views 640×480)",
        "",
        "Issue 12: real photographs, `python -m benchmarks.run --suite realphoto`. Plain "
        "COLMAP as a user scripts it (`feature_extractor`, `sequential_matcher` or "
        "`exhaustive_matcher`, `mapper`, all defaults but `use_gpu 0`, which a headless "
        "machine needs; the extraction run once for both rows) and COLMAP's own "
        "`automatic_reconstructor` with its defaults (it matches fewer than 200 photos "
        "exhaustively; `use_gpu 0`) against "
        "`vole-mvs reconstruct` with its defaults on the capture written by "
        "tools/temple.py (native layout, transforms.json, native without masks, and "
        "native with `--preset fast`), every "
        "run a measured child of one process. SfM s: COLMAP's three steps (its one "
        "automatic command); vole-mvs's SfM stage (report.json `seconds.sfm`, every "
        "ladder rung it tried). "
        "Registered: the largest model's images. "
        "Extent error: the mesh's extent against the published tight bounding box "
        f"({', '.join(f'{1000 * e:.1f}' for e in box[1] - box[0])} mm). COLMAP's model has "
        "no metric scale: no box check for it.",
        "",
        table(head, _colmap_rows(data) + _vole_rows(data)),
        "",
        *[f"[{i + 1}] {w} ({', '.join(runs)})  " for i, (w, runs) in
          enumerate(_warnings(data))],
        "",
        *_verdicts(data),
        "",
        f"Load average (1, 5, 15 min) before {', '.join(f'{v:.1f}' for v in lb)}, after "
        f"{', '.join(f'{v:.1f}' for v in la)}: the rows' own processes keep up to "
        f"{data['machine']['cpus']} cores busy; a load above that is other work, which slows "
        "every row.",
        "",
        stamp(data["machine"]),
    ])
