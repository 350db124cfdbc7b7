"""Issues 3 and 5: the dev suite through `vole-mvs reconstruct`, repeated, against baselines.

Per scene, `repeats` runs of the default preset (`--method auto`) in fresh workspaces; on the
baseline subset also `--method hull`, `--method graphcut` and the plain COLMAP pipeline
(benchmarks.baseline_colmap), all in the same benchmark run on the same scenes.
"""

from __future__ import annotations

from pathlib import Path

from . import baseline_colmap, plots
from .common import BenchScene, log, run_vole
from .metrics import mape, mean_std, spread_pct
from .report import CHAMFER_HEAD, CHAMFER_NOTE, Sink, chamfer_cell, fmt, pm, stamp, table

BASELINE_SCENES = ("donut", "banana", "concave", "lowtex", "two_items")
"""Scenes that also get baseline (a) and the separate method runs: a ring, a long item, a
concave one, a low-texture one and two items (baseline (a) takes ~3.5 min a scene)."""
TARGET_PIPELINE_RATIO = 0.2
TARGET_PEAK_MB = 4096
TARGET_REPEAT_PCT = 0.5


def run(scenes: list[BenchScene], repeats: int, workdir: Path,
        baseline_scenes: tuple[str, ...] = BASELINE_SCENES, sparse: dict | None = None) -> dict:
    runs, methods, base = [], [], []
    for bs in scenes:
        for r in range(repeats):
            log(f"accuracy {bs.name} repeat {r + 1}/{repeats}")
            runs.append({**run_vole(bs, workdir / "accuracy" / f"{bs.name}-r{r}"), "repeat": r})
    # the baseline reuses the COLMAP model the sparse benchmark just made of the same scene
    lend = {r["scene"]: Path(r["workspace"]) for r in (sparse or {}).get("runs", [])
            if r["variant"] == "colmap" and "failed" not in r}
    chosen = [s for s in scenes if (s.preset or s.name) in baseline_scenes]
    for bs in chosen:
        for m in ("hull", "graphcut"):
            log(f"methods {bs.name} --method {m}")
            methods.append(run_vole(bs, workdir / "methods" / f"{bs.name}-{m}", "--method", m))
        log(f"baseline colmap+poisson {bs.name}")
        base.append(baseline_colmap.measure(bs, workdir / "colmap" / bs.name,
                                            sfm_from=lend.get(bs.name)))
    return {"runs": runs, "methods": methods, "baseline": base, "repeats": repeats,
            "baseline_scenes": [s.name for s in chosen]}


def merge(old: dict, new: dict) -> dict:
    """`new` plus the records of `old` for scenes that `new` did not run (--merge): a suite
    can be completed scene by scene without rerunning what was measured already."""
    redone = {r["scene"] for r in new["runs"]}
    out = dict(new)
    for key in ("runs", "methods", "baseline"):
        out[key] = [r for r in old.get(key, []) if r["scene"] not in redone] + new[key]
    out["baseline_scenes"] = list(dict.fromkeys(
        [s for s in old.get("baseline_scenes", []) if s not in redone] + new["baseline_scenes"]))
    out["machines"] = old.get("machines", [old["machine"]]) + [new["machine"]]
    return out


def _ok(rs: list[dict]) -> list[dict]:
    return [r for r in rs if "failed" not in r]


def per_scene(data: dict) -> list[dict]:
    out = []
    for scene in dict.fromkeys(r["scene"] for r in data["runs"]):
        all_rs = [r for r in data["runs"] if r["scene"] == scene]
        rs = _ok(all_rs)
        s = {"scene": scene, "gt_volume_ml": all_rs[0]["gt_volume_ml"], "runs": len(all_rs),
             "failed": [r["failed"] for r in all_rs if "failed" in r]}
        if rs:
            s["volume"] = mean_std(r["volume_ml"] for r in rs)
            s["error"] = mean_std(r["error_pct"] for r in rs)
            s["hull_error"] = mean_std(r["hull_error_pct"] for r in rs)
            s["graphcut_error"] = mean_std(r["graphcut_error_pct"] for r in rs)
            s["chamfer"] = chamfer_cell(rs)
            s["seconds"] = mean_std(r["seconds"]["total"] for r in rs)
            s["peak_mb"] = max(r["peak_mb"] for r in rs)
            s["methods"] = sorted({r["method"] for r in rs})
            s["registered"] = f"{min(r['images_registered'] for r in rs)}/{rs[0]['images_total']}"
            s["spread_pct"] = spread_pct(r["volume_ml"] for r in rs)
            items = [r["item_errors_pct"] for r in rs]
            s["item_errors"] = [mean_std(e[i] for e in items)[0] for i in range(len(items[0]))]
        out.append(s)
    return out


