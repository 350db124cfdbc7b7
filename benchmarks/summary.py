"""The standard suite's headline: every done-when target of issues 2, 3 and 5 in one table."""

from __future__ import annotations

from . import accuracy, sparse
from .metrics import mape
from .report import fmt, stamp, table


def _mark(ok: bool | None) -> str:
    return "–" if ok is None else ("✅" if ok else "❌")


def targets(sp: dict | None, acc: dict | None) -> list[list[str]]:
    rows = []
    for r in (sp or {}).get("runs", []):
        if r["variant"] != "ours":
            continue
        base = next((b for b in sp["runs"] if b["scene"] == r["scene"]
                     and b["variant"] == "colmap"), None)
        if "failed" in r or base is None or "failed" in base:
            rows.append([f"sparse {r['scene']}", "failed", _mark(False)])
            continue
        ratio = r["seconds"]["total"] / base["seconds"]["total"]
        scale = r["cameras"]["scale_error_pct"]
        reg = r["images_registered"] == r["images_total"]
        rows += [[f"issue 2, {r['scene']}: sparse time ÷ plain COLMAP ≤ {sparse.TARGET_RATIO}",
                  f"{ratio:.3f}", _mark(ratio <= sparse.TARGET_RATIO)],
                 [f"issue 2, {r['scene']}: all frames registered",
                  f"{r['images_registered']}/{r['images_total']}", _mark(reg)],
                 [f"issue 2, {r['scene']}: \\|scale error\\| ≤ {sparse.TARGET_SCALE_PCT} %",
                  f"{scale:+.3f} %", _mark(abs(scale) <= sparse.TARGET_SCALE_PCT)]]
    if not acc:
        return rows
    scenes = [s for s in accuracy.per_scene(acc) if "error" in s]
    m = mape(s["error"][0] for s in scenes)
    rows.append([f"MAPE over {len(scenes)} scenes (ours, auto)", f"{fmt(m)} %", "–"])
    for s in scenes:
        ratio = accuracy.pipeline_ratio(acc, s, sp)
        if ratio is not None:
            rows.append([f"issue 3, {s['scene']}: whole pipeline ÷ plain COLMAP sparse ≤ "
                         f"{accuracy.TARGET_PIPELINE_RATIO}", f"{ratio:.3f}",
                         _mark(ratio <= accuracy.TARGET_PIPELINE_RATIO)])
    peak = max(s["peak_mb"] for s in scenes) if scenes else None
    if peak is not None:
        rows.append([f"issue 3: peak memory ≤ {accuracy.TARGET_PEAK_MB} MB (worst scene)",
                     f"{peak:.0f} MB", _mark(peak <= accuracy.TARGET_PEAK_MB)])
    spreads = [s["spread_pct"] for s in scenes if s.get("spread_pct") is not None]
    if spreads:
        rows.append([f"issue 3: repeated runs within {accuracy.TARGET_REPEAT_PCT} % (worst of "
                     f"{len(spreads)} scenes)", f"{max(spreads):.3f} %",
                     _mark(max(spreads) <= accuracy.TARGET_REPEAT_PCT)])
    for b in acc.get("baseline", []):
        ours = next((s for s in scenes if s["scene"] == b["scene"]), None)
        if ours and "failed" not in b:
            rows.append([f"issue 5, {b['scene']}: \\|error\\| ours vs COLMAP + Poisson",
                         f"{abs(ours['error'][0]):.2f} % vs {abs(b['error_pct']):.2f} %",
                         _mark(abs(ours["error"][0]) < abs(b["error_pct"]))])
    return rows


def section(sp: dict | None, acc: dict | None) -> str:
    m = (acc or sp or {}).get("machine")
    head = stamp(m) + "\n\n" if m else ""
    return head + table(["target", "measured", "met"], targets(sp, acc))
