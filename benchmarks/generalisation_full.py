"""Generalisation suite, mode `full`: the whole pipeline on each drawn scene, three ways.

- `exact`: the scene rendered again with its mask faults off (same seed: the same images);
- `drawn`: the masks as the scene draws them (eroded/dilated by 1-4 px, ragged, a missed
  frame, a false blob), run only where the scene has a fault;
- `none`: no masks at all (the pipeline's automatic masks).

SfM does not read the masks, so the three runs share one: each variant is written, in turn,
to the same capture folder (the SfM stage's key is the image paths, intrinsics and AR
centres) and runs in a copy of the exact run's workspace with `--force masks`.  Every run is
a measured `vole-mvs reconstruct` child (wall time, peak memory of its process tree); the
exact run's time is a fresh run's.  The records keep the 90 % interval, the alternatives and
the scale error against the true cameras, for the breakdown and the interval's calibration.

Mode `remesh` (`remesh_run`) runs each finished workspace of a `full` run again from the mesh
stage, for a change that touches only meshing or the interval: the same SfM, masks and
dense points, so the difference is the change's alone.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from tools.gt_compare import camera_errors
from tools.scene_generator import render_scene
from tools.strip_masks import strip_masks

from .common import VOLE, env
from .metrics import error_pct
from .proc import run_measured
from .report import fmt, table

VARIANTS = ("exact", "drawn", "none")
ALTERNATIVES = ("graphcut_ml", "hull_ml", "fused_ml")
FAULTS = {"mask_error_px": 0.0, "mask_missed_frames": 0, "mask_false_blobs": 0}
"""The factors that make the drawn masks wrong, and their values when the masks are exact."""


def has_mask_faults(f: dict) -> bool:
    return any(f[k] != v for k, v in FAULTS.items())


def exact_scene(folder: Path, f: dict) -> Path:
    """The scene with exact masks: the drawn one, or a render without the mask faults."""
    if not has_mask_faults(f):
        return folder / "scene"
    twin = folder.with_name(folder.name + "-exact")
    if not (twin / "factors.json").exists():
        render_scene({**f, **FAULTS}, twin)
    return twin / "scene"


def _images_digest(scene: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(scene.rglob("*")):
        if p.is_file() and p.suffix.lower() in (".jpg", ".jpeg", ".png") and \
                "mask" not in p.parent.name.lower():
            h.update(p.relative_to(scene).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def variant_source(folder: Path, f: dict, variant: str) -> tuple[Path, bool]:
    """The capture a mask variant runs on, and whether it keeps its masks."""
    if variant == "drawn":
        return folder / "scene", True
    return exact_scene(folder, f), variant == "exact"


def _write_capture(src: Path, masks: bool, dst: Path) -> None:
    shutil.rmtree(dst, ignore_errors=True)
    if masks:
        shutil.copytree(src, dst, copy_function=os.link)
    else:
        strip_masks(src, dst)


def _run(capture: Path, out: Path, gt_dir: Path, *extra: str) -> dict:
    log = out.with_name(out.name + ".log")
    argv = [str(VOLE), "reconstruct", str(capture), "--out", str(out), "--quiet", *extra]
    m = run_measured(argv, log=log, env=env(), timeout=3600)
    rec = {"rc": m.returncode, "wall_s": round(m.seconds, 1), "peak_mb": round(m.peak_mb)}
    if m.returncode != 0 or not (out / "report.json").exists():
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
        return {**rec, "failed": (lines or ["(no output)"])[-1][:300]}
    return {**rec, **_from_report(json.loads((out / "report.json").read_text()), out, gt_dir)}


def _from_report(r: dict, out: Path, gt_dir: Path) -> dict:
    from vole_mvs.colmap.model import read_model

    gt = r["gt_volume_ml"]
    lo, hi = r["volume_ml_ci"]
    alt = {k: v for a in r["alternatives"].values() for k, v in a.items()
           if k in ALTERNATIVES}
    cam = camera_errors(read_model(out / "sparse"), gt_dir)
    return {"volume_ml": r["volume_ml"], "gt_volume_ml": gt,
            "volume_error_pct": round(error_pct(r["volume_ml"], gt), 3),
            "method": r["method"], "ci": [lo, hi], "covered": lo <= gt <= hi,
            "half_width_pct": round((hi - lo) / 2 / r["volume_ml"] * 100, 2),
            "uncertainty": r.get("uncertainty"),
            "alternatives_error_pct": {k: round(error_pct(v, gt), 3)
                                       for k, v in alt.items() if v},
            "registered": f"{r['images_registered']}/{r['images_total']}",
            "mask_source": r.get("mask_source"),
            "scale_error_pct": round(cam["scale_error_pct"], 4),
            "scale_se_pct": r["scale"].get("scale_se_pct"),
            "seconds": r["seconds"], "warnings": len(r.get("warnings", []))}


def full_run(folder: Path, f: dict, work: Path) -> dict:
    """The three variants of one scene; {variant: record} (drawn only where faulty)."""
    work.mkdir(parents=True, exist_ok=True)
    gt_dir = folder / "gt"
    capture = work / "capture"  # one path for every variant: the SfM stage is reused
    todo = ["exact", "none"]
    if has_mask_faults(f):
        if _images_digest(exact_scene(folder, f)) != _images_digest(folder / "scene"):
            raise RuntimeError("the exact-mask render's images differ from the drawn scene's")
        todo.insert(1, "drawn")
    recs: dict = {}
    for variant in todo:
        _write_capture(*variant_source(folder, f, variant), capture)
        out = work / variant
        shutil.rmtree(out, ignore_errors=True)
        if variant == "exact":
            recs[variant] = _run(capture, out, gt_dir)
            continue
        if "failed" in recs["exact"]:
            recs[variant] = _run(capture, out, gt_dir)  # its own SfM, then
            continue
        shutil.copytree(work / "exact", out, symlinks=True)
        recs[variant] = _run(capture, out, gt_dir, "--force", "masks")
    return recs


def remesh_run(folder: Path, f: dict, work: Path, old: dict) -> dict:
    """Each variant's finished workspace again from the mesh stage (`--force mesh`): the
    same SfM, masks and dense points under the current meshing and interval. A record keeps
    its first run's time and memory (a whole run's); `remesh_s` is this run's."""
    recs: dict = {}
    for variant, rec in old.items():
        out = work / variant
        if "failed" in rec or not (out / "report.json").is_file():
            recs[variant] = rec
            continue
        _write_capture(*variant_source(folder, f, variant), work / "capture")
        new = _run(work / "capture", out, folder / "gt", "--force", "mesh")
        if "failed" in new:
            recs[variant] = {**rec, "remesh_failed": new["failed"]}
            continue
        recs[variant] = {**new, "remesh_s": new["wall_s"], "wall_s": rec["wall_s"],
                         "peak_mb": rec["peak_mb"], "seconds": rec["seconds"]}
    return recs