def _scene_table(rows: list[dict]) -> str:
    heads = ["scene", "GT mL", "runs", "estimate mL", "error %", "per item %",
             "graph cut alone %", "hull alone %", CHAMFER_HEAD, "method", "seconds", "peak MB",
             "registered"]
    body = []
    for s in rows:
        if "volume" not in s:
            body.append([s["scene"], s["gt_volume_ml"], s["runs"],
                         f"failed: {s['failed'][0]}"] + [""] * 9)
            continue
        items = " / ".join(f"{e:+.2f}" for e in s["item_errors"] if e is not None)
        runs = f"{s['runs'] - len(s['failed'])}/{s['runs']}" if s["failed"] else s["runs"]
        body.append([s["scene"], s["gt_volume_ml"], runs, pm(*s["volume"]), pm(*s["error"]),
                     items if len(s["item_errors"]) > 1 else "", pm(*s["graphcut_error"]),
                     pm(*s["hull_error"]), s["chamfer"],
                     ", ".join(s["methods"]), pm(*s["seconds"], nd=1), fmt(s["peak_mb"], 0),
                     s["registered"]])
    return table(heads, body)


def _method_rows(data: dict, rows: list[dict]) -> list[list]:
    """Long table of the baseline subset: every method, with ratios to baseline (a)."""
    out = []
    for scene in data["baseline_scenes"]:
        base = next((b for b in data["baseline"] if b["scene"] == scene), None)
        ours = [r for r in data["runs"] if r["scene"] == scene and r.get("repeat") == 0]
        sep = [r for r in data["methods"] if r["scene"] == scene]
        entries = [("COLMAP + Poisson (a)", base)] + [
            (f"ours --method {r['args'][1]}", r) for r in sep] + [
            ("ours --method auto", r) for r in ours]
        b_ok = base is not None and "failed" not in base
        for label, r in entries:
            if r is None:
                continue
            if "failed" in r:
                out.append([scene, label, f"failed: {r['failed']}"] + [""] * 7)
                continue
            secs = r["seconds"]["total"]
            t_ratio = e_ratio = None
            if b_ok and r is not base:
                t_ratio = secs / base["seconds"]["total"]
                if base["error_pct"]:
                    e_ratio = abs(r["error_pct"]) / abs(base["error_pct"])
            note = ", ".join(r["closed_by"]) if r is base else r.get("method", "")
            if r is base and r.get("sfm_reused"):
                note += "; SfM of the sparse benchmark"
            out.append([scene, label, r["volume_ml"], r["error_pct"],
                        chamfer_cell([r]), secs, fmt(r["peak_mb"], 0),
                        fmt(t_ratio, 3), fmt(e_ratio, 3), note])
    return out


def _colmap_sparse_s(data: dict, sparse: dict | None) -> dict[str, float]:
    """Plain COLMAP extract+match+map seconds per scene: the sparse benchmark's, else the
    SfM of baseline (a)."""
    out = {b["scene"]: sum(b["seconds"].get(k, 0) for k in ("database", "extract", "match",
                                                              "map"))
           for b in data["baseline"] if "failed" not in b}
    for r in (sparse or {}).get("runs", []):
        if r["variant"] == "colmap" and "failed" not in r:
            out[r["scene"]] = r["seconds"]["total"] - r["seconds"].get("scale", 0)
    return out


def pipeline_ratio(data: dict, s: dict, sparse: dict | None) -> float | None:
    colmap_s = _colmap_sparse_s(data, sparse)
    if s["scene"] not in colmap_s or "seconds" not in s:
        return None
    return s["seconds"][0] / colmap_s[s["scene"]]


