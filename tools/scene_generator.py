"""Procedural captures for measuring generalisation: every factor drawn at random per scene.

Two disjoint sets with fixed seeds: `tuning` (defaults may be chosen on it) and `validation`
(never tuned on: other seeds, and it also draws the shape families of
tools.gen_shapes.HELD_OUT_FAMILIES, which the tuning set never has).  Each scene folder
gets scene/ and gt/ as tools.render_scene writes them, plus factors.json (the drawn
factors, for the per-factor error breakdown) and shape.ply (the drawn solid, before
placement).

    python -m tools.scene_generator --set validation --out data/gen [--count 36]
        [--max-frames 60] [--max-size 640x480] [--only 0,3,7]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from tools.gen_shapes import FAMILIES, TUNING_FAMILIES, draw_shape
from tools.render_scene import CaptureSpec, render_capture
from tools.textures import FOOD_TEXTURES, TABLE_TEXTURES

SETS = {"tuning": (10_000, 24), "validation": (20_000, 36), "plates": (30_000, 8)}
"""Set name -> (first seed, number of scenes); the seed ranges never overlap. `plates` is
drawn as `validation` is (never tuned on), with every food served on a dish."""
SIZES = ((640, 480), (800, 600), (960, 720))
LAYOUTS = ("transforms", "native", "polycam")


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw_factors(set_name: str, index: int) -> dict:
    """The factors of scene `index` of a set (JSON-able; deterministic)."""
    first, _ = SETS[set_name]
    seed = first + index
    rng = np.random.default_rng([seed, 777])
    families = TUNING_FAMILIES if set_name == "tuning" else FAMILIES
    u = rng.uniform
    w, h = SIZES[int(rng.integers(len(SIZES)))]
    f = {
        "set": set_name, "index": index, "seed": seed,
        "family": str(families[index % len(families)]),
        "volume_ml": round(_log_uniform(rng, 30, 900), 1),
        "contrast": round(_log_uniform(rng, 0.06, 1.0), 3),
        "food_texture": str(FOOD_TEXTURES[int(rng.integers(len(FOOD_TEXTURES)))]),
        "table_texture": str(TABLE_TEXTURES[int(rng.integers(len(TABLE_TEXTURES)))]),
        "tint": [round(float(v), 3) for v in u(0.25, 0.95, 3)],
        "frames": int(rng.integers(40, 161)),
        "width": w, "height": h,
        "hfov_deg": round(float(u(55, 72)), 1),
        "radius_factor": round(float(u(2.5, 4.5)), 2),
        "elevation_deg": round(float(u(20, 60)), 1),
        "elevation_swing_deg": round(float(u(0, 15)), 1),
        "loops": round(float(u(0.9, 1.3)), 2),
        "ar_noise_mm": round(float(u(1, 6)), 2),
        "ar_walk_mm": round(float(u(0, 20)), 2),
        "ar_drift_mm": round(float(u(0, 5)), 2),
        "ar_rot_deg": round(float(u(0.1, 0.6)), 2),
        "focal_error": round(float(rng.choice([-1, 1]) * u(0.002, 0.02)), 4),
        "exposure_jitter": round(float(u(0, 0.12)), 3),
        "image_noise": round(float(u(1, 4)), 2),
        "motion_blur_frac": round(float(u(0, 0.1)), 3),
        "mask_error_px": 0.0 if rng.random() < 0.35 else round(float(u(1, 4)), 2),
        "mask_missed_frames": int(rng.random() < 0.3),
        "mask_false_blobs": int(rng.random() < 0.3),
        "layout": str(LAYOUTS[int(rng.integers(len(LAYOUTS)))]),
    }
    if set_name == "plates":
        # its own stream: the factors above are drawn exactly as in the other sets
        pr = np.random.default_rng([seed, 778])
        floor = round(float(pr.uniform(6, 14)), 1)
        f.update(plate=True, plate_floor_mm=floor,
                 plate_rim_mm=round(floor + float(pr.uniform(8, 20)), 1))
    return f


def _capped(f: dict, max_frames: int | None, max_size: tuple[int, int] | None) -> dict:
    f = dict(f)
    if max_frames:
        f["frames"] = min(f["frames"], max_frames)
    if max_size and f["width"] * f["height"] > max_size[0] * max_size[1]:
        f["width"], f["height"] = max_size
    return f


def render_scene(f: dict, out: Path) -> Path:
    """Draw the solid, size it to the volume and render the capture under out/."""
    scene = render_capture(capture_spec(f, out), out)
    (out / "factors.json").write_text(json.dumps(f, indent=1) + "\n")
    return scene


def capture_spec(f: dict, out: Path) -> CaptureSpec:
    """The renderer's spec of drawn factors `f`; writes the solid, sized, to out/shape.ply."""
    out.mkdir(parents=True, exist_ok=True)
    mesh = draw_shape(f["family"], np.random.default_rng([f["seed"], 100]))
    k = (f["volume_ml"] / (mesh.volume * 1e6)) ** (1 / 3)
    mesh_path = out / "shape.ply"
    mesh.export(mesh_path)
    size_m = float(np.max(mesh.extents)) * k
    return CaptureSpec(
        shapes=(str(mesh_path),), mesh_size_m=size_m, seed=f["seed"], frames=f["frames"],
        width=f["width"], height=f["height"], food_texture=f["food_texture"],
        table_texture=f["table_texture"], contrast=f["contrast"], tint=tuple(f["tint"]),
        hfov_deg=f["hfov_deg"], radius_m=float(np.clip(size_m * f["radius_factor"], 0.15, 0.6)),
        elevation_deg=f["elevation_deg"], elevation_swing_deg=f["elevation_swing_deg"],
        loops=f["loops"], ar_noise_mm=f["ar_noise_mm"], ar_walk_mm=f["ar_walk_mm"],
        ar_drift_mm=f["ar_drift_mm"], ar_rot_deg=f["ar_rot_deg"], focal_error=f["focal_error"],
        exposure_jitter=f["exposure_jitter"], image_noise=f["image_noise"],
        motion_blur_frac=f["motion_blur_frac"], mask_error_px=f["mask_error_px"],
        mask_missed_frames=f["mask_missed_frames"], mask_false_blobs=f["mask_false_blobs"],
        layout=f["layout"], name=f"{f['set']}-{f['index']:02d}-{f['family']}",
        **{k: f[k] for k in ("plate", "plate_floor_mm", "plate_rim_mm") if k in f})


