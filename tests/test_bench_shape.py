"""The benchmarks' shape error: the volume error with the metric scale's share taken out."""

from __future__ import annotations

import pytest

from benchmarks.generalisation_full import shape_error_pct
from benchmarks.mesh_sweep import summary


def test_a_right_shape_under_a_wrong_scale_reads_zero() -> None:
    # a true shape scaled by +1 % reads +3.03 % in volume
    assert shape_error_pct({"volume_error_pct": 3.0301, "scale_error_pct": 1.0}) == pytest.approx(
        0.0, abs=1e-3)


def test_a_short_shape_hidden_by_the_scale_is_shown() -> None:
    # −2.38 % of shape under +1 % of scale reads +0.58 %, as tuning-00 did
    e = shape_error_pct({"volume_error_pct": 0.58, "scale_error_pct": 1.0})
    assert e == pytest.approx(100 * (1.0058 / 1.01**3 - 1), abs=1e-3)
    assert e < -2.3


def test_without_a_scale_figure_there_is_none() -> None:
    assert shape_error_pct({"volume_error_pct": 1.0}) is None


def test_the_mesh_sweep_summary_gives_the_shape_mape() -> None:
    # two scenes whose shapes are exact under scales 1 % long and 1 % short; the second
    # candidate's shapes are 2 % long on both
    k = 1.01**3
    rows = [{"gt": 100.0, "contrast": 0.5, "scale_error_pct": 1.0, "fused": 100 * k,
             "gc": 100 * k, "hull": 100 * k, "x_long": 102 * k},
            {"gt": 100.0, "contrast": 0.1, "scale_error_pct": -1.0, "fused": 100 * 0.99**3,
             "gc": 100 * 0.99**3, "hull": 100 * 0.99**3, "x_long": 102 * 0.99**3}]
    lines = {ln.split(":")[0]: ln for ln in summary(rows)}
    assert "shape MAPE 0.00 % (2)" in lines["gc"]
    assert "shape MAPE 2.00 % (2)" in lines["x_long"]
    assert "MAPE 3.00 %, max 3.03 %" in lines["gc"]  # the volume's MAPE carries the scale
