"""Session fixtures shared by the end-to-end tests: one small rendered capture and one real,
uninterrupted `vole-mvs reconstruct` of it (colmap included), made once per test session.

Tests that need a finished workspace copy `good_run.out` (copying is cheap; stage folders
are found again by their settings tags, so the copy resumes instead of recomputing)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VOLE = Path(sys.executable).with_name("vole-mvs")

# 16 frames at 400x300 is the smallest capture seen to register all frames reliably with the
# default preset (320x240 registered 9 of 16); a full run takes ~20 s on 2 cores.
CAPTURE = dict(shapes=("donut",), frames=16, width=400, height=300, seed=2)


def vole_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("FORCE_COLOR", None)  # CI runners set it; these tests check the plain output
    env.update({"QT_QPA_PLATFORM": "offscreen", "COLUMNS": "100", **extra})
    return env


def run_vole(*args, env: dict | None = None, timeout: float = 600,
             cwd: Path | None = None) -> subprocess.CompletedProcess:
    """The installed `vole-mvs` as a user runs it: a real process, stdout/stderr not a TTY."""
    return subprocess.run([str(VOLE), *map(str, args)], capture_output=True, text=True,
                          env=env or vole_env(), timeout=timeout, cwd=cwd or ROOT)


def pytest_sessionstart(session):
    """colmap is part of what is tested: without it CI fails at once instead of skipping."""
    if os.environ.get("CI") and not shutil.which(os.environ.get("VOLE_COLMAP_BIN", "colmap")):
        pytest.exit("colmap is not on PATH: CI needs the real binary (bash tools/setup.sh "
                    "installs it with apt)", returncode=1)


SLOWEST_FIRST = ("test_temple.py", "test_layouts_agree.py", "test_resume.py", "test_batch.py",
                 "test_plate.py", "test_e2e.py", "test_checkerboard.py", "test_automask.py",
                 "test_bad_input.py", "test_export.py", "test_conventions.py")
"""The modules that run several whole reconstructions, slowest first. `make test` hands
whole modules to its workers in collection order: a slow module handed out last keeps
every other worker waiting for it."""


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order kept


def _optional_openmvs_skip(item) -> bool:
    """The one skip CI lets stand: an `openmvs` test without the optional OpenMVS build,
    unless .ci/run's OpenMVS step asked for it (VOLE_REQUIRE_OPENMVS=1)."""
    return (item.get_closest_marker("openmvs") is not None
            and os.environ.get("VOLE_REQUIRE_OPENMVS") != "1")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """In CI a skipped test is a failure: a skip there means a missing tool or package."""
    outcome = yield
    rep = outcome.get_result()
    if (os.environ.get("CI") and rep.skipped and not hasattr(rep, "wasxfail")
            and not _optional_openmvs_skip(item)):
        rep.outcome = "failed"
        rep.longrepr = f"skipped in CI, which counts as a failure: {rep.longrepr}"


@dataclass(frozen=True)
class GoodRun:
    scene: Path
    out: Path
    report: dict
    stdout: str
    stderr: str

    def copy(self, dst: Path) -> Path:
        shutil.copytree(self.out, dst, symlinks=True)
        return dst


@pytest.fixture(scope="session")
def capture(tmp_path_factory) -> Path:
    """A native-layout capture (images/, masks/, locations.txt, intrinsics.txt)."""
    from tools.render_scene import CaptureSpec, render_capture

    base = tmp_path_factory.mktemp("capture")
    return render_capture(CaptureSpec(layout="native", **CAPTURE), base)


@pytest.fixture(scope="session")
def transforms_capture(tmp_path_factory) -> Path:
    """A tiny nerfstudio transforms.json capture, for the pose-file error cases only."""
    from tools.render_scene import CaptureSpec, render_capture

    base = tmp_path_factory.mktemp("transforms")
    return render_capture(CaptureSpec(shapes=("donut",), frames=8, width=160, height=120,
                                      seed=3, layout="transforms"), base)


@pytest.fixture(scope="session")
def good_run(capture, tmp_path_factory) -> GoodRun:
    out = tmp_path_factory.mktemp("good") / "out"
    p = run_vole("reconstruct", capture, "--out", out, "--json")
    assert p.returncode == 0, p.stderr
    try:
        report = json.loads(p.stdout)
    except json.JSONDecodeError as e:
        raise AssertionError(f"--json printed more than JSON ({e}): {p.stdout[:2000]!r}") from None
    return GoodRun(capture, out, report, p.stdout, p.stderr)