def scene_name(f: dict) -> str:
    return f"{f['set']}-{f['index']:02d}-{f['family']}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.scene_generator", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", choices=sorted(SETS), required=True)
    ap.add_argument("--out", type=Path, help="one folder per scene goes here")
    ap.add_argument("--count", type=int, help="first N scenes of the set (default: all)")
    ap.add_argument("--only", help="comma-separated scene indices")
    ap.add_argument("--max-frames", type=int, help="cap the drawn frame count")
    ap.add_argument("--max-size", help="cap the drawn image size, e.g. 640x480")
    ap.add_argument("--list", action="store_true", help="print the factors, render nothing")
    a = ap.parse_args(argv)
    total = SETS[a.set][1]
    idx = [int(v) for v in a.only.split(",")] if a.only else list(range(a.count or total))
    bad = [i for i in idx if not 0 <= i < total]
    if bad:
        ap.error(f"scene index {bad[0]} is outside the {a.set} set (0..{total - 1})")
    if not (a.list or a.out):
        ap.error("--out is required (or --list)")
    size = tuple(int(v) for v in a.max_size.lower().split("x")) if a.max_size else None
    for i in idx:
        f = _capped(draw_factors(a.set, i), a.max_frames, size)
        if a.list:
            print(json.dumps(f))
            continue
        t0 = time.perf_counter()
        render_scene(f, a.out / scene_name(f))
        print(f"{scene_name(f)}: {f['frames']} frames {f['width']}x{f['height']} "
              f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
