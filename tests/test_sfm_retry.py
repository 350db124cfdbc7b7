"""A model that the AR positions contradict is mapped again with the full bundle adjustment."""

import shutil

from vole_mvs.config import build_conf
from vole_mvs.errors import ReconstructionError
from vole_mvs.pipeline import run
from vole_mvs.stages import scale


def test_contradicted_model_is_mapped_again_in_full(good_run, tmp_path, monkeypatch):
    out = tmp_path / "out"
    shutil.copytree(good_run.out, out)
    real = scale.align_to_ar
    calls = []

    def first_fails(model, *args, **kwargs):
        calls.append(len(model.images))
        if len(calls) == 1:  # what a bent model gives: most cameras off their AR positions
            raise ReconstructionError("only 5 of 16 registered cameras agree with the AR "
                                      "positions within 30 mm", fix="(test)")
        return real(model, *args, **kwargs)

    monkeypatch.setattr(scale, "align_to_ar", first_fails)
    report = run(good_run.scene, out, build_conf("default"), force="scale", quiet=True)

    assert len(calls) == 2
    assert any("mapped again with COLMAP's full bundle adjustment" in w
               for w in report["warnings"])
    assert report["settings"]["sfm"]["fast_ba"] is False
    sfm_dirs = sorted(p.name for p in out.glob("sfm-*"))
    assert len(sfm_dirs) == 2, sfm_dirs  # the fast model is kept beside the full one
    # mapped again from the fast model's features and verified matches
    assert report["sfm"]["matches_from"] == good_run.report["stages"]["sfm"]
    assert "extract" not in report["sfm"]["seconds"]
    assert report["images_registered"] == report["images_total"]
    assert abs(report["volume_ml"] - good_run.report["volume_ml"]) < 0.05 * report["volume_ml"]
