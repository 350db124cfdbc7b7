"""One capture, written by every writer that carries AR poses, must give one volume.

The rendered capture of conftest (16 frames, 400x300) in the native layout is the session's
`good_run`; the same spec rendered as transforms.json, Polycam, Record3D and Stray gives the
same pixels (Stray's after near-lossless H.264), the same AR centres and intrinsics, and full
poses where the native layout has centres only. MTF is not among them: it has no AR poses,
its scale comes from a checkerboard this capture does not show.
"""

from __future__ import annotations

import json

import pytest

from tests.conftest import CAPTURE, run_vole

LAYOUTS = ("transforms", "polycam", "record3d", "stray")
TOLERANCE = 0.005
"""Issue 12: the same capture in any layout gives the same volume within 0.5 %."""


@pytest.fixture(scope="module")
def volumes(good_run, tmp_path_factory) -> dict[str, dict]:
    from tools.render_scene import CaptureSpec, render_capture

    reports = {"native": good_run.report}
    for layout in LAYOUTS:
        base = tmp_path_factory.mktemp(layout)
        scene = render_capture(CaptureSpec(layout=layout, **CAPTURE), base)
        p = run_vole("reconstruct", scene, "--out", base / "out", "--json")
        assert p.returncode == 0, f"{layout}: {p.stderr[-2000:]}"
        reports[layout] = json.loads(p.stdout)
    return reports


def test_every_layout_gives_the_same_volume(volumes):
    v = {k: r["volume_ml"] for k, r in volumes.items()}
    ref = v["native"]
    off = {k: (x - ref) / ref for k, x in v.items()}
    print("volumes by layout (mL):", v)
    assert all(abs(d) <= TOLERANCE for d in off.values()), \
        f"volumes by layout {v} (relative to native: {off})"


def test_every_layout_reads_the_same_capture(volumes):
    for layout, r in volumes.items():
        assert r["format"] == layout
        assert r["images_registered"] == r["images_total"] == CAPTURE["frames"], layout
