"""The real-photograph benchmark's own logic on a few real templeRing photographs.

Plain COLMAP (benchmarks.realphoto.plain_colmap: the real colmap with its defaults) on seven
neighbouring views of the ring, the second matcher on the copied extraction, COLMAP's
automatic_reconstructor on the same views, the model counting, and the extent check and
section on what that gives.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from tests.conftest import ROOT

FIRST, VIEWS = 5, 7
"""templeR0006..0012: neighbouring views of the ring, 7.7° apart (the file names jump on the
ring elsewhere: 0005 to 0006 is 46°), enough for one small model."""

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def colmap_runs(tmp_path_factory) -> list[dict]:
    from benchmarks.realphoto import automatic_colmap, plain_colmap
    from tools.temple import find_source

    src = find_source(ROOT)
    if src is None:
        pytest.skip("templeRing photographs not found (set VOLE_TEMPLE_DIR)")
    base = tmp_path_factory.mktemp("realphoto")
    images = base / "images"
    images.mkdir()
    for p in sorted(src.glob("templeR*.png"))[FIRST:FIRST + VIEWS]:
        shutil.copyfile(p, images / p.name)
    seq = plain_colmap(images, base / "seq", "sequential")
    exh = plain_colmap(images, base / "exh", "exhaustive", extracted=base / "seq")
    auto = automatic_colmap(images, base / "auto")
    return [seq, exh, auto]


def test_plain_colmap_registers_the_views_and_counts_models(colmap_runs):
    from benchmarks.realphoto import MAPPER_RERUNS

    for rec in colmap_runs[:2]:
        assert "failed" not in rec, rec
        assert rec["images_total"] == VIEWS
        assert rec["models"] == len(rec["registered_per_model"]) >= 1
        assert rec["images_registered"] == max(rec["registered_per_model"])
        assert VIEWS - 1 <= rec["images_registered"] <= VIEWS, rec
        assert set(rec["steps"]) == {"extract", "match", "map"}
        assert rec["seconds"] == pytest.approx(sum(s["seconds"] for s in rec["steps"].values()),
                                               abs=0.05)
        assert rec["peak_mb"] > 10  # colmap's own memory, measured from /proc
        assert len(rec["mapper_reruns"]) == MAPPER_RERUNS
        assert all(0 <= n <= VIEWS for n in rec["mapper_reruns"]), rec["mapper_reruns"]
    seq, exh, _ = colmap_runs
    assert exh["extraction_reused"] and not seq["extraction_reused"]
    assert exh["steps"]["extract"] == seq["steps"]["extract"]


def test_automatic_reconstructor_row(colmap_runs):
    auto = colmap_runs[2]
    assert "failed" not in auto, auto
    assert auto["matcher"] == "automatic" and set(auto["steps"]) == {"automatic"}
    assert auto["images_total"] == VIEWS
    assert VIEWS - 1 <= auto["images_registered"] == max(auto["registered_per_model"]) <= VIEWS
    assert auto["seconds"] == auto["steps"]["automatic"]["seconds"] > 0
    assert auto["peak_mb"] > 10


def test_extent_check_and_section(colmap_runs):
    from benchmarks.realphoto import extent_errors, ratios, section
    from benchmarks.report import machine
    from tools.temple import PUBLISHED_BOX

    box = np.stack(PUBLISHED_BOX)
    size = box[1] - box[0]
    bounds = np.stack([box[0], box[0] + size * [1.02, 0.97, 1.0]])
    assert extent_errors(bounds, box) == [2.0, -3.0, 0.0]
    vole = {"tool": "vole-mvs", "layout": "native", "images_total": VIEWS,
            "images_registered": VIEWS - 2, "sfm_seconds": 1.0, "seconds": 1e6,
            "peak_mb": 1.0, "ladder_rung": "preset", "volume_ml": 1.0, "method": "hull",
            "extent_mm": [1.0, 1.0, 1.0], "extent_error_pct": [2.0, -3.5, 0.0]}
    data = {"box_m": box.tolist(), "load_before": [1.0, 1.0, 1.0], "colmap": colmap_runs,
            "vole": [vole], "machine": machine()}
    data["ratios"] = ratios(data)
    assert [r["at_least_as_many"] for r in data["ratios"]] == [False, False, False]
    text = section(data)
    # fewer frames and 1e6 s: the three comparisons say no to both; -3.5 % is outside 3 %
    assert text.count("**no**") == 6 and "**outside**" in text
    assert f"{colmap_runs[0]['images_registered']}/{VIEWS}" in text
    assert "COLMAP automatic_reconstructor (exhaustive matcher)" in text
