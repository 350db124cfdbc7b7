"""preview.png: rendered with a Figure of its own, whatever pyplot's backend is."""

from __future__ import annotations

import cv2
import matplotlib
import numpy as np
import trimesh

from vole_mvs.preview import write_preview


def test_preview_leaves_the_pyplot_backend_alone(tmp_path):
    before = matplotlib.get_backend()
    matplotlib.use("svg")  # a notebook's choice, say
    try:
        write_preview(tmp_path / "preview.png", meshes=[trimesh.creation.box((0.06, 0.03, 0.04))],
                      cameras=np.array([[0.25, 0.2, 0.25]]), title="box: 72.0 mL $x$")
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(before)
    img = cv2.imread(str(tmp_path / "preview.png"))
    assert img.shape == (468, 1350, 3)  # 15 x 5.2 in at 90 dpi
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    assert (grey < 235).mean() > 0.02  # three shaded boxes, not an empty canvas
    assert not list(tmp_path.glob("*.tmp.png"))
