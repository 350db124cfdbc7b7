"""The generalisation suite's `ar` mode on the first draws of the validation set: the
renderer's own orbits and AR errors through both scale estimators, with the scale's bound."""

from __future__ import annotations

import numpy as np

from benchmarks import generalisation
from benchmarks.report import machine


def test_ar_mode_gives_both_errors_and_the_bound(tmp_path):
    data = generalisation.run("validation", tmp_path / "gen", tmp_path / "work", count=3,
                              mode="ar")
    recs = data["records"]
    assert [r["scene"] for r in recs] == ["validation-00-superquadric", "validation-01-blob",
                                          "validation-02-donut"]
    for r in recs:
        se, bound = r["drift_gls"]["scale_se_pct"], r["bound_se_pct"]
        assert 0 < bound < 2.0
        # the fit's own SE is made with estimated noise levels: near the bound, not far off
        assert 0.5 * bound < se < 2.0 * bound
        assert np.isfinite(r["sim3"]["scale_error_pct"])
    # a longer walk on a similar orbit has the larger bound (validation-01: 18 mm, -00: 4 mm)
    assert recs[1]["bound_se_pct"] > 2 * recs[0]["bound_se_pct"]
    data["machine"] = machine()
    text = generalisation.section(data)
    assert "| bound SE % | bound mean abs % |" in text
    assert "Cramér–Rao" in text
