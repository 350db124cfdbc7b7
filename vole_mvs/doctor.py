"""What `vole-mvs doctor` checks: required tools and packages, optional OpenMVS, resources."""

from __future__ import annotations

import os
import shutil
from importlib.metadata import PackageNotFoundError, version

REQUIRED_PACKAGES = ("pycolmap", "numpy", "scipy", "opencv-python-headless", "trimesh",
                     "pymeshlab", "PyMaxflow", "scikit-image", "typer", "rich", "imagehash", "av")
OPENMVS_TOOLS = ("InterfaceCOLMAP", "DensifyPointCloud", "ReconstructMesh", "RefineMesh")


def openmvs_dir() -> str | None:
    env = os.environ.get("VOLE_OPENMVS_BIN")
    if env:
        return env if all(os.path.exists(os.path.join(env, t)) for t in OPENMVS_TOOLS) else None
    found = [shutil.which(t) for t in OPENMVS_TOOLS]
    return os.path.dirname(found[0]) if all(found) else None


def run_checks() -> tuple[bool, list[tuple[str, bool, str]]]:
    from .colmap.binary import INSTALL_HINT, colmap_info
    from .errors import ToolError

    rows: list[tuple[str, bool, str]] = []
    ok = True
    try:
        info = colmap_info()
        rows.append(("colmap", True, f"{info.version} at {info.path}; CUDA={info.cuda} "
                                     f"CGAL={info.cgal}"))
    except ToolError as e:
        ok = False
        rows.append(("colmap", False, f"{e.message} — {INSTALL_HINT}"))
    for pkg in REQUIRED_PACKAGES:
        try:
            rows.append((pkg, True, version(pkg)))
        except PackageNotFoundError:
            ok = False
            rows.append((pkg, False, f"pip install {pkg}  (or: bash tools/setup.sh)"))
    mvs = openmvs_dir()
    rows.append(("OpenMVS (optional)", True, mvs or "not found: the built-in MVS is used"))
    du = shutil.disk_usage(".")
    rows.append(("disk free", du.free > 2e9, f"{du.free / 1e9:.1f} GB"))
    try:
        pages = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        rows.append(("memory free", pages > 2e9, f"{pages / 1e9:.1f} GB"))
    except (ValueError, OSError):
        pass
    rows.append(("cores", True, str(os.cpu_count())))
    return ok, rows
