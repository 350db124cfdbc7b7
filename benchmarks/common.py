"""Scenes for the benchmarks (rendered on demand, deterministic) and measured vole-mvs runs."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from .metrics import chamfer_or_error, error_pct, per_item_errors
from .proc import run_measured

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
VOLE = Path(sys.executable).with_name("vole-mvs")

SUITE_SCENES = ("ellipsoid", "donut", "loaf", "banana", "concave", "lowtex", "masks_degraded",
                "ar_noisy", "two_items")
"""The dev suite (tools.render_scene.DEV_SUITE without `demo`): 80 frames 960x720 each."""


@dataclass(frozen=True)
class BenchScene:
    name: str
    root: Path
    """Holds scene/ (the capture) and gt/ (the truth)."""
    preset: str = ""
    """The tools.render_scene.DEV_SUITE spec it was rendered from (before any changes)."""

    @property
    def scene(self) -> Path:
        return self.root / "scene"

    @property
    def gt(self) -> Path:
        return self.root / "gt"

    @property
    def truth(self) -> dict:
        return json.loads((self.gt / "gt.json").read_text())


SFM_STEPS = {"extract": ("extract",), "match": ("match", "verify"), "map": ("map", "polish")}


def sfm_steps(seconds: dict) -> dict[str, float]:
    """SfM seconds as extract / match / map: our descriptor matching and COLMAP's verification
    of it count as match, the final bundle adjustment as map (plain COLMAP has neither)."""
    return {k: round(sum(seconds.get(p, 0.0) for p in parts), 2)
            for k, parts in SFM_STEPS.items() if any(p in seconds for p in parts)}


def env() -> dict[str, str]:
    e = dict(os.environ)
    e.setdefault("QT_QPA_PLATFORM", "offscreen")
    return e


def spec_for(preset: str, **changes):
    from tools.render_scene import DEV_SUITE

    return dataclasses.replace(DEV_SUITE[preset], **changes)


def _spec_json(spec) -> dict:
    from tools.render_scene import _spec_dict

    return json.loads(json.dumps(_spec_dict(spec)))


def scene(preset: str, **changes) -> BenchScene:
    """A dev-suite scene, optionally changed (frames, width, height), rendered if missing.

    The unchanged presets live in data/suite/<preset> (shared with the lead's dev runs);
    variants in data/bench/<preset>-f<frames>-<w>x<h>. A folder whose gt.json records another
    spec is rendered again, so a result always belongs to the spec it is labelled with.
    """
    spec = spec_for(preset, **changes)
    if changes:
        name = f"{preset}-f{spec.frames}-{spec.width}x{spec.height}"
        root = DATA / "bench" / name
    elif preset == "demo":
        name, root = preset, DATA / "demo"  # where `make demo-scene` renders it
    else:
        name, root = preset, DATA / "suite" / preset
    bs = BenchScene(name, root, preset)
    ok = (bs.scene / "scene.json").exists() and (bs.gt / "gt.json").exists()
    if not ok or bs.truth.get("spec") != _spec_json(spec):
        from tools.render_scene import render_capture

        print(f"[bench] rendering {name} ({spec.frames} frames {spec.width}x{spec.height})",
              file=sys.stderr, flush=True)
        render_capture(spec, root)
    return bs


def fresh(path: Path) -> Path:
    shutil.rmtree(path, ignore_errors=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _last_error(log: Path) -> str:
    lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    errs = [ln for ln in lines if "error" in ln.lower()]
    line = (errs or lines or ["(no output)"])[-1]
    # "error: /long/workspace/path: message — fix": the message is what a table needs
    line = re.sub(r"^error:\s*", "", line)
    line = re.sub(r"^/\S+:\s", "", line)
    return line[:200]


def run_vole(bs: BenchScene, out: Path, *args: str, timeout: float = 3600) -> dict:
    """`vole-mvs reconstruct` in a fresh workspace, measured; a record of what it reported."""
    fresh(out)
    log = out.with_name(out.name + ".log")
    argv = [str(VOLE), "reconstruct", str(bs.scene), "--out", str(out), "--quiet", *args]
    m = run_measured(argv, log=log, env=env(), timeout=timeout)
    rec = {"scene": bs.name, "args": list(args), "workspace": str(out), "rc": m.returncode,
           "wall_s": round(m.seconds, 2), "peak_mb": round(m.peak_mb, 1),
           "gt_volume_ml": bs.truth["gt_volume_ml"]}
    if m.returncode != 0 or not (out / "report.json").exists():
        return {**rec, "failed": _last_error(log)}
    r = json.loads((out / "report.json").read_text())
    gt_items = bs.truth["items"]
    alts = [r["alternatives"].get(str(g["label"]), {}) for g in gt_items]
    hull = [a.get("hull_ml") for a in alts]
    gc = [a.get("graphcut_ml") for a in alts]
    rec.update({
        "volume_ml": r["volume_ml"], "error_pct": error_pct(r["volume_ml"], rec["gt_volume_ml"]),
        "item_errors_pct": per_item_errors(r, gt_items), "method": r["method"],
        "watertight": r.get("watertight"), "seconds": r["seconds"],
        "sfm_seconds": r.get("sfm", {}).get("seconds", {}),
        "images_total": r["images_total"], "images_registered": r["images_registered"],
        "frames_kept": len(r.get("frames", {}).get("kept", [])) or r["images_total"],
        "scale_rms_mm": r.get("scale_rms_mm"),
        "hull_ml": sum(hull) if None not in hull else None,
        "graphcut_ml": sum(gc) if None not in gc else None,
        "warnings": r.get("warnings", []),
    })
    rec["hull_error_pct"] = error_pct(rec["hull_ml"], rec["gt_volume_ml"])
    rec["graphcut_error_pct"] = error_pct(rec["graphcut_ml"], rec["gt_volume_ml"])
    rec["chamfer"] = chamfer_or_error(out / "mesh.ply", bs.gt / "mesh.ply")
    return rec


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)
