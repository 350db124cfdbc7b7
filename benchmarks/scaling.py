"""Time and peak memory against the number of frames and the image size (one preset)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import plots
from .common import log, run_vole, scene, spec_for
from .report import Sink, fmt, stamp, table

PRESET = "donut"
FRAMES = (40, 80, 160, 320)
SIZES = ((640, 480), (960, 720), (1280, 960))
BASE = (80, 960, 720)
"""The dev-suite capture (80 frames 960x720): the point both sweeps share, run once."""
STAGES = ("sfm", "dense", "mesh")


def run(workdir: Path, *, preset: str = PRESET, frames=FRAMES, sizes=SIZES,
        max_frames: int = 320, repeats: int = 1, base=BASE) -> dict:
    configs = {(n, *base[1:]) for n in frames if n <= max_frames}
    configs |= {(base[0], w, h) for w, h in sizes}
    runs = []
    for n, w, h in sorted(configs):
        spec = spec_for(preset)
        changes = {k: v for k, v in (("frames", n), ("width", w), ("height", h))
                   if getattr(spec, k) != v}
        bs = scene(preset, **changes)
        for r in range(repeats):
            log(f"scaling {bs.name} repeat {r + 1}/{repeats}")
            rec = run_vole(bs, workdir / "scaling" / f"{bs.name}-r{r}")
            runs.append({**rec, "frames": n, "width": w, "height": h, "repeat": r})
    return {"preset": preset, "runs": runs, "base": list(base)}


def slope(x, y) -> float | None:
    """Exponent b of y ~ x^b, least squares in log-log (None below two points)."""
    pts = [(a, b) for a, b in zip(x, y, strict=True) if b is not None and a > 0 and b > 0]
    if len(pts) < 2:
        return None
    lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(lx, ly, 1)[0])


def _axis(data: dict, axis: str) -> list[tuple[float, dict]]:
    """(x, mean record) along one sweep: frames (at 960x720) or pixels (at 80 frames)."""
    ok = [r for r in data["runs"] if "failed" not in r]
    n0, w0, h0 = data["base"]
    if axis == "frames":
        sel = [r for r in ok if (r["width"], r["height"]) == (w0, h0)]
        key = lambda r: r["frames"]  # noqa: E731
    else:
        sel = [r for r in ok if r["frames"] == n0]
        key = lambda r: r["width"] * r["height"]  # noqa: E731
    out = []
    for x in sorted({key(r) for r in sel}):
        rs = [r for r in sel if key(r) == x]
        mean = {"total": float(np.mean([r["seconds"]["total"] for r in rs])),
                "peak_mb": float(np.mean([r["peak_mb"] for r in rs])),
                "error_pct": float(np.mean([r["error_pct"] for r in rs])), "run": rs[0]}
        for st in STAGES:
            mean[st] = float(np.mean([r["seconds"].get(st, 0.0) for r in rs]))
        out.append((x, mean))
    return out


def section(data: dict, sink: Sink) -> str:
    heads = ["frames", "size", "total s", "sfm s", "dense s", "mesh s", "peak MB",
             "registered", "error %", "method"]
    rows = []
    for r in sorted(data["runs"], key=lambda r: (r["frames"], r["width"], r["repeat"])):
        size = f"{r['width']}×{r['height']}"
        if "failed" in r:
            rows.append([r["frames"], size, f"failed: {r['failed']}"] + [""] * 7)
            continue
        s = r["seconds"]
        rows.append([r["frames"], size, s["total"], s.get("sfm"), s.get("dense"), s.get("mesh"),
                     fmt(r["peak_mb"], 0), f"{r['images_registered']}/{r['images_total']}",
                     r["error_pct"], r["method"]])
    parts = [stamp(data["machine"]), f"Preset `{data['preset']}`, default settings, one fresh "
             "workspace per run.", table(heads, rows)]
    growth = []
    n0, w0, h0 = data["base"]
    for axis, label in (("frames", f"frames (at {w0}×{h0})"),
                        ("pixels", f"pixels (at {n0} frames)")):
        pts = _axis(data, axis)
        if len(pts) < 2:
            continue
        xs = [p[0] for p in pts]
        fits = {k: slope(xs, [p[1][k] for p in pts]) for k in ("total", *STAGES, "peak_mb")}
        growth.append(f"- against {label}: time ∝ n^**{fmt(fits['total'])}** (sfm "
                      f"{fmt(fits['sfm'])}, dense {fmt(fits['dense'])}, mesh {fmt(fits['mesh'])}), "
                      f"peak memory ∝ n^**{fmt(fits['peak_mb'])}**")
        name = f"scaling_{axis}"
        p = plots.lines(sink.plot_path(name), xs,
                        {"total s": [p[1]["total"] for p in pts],
                         **{f"{st} s": [p[1][st] for p in pts] for st in STAGES}},
                        label, ("seconds", "peak MB"), f"Scaling against {label}",
                        right={"peak MB": [p[1]["peak_mb"] for p in pts]}, loglog=True)
        growth.append(f"\n  {sink.link(p, name)}\n")
    if growth:
        parts.append("Growth (least-squares slope in log-log):\n\n" + "\n".join(growth))
    return "\n\n".join(parts)
