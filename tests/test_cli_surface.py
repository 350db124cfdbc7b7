"""The command line's surface: --version, choices and exit codes in --help, packaged docs."""

from __future__ import annotations

import re
from importlib.metadata import version
from pathlib import Path

from tests.conftest import run_vole, vole_env
from vole_mvs.errors import EXIT_CODES, USAGE_EXIT

ROOT = Path(__file__).resolve().parents[1]


def test_version():
    r = run_vole("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"vole-mvs {version('vole-mvs')}"


def test_help_lists_choices_and_exit_codes():
    r = run_vole("reconstruct", "--help", env=vole_env(COLUMNS="200"))
    assert r.returncode == 0
    text = re.sub(r"\s+", " ", r.stdout)
    for choices in ("fast|default|accurate", "auto|fused|graphcut|hull",
                    "ar|checkerboard|factor", "builtin|openmvs", "sfm|scale|masks|dense|mesh"):
        assert choices in text, choices
    for code, _ in EXIT_CODES:
        assert f"{code} " in text.split("Exit codes:")[1]


def test_bad_choice_is_a_usage_error(tmp_path):
    r = run_vole("reconstruct", tmp_path, "--out", tmp_path / "o", "--scale-from", "tape")
    assert r.returncode == USAGE_EXIT and "tape" in r.stderr


def test_exit_codes_documented():
    doc = (ROOT / "docs" / "CLI.md").read_text()
    for code, _ in EXIT_CODES:
        assert re.search(rf"^\| {code} \|", doc, flags=re.M), code


def test_scene_format_ships_with_the_package():
    r = run_vole("scene-format")
    assert r.returncode == 0 and r.stdout.startswith("# Capture formats")
    assert r.stdout == (ROOT / "docs" / "SCENE_FORMAT.md").read_text()
    assert "any non-zero value is" in r.stdout and "colmap" in r.stdout


def test_mask_noise_takes_auto_or_pixels(tmp_path):
    from vole_mvs.config import build_conf
    from vole_mvs.errors import InputError

    assert build_conf().hull.edge_noise_px == 0.0  # the exact hull unless asked
    assert build_conf(mask_noise="auto").hull.edge_noise_px is None
    assert build_conf(mask_noise="2.5").hull.edge_noise_px == 2.5
    r = run_vole("reconstruct", tmp_path, "--out", tmp_path / "o", "--mask-noise", "lots")
    assert r.returncode == InputError.exit_code
    assert "--mask-noise" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 2
    assert not (tmp_path / "o").exists()