def _ok(recs: list[dict], variant: str) -> list[dict]:
    return [r["variants"][variant] for r in recs
            if variant in r["variants"] and "failed" not in r["variants"][variant]]


def shape_error_pct(v: dict) -> float | None:
    """The volume error with the metric scale's share taken out: what the dense and mesh
    stages got wrong in the model's own frame. A stage after the scale is judged by it, since
    a scale error of s % moves every volume by ~3s % whatever the shape, and a shape made
    right can then read worse (a shape 2 % short under a scale 1 % long reads +1 %)."""
    if v.get("scale_error_pct") is None:
        return None
    k = (1 + v["scale_error_pct"] / 100) ** 3
    return round(((1 + v["volume_error_pct"] / 100) / k - 1) * 100, 3)


def _row(label: str, runs: list[dict], n: int) -> list:
    e = np.abs([v["volume_error_pct"] for v in runs])
    shape = [abs(x) for x in map(shape_error_pct, runs) if x is not None]
    cover = [v["covered"] for v in runs]
    return [label, f"{len(runs)}/{n}",
            fmt(e.mean() if len(e) else None),
            fmt(np.mean(shape) if shape else None), fmt(np.median(e) if len(e) else None),
            fmt(e.max() if len(e) else None), f"{int((e <= 4).sum())}" if len(e) else "–",
            f"{sum(cover)}/{len(cover)}" if cover else "–",
            fmt(np.mean([v["half_width_pct"] for v in runs]) if runs else None, 1),
            fmt(np.mean([v["wall_s"] for v in runs]) if runs else None, 0),
            max((v["peak_mb"] for v in runs), default="–")]


SUMMARY_HEAD = ["masks", "ok/run", "MAPE %", "shape MAPE %", "median |e| %", "max |e| %",
                "≤ 4 %", "90 % CI covers", "mean half-width %", "mean s", "peak MB"]


def _groups(recs: list[dict], bins: dict) -> list[tuple[str, list[dict]]]:
    out = [("all", recs)]
    for fam in sorted({r["factors"]["family"] for r in recs}):
        out.append((f"family {fam}", [r for r in recs if r["factors"]["family"] == fam]))
    for key, edges in bins.items():
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sub = [r for r in recs if lo <= r["factors"][key] < hi]
            if sub:
                out.append((f"{key} {lo}–{hi:g}", sub))
    return out


def _mape(runs: list[dict], key: str | None = None) -> str:
    e = [v["volume_error_pct"] if key is None else v["alternatives_error_pct"].get(key)
         for v in runs]
    e = [abs(x) for x in e if x is not None]
    return f"{np.mean(e):.2f} ({len(e)})" if e else "–"


