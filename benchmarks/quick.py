"""The quick suite: one 40-frame 640x480 scene (the bundled demo), ours against the hull."""

from __future__ import annotations

from pathlib import Path

from . import plots
from .common import BenchScene, log, run_vole
from .metrics import mean_std
from .report import CHAMFER_HEAD, CHAMFER_NOTE, Sink, chamfer_cell, fmt, pm, stamp, table

METHODS = ("auto", "hull")


def run(bs: BenchScene, workdir: Path, repeats: int = 1) -> dict:
    runs = []
    for m in METHODS:
        for r in range(repeats):
            log(f"quick {bs.name} --method {m} repeat {r + 1}/{repeats}")
            rec = run_vole(bs, workdir / "quick" / f"{bs.name}-{m}-r{r}", "--method", m)
            runs.append({**rec, "method_arg": m, "repeat": r})
    return {"scene": bs.name, "runs": runs, "repeats": repeats}


def section(data: dict, sink: Sink) -> str:
    heads = ["scene", "method", "GT mL", "estimate mL", "error %", CHAMFER_HEAD, "seconds",
             "peak MB", "registered"]
    rows = []
    for m in METHODS:
        rs = [r for r in data["runs"] if r["method_arg"] == m]
        ok = [r for r in rs if "failed" not in r]
        if not ok:
            rows.append([data["scene"], m, rs[0]["gt_volume_ml"] if rs else None,
                         f"failed: {rs[0]['failed'] if rs else 'not run'}"] + [""] * 5)
            continue
        rows.append([data["scene"], f"--method {m} ({ok[0]['method']})", ok[0]["gt_volume_ml"],
                     pm(*mean_std(r["volume_ml"] for r in ok)),
                     pm(*mean_std(r["error_pct"] for r in ok)),
                     chamfer_cell(ok),
                     pm(*mean_std(r["seconds"]["total"] for r in ok), nd=1),
                     fmt(max(r["peak_mb"] for r in ok), 0),
                     f"{ok[0]['images_registered']}/{ok[0]['images_total']}"])
    first = [r for r in data["runs"] if r["repeat"] == 0 and "failed" not in r]
    parts = [stamp(data["machine"]), table(heads, rows), CHAMFER_NOTE]
    if first:
        p = plots.stage_bars(sink.plot_path("quick_stage_seconds"),
                             [f"--method {r['method_arg']}" for r in first],
                             [plots.split_sfm(r) for r in first],
                             f"{data['scene']}: seconds per stage")
        parts.append(sink.link(p, "quick: seconds per stage"))
    return "\n\n".join(parts)
