"""Issue 4: frame selection (`--frame-skip K`, `--hamming D`) against error and time."""

from __future__ import annotations

from pathlib import Path

from . import plots
from .common import BenchScene, log, run_vole
from .report import CHAMFER_HEAD, Sink, chamfer_cell, stamp, table

SKIPS = (1, 3, 5, 10, 15, 20)
HAMMING = tuple(range(1, 13))
MIN_FRAMES = 3
"""Passed as --min-frames, so that sparse selections are tried rather than refused."""


def _kept(bs: BenchScene, every: int, hamming: int) -> list[int]:
    from vole_mvs.frames import select_frames
    from vole_mvs.scene import load_scene

    _, rep = select_frames(load_scene(bs.scene), every=every, hamming=hamming, min_frames=0)
    return rep.kept


def run(scenes: list[BenchScene], workdir: Path, skips=SKIPS, hamming=HAMMING) -> dict:
    runs = []
    for bs in scenes:
        # the selection is cheap to predict: settings that keep the very same frames as an
        # earlier one would only repeat its run, so they share its result
        done: dict[tuple[int, ...], dict] = {}
        sweep = [("frame_skip", k, ["--frame-skip", str(k)], k, 0) for k in skips]
        sweep += [("hamming", d, ["--hamming", str(d)], 1, d) for d in hamming]
        for kind, value, args, every, ham in sweep:
            kept = tuple(_kept(bs, every, ham))
            base = {"scene": bs.name, "kind": kind, "value": value, "frames_kept": len(kept)}
            if len(kept) < MIN_FRAMES:
                runs.append({**base, "failed": f"only {len(kept)} frames kept"})
                continue
            if kept in done:
                runs.append({**done[kept], **base, "same_as": done[kept]["label"]})
                continue
            log(f"ablation {bs.name} {' '.join(args)} ({len(kept)} frames)")
            rec = run_vole(bs, workdir / "ablation" / f"{bs.name}-{kind}-{value}", *args,
                           "--min-frames", str(MIN_FRAMES))
            rec = {**rec, **base, "label": f"{kind} {value}"}
            done[kept] = rec
            runs.append(rec)
    return {"runs": runs}


def section(data: dict, sink: Sink) -> str:
    heads = ["scene", "setting", "frames kept", "volume mL", "error %", CHAMFER_HEAD, "seconds",
             "registered", "note"]
    rows, links = [], []
    for r in data["runs"]:
        setting = f"--{r['kind'].replace('_', '-')} {r['value']}"
        if "failed" in r:
            rows.append([r["scene"], setting, r["frames_kept"], "", "", "", "", "",
                         f"failed: {r['failed']}"])
            continue
        rows.append([r["scene"], setting, r["frames_kept"], r["volume_ml"], r["error_pct"],
                     chamfer_cell([r]), r["seconds"]["total"],
                     f"{r['images_registered']}/{r['images_total']}",
                     f"same frames as {r['same_as']}" if "same_as" in r else ""])
    for scene in dict.fromkeys(r["scene"] for r in data["runs"]):
        for kind in ("frame_skip", "hamming"):
            rs = sorted((r for r in data["runs"] if r["scene"] == scene and r["kind"] == kind
                         and "failed" not in r), key=lambda r: r["frames_kept"])
            if len(rs) < 2:
                continue
            name = f"ablation_{scene}_{kind}"
            p = plots.lines(sink.plot_path(name), [r["frames_kept"] for r in rs],
                            {"|error| %": [abs(r["error_pct"]) for r in rs]}, "frames kept",
                            ("|volume error| %", "seconds"), f"{scene}: --{kind.replace('_', '-')}",
                            right={"seconds": [r["seconds"]["total"] for r in rs]})
            links.append(sink.link(p, name))
    return "\n\n".join([stamp(data["machine"]), table(heads, rows), "\n".join(links)])
