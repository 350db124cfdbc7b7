"""Meshing and fusion settings swept on the generalisation suite's finished workspaces.

A candidate default that touches only the mesh stage is compared on the same SfM, masks and
dense points: each scene's `full`-mode workspace of one mask variant is copied and its mesh
stage run again in this process (`pipeline.run(force="mesh")`, default settings). A hook on
the mesh stage's fusion step then meshes the same item evidence again under every candidate
(`MeshSettings` / `FusionSettings` fields), so all candidates of a scene share its points,
hull and views, and the default's own volume is computed alongside. Choose on the tuning
set; the validation set is only measured.

    python -m benchmarks.mesh_sweep --work WORK --set tuning --variant exact \\
        --candidates '{"noise0": {"mesh": {"noise_factor": 0}}}' > tuning.jsonl
    python -m benchmarks.mesh_sweep --summary tuning.jsonl

One JSON line per scene: the truth, the metric scale's error (against the true cameras),
the default's graph-cut, hull and fused volumes, and
`x_<name>` (fused) and `x_<name>_gc` (graph cut, where the candidate changes the mesher)
per candidate.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from .common import DATA
from .generalisation_full import _write_capture, shape_error_pct, variant_source

LOW_CONTRAST = 0.15
"""Scenes below this texture contrast are the weak-texture group of the summary."""


def _candidates_hook(candidates: dict, out: dict):
    """A replacement for item_volume._fused that also meshes every candidate."""
    from vole_mvs.mvs import item_volume as iv
    from vole_mvs.mvs.hull_fusion import SeenPoints, fuse
    from vole_mvs.volume import mesh_volume

    default_fused = iv._fused

    def hooked(ev, gc, s, warnings, alternatives, support):
        res = default_fused(ev, gc, s, warnings, alternatives, support)
        c = ev.cloud
        seen = SeenPoints(c.points, c.normals, c.vis_offsets, c.vis_indices)
        cuts: dict[str, object] = {}
        for name, kw in candidates.items():
            g = gc
            if kw.get("mesh"):
                key = json.dumps(kw["mesh"], sort_keys=True)
                if key not in cuts:
                    cuts[key] = mesh_volume(
                        iv.cut_mesh(ev, dataclasses.replace(s.mesh, **kw["mesh"])))
                g = cuts[key]
                out[f"x_{name}_gc"] = round(g.volume_ml, 3)
            st = dataclasses.replace(s.fusion, **kw.get("fusion", {}))
            fr = fuse(g.mesh, ev.hull.mesh, ev.views, ev.plane, support, seen, st)
            out[f"x_{name}"] = round(iv.refined(fr.mesh, s.refine, [], name)[0].volume_ml, 3)
        return res

    return iv, default_fused, hooked


def sweep_scene(scene: str, work: Path, gen_dir: Path, variant: str, candidates: dict) -> dict:
    """One scene's default and candidate volumes (a copy of its workspace, then removed)."""
    from tools.gt_compare import camera_errors
    from vole_mvs import pipeline
    from vole_mvs.colmap.model import read_model
    from vole_mvs.config import build_conf

    src = work / scene / variant
    if not (src / "report.json").is_file():
        return {"scene": scene, "skipped": "no finished run"}
    folder = gen_dir / scene
    f = json.loads((folder / "factors.json").read_text())
    _write_capture(*variant_source(folder, f, variant), work / scene / "capture")
    extra: dict = {}
    iv, default_fused, hooked = _candidates_hook(candidates, extra)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ws"
        shutil.copytree(src, out, symlinks=True)
        iv._fused = hooked
        try:
            rep = pipeline.run(work / scene / "capture", out, build_conf("default"),
                               force="mesh", quiet=True)
        finally:
            iv._fused = default_fused
        cam = camera_errors(read_model(out / "sparse"), folder / "gt")
    alt = rep["alternatives"]["1"]
    return {"scene": scene, "family": f["family"], "contrast": f["contrast"],
            "gt": rep["gt_volume_ml"], "scale_error_pct": round(cam["scale_error_pct"], 4),
            "fused": alt.get("fused_ml"), "gc": alt.get("graphcut_ml"),
            "hull": alt.get("hull_ml"), **extra}


def summary(rows: list[dict]) -> list[str]:
    """MAPE per estimate: all scenes, weak texture, textured; scenes with every estimate.
    Where the rows have the metric scale's error, the shape MAPE too (`shape_error_pct`):
    a candidate of the mesh stage changes the shape only, so it is judged by that."""
    rows = [r for r in rows if "gt" in r]
    keys = ["fused", "gc", "hull"] + sorted({k for r in rows for k in r if k.startswith("x_")})
    lines = []
    for k in keys:
        e = np.array([abs(r[k] / r["gt"] - 1) * 100 for r in rows if r.get(k) is not None])
        low = [abs(r[k] / r["gt"] - 1) * 100 for r in rows
               if r.get(k) is not None and r["contrast"] < LOW_CONTRAST]
        high = [abs(r[k] / r["gt"] - 1) * 100 for r in rows
                if r.get(k) is not None and r["contrast"] >= LOW_CONTRAST]
        shape = [abs(x) for x in (_shape(r, k) for r in rows) if x is not None]
        lines.append(f"{k}: n {len(e)}, MAPE {e.mean():.2f} %, max {e.max():.2f} %, "
                     f"contrast < {LOW_CONTRAST} {_mean(low)} ({len(low)}), "
                     f"textured {_mean(high)} ({len(high)}), "
                     f"shape MAPE {_mean(shape)} ({len(shape)})")
    return lines


def _shape(row: dict, key: str) -> float | None:
    if row.get(key) is None:
        return None
    return shape_error_pct({"volume_error_pct": (row[key] / row["gt"] - 1) * 100,
                            "scale_error_pct": row.get("scale_error_pct")})


def _mean(x: list[float]) -> str:
    return f"{np.mean(x):.2f} %" if x else "–"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.mesh_sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, help="the generalisation suite's --out (holds gen/)")
    ap.add_argument("--gen-dir", type=Path, default=DATA / "gen")
    ap.add_argument("--set", choices=("tuning", "validation"))
    ap.add_argument("--variant", choices=("exact", "drawn", "none"), default="exact")
    ap.add_argument("--candidates", default="{}", help="JSON: name -> {mesh: {...}, "
                    "fusion: {...}}")
    ap.add_argument("--summary", type=Path, help="only summarise this JSON-lines file")
    a = ap.parse_args(argv)
    if a.summary:
        print("\n".join(summary([json.loads(ln) for ln in a.summary.read_text().splitlines()])))
        return 0
    work = a.work / "gen"
    candidates = json.loads(a.candidates)
    for scene in sorted(p.name for p in work.glob(f"{a.set}-*") if p.is_dir()):
        print(json.dumps(sweep_scene(scene, work, a.gen_dir, a.variant, candidates)),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
