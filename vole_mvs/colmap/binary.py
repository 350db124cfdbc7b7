"""Find and run the `colmap` executable: argv lists, logged, failures raised with the tail."""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from ..errors import ToolError

INSTALL_HINT = "install it with `apt-get install colmap` (Debian/Ubuntu) or set VOLE_COLMAP_BIN"


@dataclass(frozen=True)
class ColmapInfo:
    path: str
    version: str
    cuda: bool
    cgal: bool


def find_colmap() -> str:
    """Path of the colmap executable: $VOLE_COLMAP_BIN, else the first on PATH."""
    override = os.environ.get("VOLE_COLMAP_BIN")
    if override:
        found = shutil.which(override)
        if not found:
            raise ToolError(f"VOLE_COLMAP_BIN={override} is not an executable",
                            fix="point it at the colmap binary or unset it")
        return found
    found = shutil.which("colmap")
    if not found:
        raise ToolError("colmap was not found on PATH", fix=INSTALL_HINT)
    return found


def _env() -> dict[str, str]:
    env = dict(os.environ)
    # COLMAP's Qt build aborts without a display unless told to render offscreen.
    env.setdefault("QT_QPA_PLATFORM", "offscreen")
    return env


@functools.cache
def colmap_info() -> ColmapInfo:
    exe = find_colmap()
    out = subprocess.run([exe, "help"], capture_output=True, text=True, env=_env(), timeout=60)
    text = out.stdout + out.stderr
    m = re.search(r"COLMAP\s+([0-9][0-9.]*\S*)", text)
    version = m.group(1) if m else "unknown"
    cuda = "without CUDA" not in text and "with CUDA" in text
    # CGAL is only visible through the commands that need it.
    probe = subprocess.run([exe, "delaunay_mesher", "-h"], capture_output=True, text=True,
                           env=_env(), timeout=60)
    cgal = probe.returncode == 0 and "CGAL" not in (probe.stdout + probe.stderr)
    return ColmapInfo(exe, version, cuda, cgal)


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    return str(value)


def build_argv(exe: str, command: str, options: dict) -> list[str]:
    argv = [exe, command]
    for key, value in options.items():
        if value is None:
            continue
        argv += [f"--{key}", _fmt(value)]
    return argv


def run_colmap(command: str, options: dict, log_path: Path, *, tail_lines: int = 30,
               timeout: float | None = None) -> float:
    """Run `colmap COMMAND --k v ...`, stream its output into log_path; return seconds taken.

    Raises ToolError carrying the last output lines when it exits non-zero.
    """
    exe = find_colmap()
    argv = build_argv(exe, command, options)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    tail: deque[str] = deque(maxlen=tail_lines)
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        log.write("$ " + " ".join(argv) + "\n")
        log.flush()
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env=_env(), errors="replace")
        assert proc.stdout is not None
        try:
            for line in proc.stdout:
                log.write(line)
                tail.append(line.rstrip())
            rc = proc.wait(timeout=timeout)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        seconds = time.perf_counter() - t0
        log.write(f"# exit {rc} after {seconds:.1f} s\n")
    if rc != 0:
        last = "\n".join(tail)
        raise ToolError(f"colmap {command} failed with exit code {rc}; last lines:\n{last}",
                        tail=last, log=log_path, fix="see the log for the full output")
    return seconds
