"""Every path of a run lives here; stages are complete only once their marker is renamed in."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict, is_dataclass
from pathlib import Path

from .errors import WorkspaceBusyError


def settings_tag(conf) -> str:
    """Short stable hash of a settings object, so outputs made with other settings never mix."""
    data = asdict(conf) if is_dataclass(conf) else conf
    blob = json.dumps(data, sort_keys=True, default=str).encode()
    return hashlib.sha1(blob).hexdigest()[:8]


def write_json(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default) + "\n")
    os.replace(tmp, path)


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if is_dataclass(o):
        return asdict(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


class Workspace:
    """Owns OUT/: stage folders named by stage and settings tag, logs, lock and report."""

    def __init__(self, root: Path):
        self.root = Path(root).resolve()
        self.logs = self.root / "logs"
        self._lock_fd: int | None = None

    def prepare(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        self.logs.mkdir(exist_ok=True)

    # stage folders --------------------------------------------------------------------
    def stage_dir(self, stage: str, tag: str) -> Path:
        return self.root / f"{stage}-{tag}"

    def is_done(self, stage_dir: Path) -> bool:
        return (stage_dir / "done.json").exists()

    def begin(self, stage_dir: Path) -> Path:
        """A fresh temporary folder for a stage; renamed into place by `commit`."""
        tmp = stage_dir.with_name(stage_dir.name + ".partial")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        return tmp

    def commit(self, tmp: Path, stage_dir: Path, info: dict) -> Path:
        write_json(tmp / "done.json", info)
        if stage_dir.exists():
            shutil.rmtree(stage_dir)
        os.replace(tmp, stage_dir)
        return stage_dir

    def read_done(self, stage_dir: Path) -> dict:
        return json.loads((stage_dir / "done.json").read_text())

    def log(self, name: str) -> Path:
        return self.logs / f"{name}.log"

    # outputs a user opens ------------------------------------------------------------------
    @property
    def report(self) -> Path:
        return self.root / "report.json"

    @property
    def mesh(self) -> Path:
        return self.root / "mesh.ply"

    @property
    def object_points(self) -> Path:
        return self.root / "object_points.ply"

    @property
    def preview(self) -> Path:
        return self.root / "preview.png"

    # one run at a time ---------------------------------------------------------------------
    def lock(self) -> None:
        path = self.root / "run.lock"
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pid = _read_pid(path)
            if pid is not None and _alive(pid):
                raise WorkspaceBusyError(f"another vole-mvs run (pid {pid}) is using this folder",
                                         path=self.root,
                                         fix="wait for it to finish or choose another --out"
                                         ) from None
            # a stale lock from a killed run: take it over
            path.unlink(missing_ok=True)
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        os.write(fd, str(os.getpid()).encode())
        self._lock_fd = fd

    def unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
            (self.root / "run.lock").unlink(missing_ok=True)


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