def full_section(recs: list[dict], bins: dict) -> list[str]:
    """The mode's tables: per mask variant, per factor, the alternatives, the scale."""
    lines = ["", "Volume error = (vole-mvs − truth) / truth. `exact`: the scene's own images "
             "with exact masks; `drawn`: its faulty masks (only the scenes that draw a fault); "
             "`none`: no masks. One SfM per scene, shared by its three runs. Shape: the "
             "volume error with the metric scale's share taken out (`shape_error_pct`).", "",
             table(SUMMARY_HEAD, [_row(v, _ok(recs, v),
                                       sum(v in r["variants"] for r in recs))
                                  for v in VARIANTS]), "",
             "MAPE % (scenes) by factor:", "",
             table(["scenes", *VARIANTS],
                   [[label, *(_mape(_ok(sub, v)) for v in VARIANTS)]
                    for label, sub in _groups(recs, bins)]), "",
             "Each alternative alone, MAPE % (scenes): the run computes all three whatever "
             "it chooses (`auto` is the fused mesh; runs made before 2026-12-15 chose the "
             "hull where the cut was > 1.05× or < 0.5× the hull).", "",
             table(["masks", "chosen", *(k[:-3] for k in ALTERNATIVES)],
                   [[v, _mape(_ok(recs, v)), *(_mape(_ok(recs, v), k) for k in ALTERNATIVES)]
                    for v in VARIANTS])]
    lines += ["", *_interval_lines(recs)]
    if any("now" in v for r in recs for v in r["variants"].values()):
        lines += ["", *_now_lines(recs)]
    ex = _ok(recs, "exact")
    se = [(v["scale_error_pct"], v["scale_se_pct"]) for v in ex if v.get("scale_se_pct")]
    if se:
        err = np.abs([a for a, _ in se])
        lines += ["", f"Metric scale against the true cameras (exact runs): mean |error| "
                  f"{err.mean():.3f} %, max {err.max():.3f} %; the reported SE covers it at "
                  f"2σ in {sum(abs(a) <= 2 * b for a, b in se)}/{len(se)}."]
    lines += ["", "<details><summary>Per scene (volume error %; ✗: outside the 90 % interval; "
              "under the current rules where the records have them, the run's own figure and "
              "method in brackets where it chose another mesh)</summary>", "",
              table(["scene", *VARIANTS],
                    [[r["scene"], *(_cell(r["variants"].get(v)) for v in VARIANTS)]
                     for r in recs]), "", "</details>"]
    return lines


def _cell(v: dict | None) -> str:
    """As run; where the current rules give another figure, that first (as run after)."""
    if v is None:
        return "–"
    if "failed" in v:
        return f"failed: {v['failed'][:80]}"
    ran = f"{v['volume_error_pct']:+.2f} {v['method']}" + ("" if v["covered"] else " ✗")
    now = v.get("now")
    if now is None:
        return ran
    cell = f"{now['volume_error_pct']:+.2f}" + ("" if now["covered"] else " ✗")
    return cell if v["method"] == "fused" else f"{cell} (ran {ran})"


def _interval_lines(recs: list[dict]) -> list[str]:
    """Coverage of the shipped 90 % interval, and the `inflate` this set alone would need
    (the 90th percentile of |error| / half-width, times the shipped factor): a check of
    the calibration, not a fit (the factor is chosen elsewhere)."""
    runs = [v for var in VARIANTS for v in _ok(recs, var)]
    if not runs:
        return []
    inflate = runs[0].get("inflate") or runs[0]["uncertainty"]["inflate"]
    ratio = np.array([abs(v["volume_ml"] - v["gt_volume_ml"]) / max(1e-9, v["volume_ml"]
                      * v["half_width_pct"] / 100) for v in runs])
    by = ", ".join(f"{var} {sum(v['covered'] for v in _ok(recs, var))}/{len(_ok(recs, var))}"
                   for var in VARIANTS if _ok(recs, var))
    return [f"90 % interval (inflate {inflate}): covers the truth in "
            f"{int((ratio <= 1).sum())}/{len(runs)} runs ({by}); mean half-width "
            f"{np.mean([v['half_width_pct'] for v in runs]):.1f} %. This set alone would need "
            f"inflate {inflate * float(np.quantile(ratio, 0.9)):.2f} for 90 %."]


def _now(recs: list[dict]) -> list[dict]:
    """The records with each run replaced by its `now` figures (benchmarks/interval_fit)."""
    return [{**r, "variants": {k: v["now"] for k, v in r["variants"].items() if "now" in v}}
            for r in recs]


def _now_lines(recs: list[dict]) -> list[str]:
    now = _now(recs)
    k = next(v["inflate"] for r in now for v in r["variants"].values())
    return [f"**Under the current rules** (`auto` = the fused mesh whatever the cut-to-hull "
            f"ratio; the mask part from the median view; the scale part from the drift fit's "
            f"own standard error; inflate {k}, chosen on the tuning set), recomputed from "
            "the same runs' reports (benchmarks/interval_fit.py):", "",
            table(SUMMARY_HEAD, [_row(v, _ok(now, v), sum(v in r["variants"] for r in recs))
                                 for v in VARIANTS]), "", *_interval_lines(now)]