def _pipeline_ratio(data: dict, rows: list[dict], sparse: dict | None) -> list[str]:
    colmap_s = _colmap_sparse_s(data, sparse)
    lines = []
    for s in rows:
        ratio = pipeline_ratio(data, s, sparse)
        if ratio is None:
            continue
        ok_t, ok_m = ratio <= TARGET_PIPELINE_RATIO, s["peak_mb"] <= TARGET_PEAK_MB
        lines.append(f"- **{s['scene']}**: whole pipeline {s['seconds'][0]:.1f} s vs plain COLMAP "
                     f"sparse (extract+match+map) {colmap_s[s['scene']]:.1f} s = **{ratio:.3f}×** "
                     f"(target ≤ {TARGET_PIPELINE_RATIO}× {'✅' if ok_t else '❌'}); peak "
                     f"{s['peak_mb']:.0f} MB (target ≤ {TARGET_PEAK_MB} MB "
                     f"{'✅' if ok_m else '❌'})")
    if lines and sparse and "machine" in sparse:
        lines.append(f"\n(plain COLMAP times from the sparse benchmark of "
                     f"{sparse['machine']['date']}, or from baseline (a)'s SfM)")
    return lines or ["- (no plain-COLMAP sparse time in this run: run the standard suite)"]


def section(data: dict, sink: Sink, sparse: dict | None = None) -> str:
    rows = per_scene(data)
    ok = [s for s in rows if "error" in s]
    m_all = mape(r["error_pct"] for r in _ok(data["runs"]))
    m_scene = mape(s["error"][0] for s in ok)
    spreads = [(s["scene"], s["spread_pct"]) for s in ok if s.get("spread_pct") is not None]
    stamps = dict.fromkeys(stamp(m) for m in data.get("machines", [data["machine"]]))
    parts = ["\n".join(f"- {s}" if len(stamps) > 1 else s for s in stamps),
             "#### Per scene: ours, default preset, `--method auto`, each run in a fresh "
             "workspace (mean ± std over the runs)",
             _scene_table(rows),
             f"**MAPE** over {len(ok)} scenes (mean errors): **{fmt(m_scene)} %** "
             f"(accuracy {fmt(None if m_scene is None else 100 - m_scene)} %); over all "
             f"{len(_ok(data['runs']))} runs: {fmt(m_all)} %. {CHAMFER_NOTE}"]
    if spreads:
        worst = max(spreads, key=lambda t: t[1])
        parts.append(f"**Repeatability** (max − min volume over the repeats / mean): worst "
                     f"{worst[0]} {worst[1]:.3f} % (target ≤ {TARGET_REPEAT_PCT} % "
                     f"{'✅' if worst[1] <= TARGET_REPEAT_PCT else '❌'}); "
                     + ", ".join(f"{n} {v:.3f} %" for n, v in spreads))
    parts.append("#### Whole pipeline against the plain COLMAP sparse pipeline\n"
                 + "\n".join(_pipeline_ratio(data, rows, sparse)))
    if data["baseline_scenes"]:
        subset = ", ".join(data["baseline_scenes"])
        parts.append(f"#### Methods and baselines on the subset {subset}"
                     " (baseline (a) takes minutes per scene, so only these)\n\nRatios are to "
                     "baseline (a) on the same scene: time ours / (a), |error| ours / |error (a)|.")
        parts.append(table(["scene", "method", "volume mL", "error %", CHAMFER_HEAD, "seconds",
                            "peak MB", "time ÷ (a)", "|error| ÷ (a)", "notes"],
                           _method_rows(data, rows)))
    parts.append(_plots(data, rows, sink))
    return "\n\n".join(parts)


def _plots(data: dict, rows: list[dict], sink: Sink) -> str:
    ok = [s for s in rows if "error" in s]
    if not ok:
        return ""
    names = [s["scene"] for s in ok]
    base = {b["scene"]: b.get("error_pct") for b in data["baseline"]}
    series = {"ours (auto: fused)": [s["error"][0] for s in ok],
              "hull": [s["hull_error"][0] for s in ok],
              "graph cut": [s["graphcut_error"][0] for s in ok]}
    if base:
        series["COLMAP + Poisson (a)"] = [base.get(n) for n in names]
    p1 = plots.grouped_bars(sink.plot_path("accuracy_error_per_scene"), names, series,
                            "volume error %", "Volume error per scene and method")
    first = [r for r in _ok(data["runs"]) if r.get("repeat") == 0]
    p2 = plots.stage_bars(sink.plot_path("accuracy_stage_seconds"), [r["scene"] for r in first],
                          [plots.split_sfm(r) for r in first], "Seconds per stage (first repeat)")
    return (f"{sink.link(p1, 'error per scene')}\n{sink.link(p2, 'seconds per stage')}\n\n"
            "_hull and graph cut in the plot (and the \"alone\" columns) are the alternatives "
            "the `auto` run computed from the same SfM, masks and dense points before fusing "
            "them; the methods table has separate runs._")
