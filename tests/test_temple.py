"""Real photographs: the Middlebury templeRing (47 views, calibrated cameras in metres).

The photographs and cameras are written by tools/temple.py as the native layout (camera
centres) and as transforms.json (full poses), with masks thresholded from the near-black
background, and reconstructed by the real colmap. Bars from issue 12: every view
registered, the mesh's extents within 3 % of the published tight bounding box on each axis,
and the two layouts within 0.5 % in volume.

The data: VOLE_TEMPLE_DIR, else the project's shared data folder next to the checkout.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT, run_vole

PRESET = "fast"
"""The fast preset keeps two runs of 47 real views within the test's time budget."""
METHOD = "hull"
"""What --method auto picks on the temple too (its graph cut leaks into the unseen black
background: 1.9x the hull); skipping the cut takes each run from ~110 s to ~70 s."""
EXTENT_TOLERANCE = 0.03
VOLUME_TOLERANCE = 0.005


def temple_dir() -> Path | None:
    from tools.temple import find_source

    return find_source(ROOT)


@pytest.fixture(scope="module")
def temple(tmp_path_factory) -> dict:
    import trimesh

    from tools.temple import PUBLISHED_BOX, convert

    src = temple_dir()
    if src is None:
        pytest.skip("templeRing photographs not found (set VOLE_TEMPLE_DIR)")
    base = tmp_path_factory.mktemp("temple")
    scenes = convert(src, base / "scenes")
    runs = {}
    for layout, scene in scenes.items():
        out = base / f"out-{layout}"
        p = run_vole("reconstruct", scene, "--out", out, "--json", "--preset", PRESET,
                     "--method", METHOD)
        assert p.returncode == 0, f"{layout}: {p.stderr[-2000:]}"
        runs[layout] = {"report": json.loads(p.stdout), "out": out,
                        "bounds": trimesh.load(out / "mesh.ply").bounds}
    meta = json.loads((scenes["native"] / "scene.json").read_text())
    box = np.array(meta["bbox_m"])
    assert np.allclose(box, np.stack(PUBLISHED_BOX))  # the temple's world is already +y up
    return {"runs": runs, "box": box}


def test_every_view_registers(temple):
    for layout, run in temple["runs"].items():
        r = run["report"]
        assert r["images_registered"] == r["images_total"] == 47, layout


def test_mesh_extents_match_the_published_box(temple):
    box = temple["box"]
    want = box[1] - box[0]
    for layout, run in temple["runs"].items():
        lo, hi = run["bounds"]
        off = (hi - lo) / want - 1
        print(f"{layout}: extents {np.round(1000 * (hi - lo), 1)} mm, "
              f"published {np.round(1000 * want, 1)} mm ({np.round(100 * off, 2)} %)")
        assert np.all(np.abs(off) <= EXTENT_TOLERANCE), (layout, off)


def test_native_and_transforms_agree(temple):
    v = {k: run["report"]["volume_ml"] for k, run in temple["runs"].items()}
    print("temple volumes (mL):", v)
    assert abs(v["transforms"] / v["native"] - 1) <= VOLUME_TOLERANCE, v


def test_a_focal_length_put_back_maps_the_same_matches_again(temple):
    """Bundle adjustment drifts the temple's calibrated fx by 5-9 %, so the model is mapped
    again with the given focal length held, from the first run's features and verified
    matches: no second extraction or matching, and no polish of the first model."""
    for layout, run in temple["runs"].items():
        r = run["report"]
        assert any("mapped again with them fixed" in w for w in r["warnings"]), layout
        assert r["sfm"]["matches_from"], layout
        assert "extract" not in r["sfm"]["seconds"] and "map" in r["sfm"]["seconds"], layout
        # the first model, thrown away, was not polished
        first = json.loads((run["out"] / r["sfm"]["matches_from"] / "done.json").read_text())
        assert first["focal_drift"] and "polish" not in first["seconds"], layout


def test_each_mapper_run_keeps_its_log(temple):
    """The remap's mapper writes a log of its own beside the first run's: each names the
    stage folder it mapped into."""
    for layout, run in temple["runs"].items():
        logs = run["out"] / "logs"
        first = (logs / "mapper.log").read_text().splitlines()[0]
        again = (logs / "mapper-2.log").read_text().splitlines()[0]
        assert first.startswith("$ ") and again.startswith("$ "), layout
        matched = run["report"]["sfm"]["matches_from"]
        assert f"{matched}.partial" in first and f"{matched}.partial" not in again, layout
