"""Every path of a run lives here; stages are complete only once their marker is renamed in."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict, is_dataclass
from pathlib import Path

from .errors import InputError, WorkspaceBusyError

_PENDING = ".pending"
MANIFEST = ".vole-workspace.json"
"""The file that makes a folder a vole-mvs workspace: the top-level names the tool wrote."""
_FIXED = ("logs", "run.lock", "tmp")
_OUT_FIX = "choose a new or empty folder for --out (or a workspace of an earlier run)"


def settings_tag(conf) -> str:
    """Short stable hash of a settings object, so outputs made with other settings never mix."""
    data = asdict(conf) if is_dataclass(conf) else conf
    blob = json.dumps(data, sort_keys=True, default=str).encode()
    return hashlib.sha1(blob).hexdigest()[:8]


def write_json(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)  # never write through a link left in its place
    tmp.write_text(json.dumps(data, indent=2, default=json_default) + "\n")
    os.replace(tmp, path)


def json_default(o):
    """JSON for numpy scalars and arrays, paths and dataclasses (settings)."""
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


def out_path(out) -> Path:
    """--out as given: "" is refused (it would mean the working folder), "~" expanded."""
    if out is None or not str(out).strip():
        raise InputError("--out is empty", fix="name the folder for the outputs, e.g. "
                                                 "--out runs/apple")
    return Path(os.path.expanduser(str(out)))


class Workspace:
    """Owns OUT/: stage folders named by stage and settings tag, logs, lock and report."""

    def __init__(self, root: Path):
        self.root = Path(os.path.expanduser(root)).resolve()
        self.logs = self.root / "logs"
        self._lock_fd: int | None = None
        self._pending: dict[Path, Path] = {}
        self._owned: set[str] | None = None
        self._before: set[str] = set()
        self._log_runs: dict[str, int] = {}

    # what belongs to the tool --------------------------------------------------------------
    @property
    def manifest(self) -> Path:
        return self.root / MANIFEST

    def check(self, scene: Path | None = None) -> None:
        """Refuse an OUT that would put a user's files at risk; creates and deletes nothing.

        OUT must be new, empty or a workspace (it holds the manifest), and neither `/`, the
        home folder, the scene, a folder inside it nor a parent of it.
        """
        root = self.root
        if root == Path(root.anchor) or root == Path.home().resolve():
            raise InputError("is the root or the home folder, not a folder for outputs",
                             path=root, fix=_OUT_FIX)
        if scene is not None:
            scene = Path(scene).resolve()
            if root == scene or root.is_relative_to(scene):
                raise InputError(f"is inside the scene folder {scene}", path=root,
                                 fix="write outputs outside the capture: " + _OUT_FIX)
            if scene.is_relative_to(root):
                raise InputError(f"holds the scene folder {scene}", path=root,
                                 fix="write outputs beside the capture, not around it: "
                                     + _OUT_FIX)
        if not root.exists():
            if root.is_symlink():
                raise InputError("is a dangling link", path=root, fix=_OUT_FIX)
            return
        if not root.is_dir():
            raise InputError("exists and is not a folder", path=root, fix=_OUT_FIX)
        if self.manifest.exists():
            self._read_manifest()
            return
        with os.scandir(root) as it:
            if next(it, None) is not None:
                raise InputError("is not empty and not a vole-mvs workspace (no "
                                 f"{MANIFEST}); nothing in it is touched", path=root,
                                 fix=_OUT_FIX)

    def _read_manifest(self) -> set[str]:
        if self._owned is None:
            try:
                data = json.loads(self.manifest.read_text())
                names = data["owned"]
                assert isinstance(names, list)
            except (OSError, ValueError, KeyError, TypeError, AssertionError):
                raise InputError("is damaged", path=self.manifest,
                                 fix="delete the workspace or choose another --out") from None
            # only plain names at the top of OUT: a manifest never reaches outside it
            self._owned = {n for n in names if isinstance(n, str) and _plain(n)}
        return self._owned

    def _write_manifest(self) -> None:
        write_json(self.manifest, {"tool": "vole-mvs", "owned": sorted(self._owned or ())})

    def claim(self, path: Path) -> Path:
        """Record that the tool writes the top-level entry holding `path`, before it does.

        An entry that exists but is not recorded belongs to the user: it is refused, never
        overwritten or deleted.
        """
        name = Path(path).relative_to(self.root).parts[0]
        owned = self._read_manifest() if self.manifest.exists() else (self._owned or set())
        if name not in owned:
            if (self.root / name).exists() or (self.root / name).is_symlink():
                raise InputError(f"holds {name}, which vole-mvs did not write; it is left "
                                 "alone", path=self.root,
                                 fix=f"move {name} away, or " + _OUT_FIX)
            self._owned = {*owned, name}
            self._write_manifest()
        return path

    def owns(self, name: str) -> bool:
        return self.manifest.exists() and name in self._read_manifest()

    def remove_stages(self, stages) -> list[str]:
        """Delete the folders of `stages` (all settings tags) that the manifest lists."""
        removed = []
        for name in sorted(self._read_manifest() if self.manifest.exists() else ()):
            if name.split("-", 1)[0] in stages and "-" in name:
                p = self.root / name
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                    removed.append(name)
        return removed

    def prepare(self) -> None:
        """Create OUT as a workspace (the manifest first), or reopen one. A run calls `check`
        first; entries already there that the manifest does not list are never claimed."""
        self.root.mkdir(parents=True, exist_ok=True)
        if not self.manifest.exists():
            self._owned = {MANIFEST}
            self._write_manifest()
        for name in _FIXED:
            self.claim(self.root / name)
        self.logs.mkdir(exist_ok=True)
        (self.root / "tmp").mkdir(exist_ok=True)

    # stage folders --------------------------------------------------------------------
    def stage_dir(self, stage: str, tag: str) -> Path:
        d = self.root / f"{stage}-{tag}"
        self.claim(d)
        self.claim(d.with_name(d.name + ".partial"))
        return d

    @property
    def input_dir(self) -> Path:
        """Derived inputs (a Stray capture's decoded frames)."""
        return self.claim(self.root / "input")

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

    def new_log(self, name: str) -> Path:
        """The log for the next run of tool `name`: logs/NAME.log, then NAME-2.log, ... when a
        run calls the tool again (a rung of the SfM ladder, a remap with the focal length held),
        so no command's output replaces another's."""
        self._log_runs[name] = self._log_runs.get(name, 0) + 1
        return self.log(name)

    def log(self, name: str) -> Path:
        """The log of the latest run of tool `name` in this run (logs/NAME.log if none)."""
        n = self._log_runs.get(name, 1)
        return self.logs / (f"{name}.log" if n == 1 else f"{name}-{n}.log")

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

    def pending(self, path: Path) -> Path:
        """Where to write the next version of the output `path`; `publish` moves it in.

        Outputs of one run are published together, report.json last, so a run that fails
        or is killed half way leaves the previous run's outputs as they were: never a new
        mesh.ply beside an old report.json.
        """
        tmp = path.with_name(f"{path.stem}{_PENDING}{path.suffix}")
        self.claim(path)
        self.claim(tmp)
        self._pending[path] = tmp
        return tmp

    def publish(self) -> None:
        for final in sorted(self._pending, key=lambda p: p == self.report):
            os.replace(self._pending[final], final)
        self._pending.clear()

    def _discard_pending(self) -> None:
        for name in sorted(self._read_manifest()):
            p = self.root / name
            if p.is_symlink():
                continue
            if _PENDING in name and p.is_file():
                p.unlink(missing_ok=True)
            elif p.is_dir() and not p.name.endswith(".partial"):
                # sparse/: the metric model export publishes its files one by one (export.py)
                for q in p.glob(f"*{_PENDING}*"):
                    if q.is_file() and not q.is_symlink():
                        q.unlink(missing_ok=True)

    def _adopt_new(self) -> None:
        """Record what this run created at the top of OUT without a claim (a stage that
        writes its own folder), so a later run may replace it."""
        with os.scandir(self.root) as it:
            new = {e.name for e in it} - self._before - self._read_manifest()
        if new:
            self._owned = {*self._owned, *new}
            self._write_manifest()

    # one run at a time ---------------------------------------------------------------------
    @property
    def lock_path(self) -> Path:
        return self.root / "run.lock"

    def lock(self) -> None:
        """Take the workspace for this process, or raise WorkspaceBusyError.

        The lock is a flock on run.lock, not the file's existence: the kernel drops it when
        its holder dies however it dies (SIGKILL, OOM, power cut on a local disk), so a lock
        left by a killed run is never stale, and a recycled pid in an old file cannot block a
        new run. The pid inside is only for the message.
        """
        import fcntl

        path = self.lock_path
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                pid = _read_pid(path)
                who = f" (pid {pid})" if pid is not None else ""
                raise WorkspaceBusyError(f"another vole-mvs run{who} is using this folder",
                                         path=self.root,
                                         fix="wait for it to finish or choose another --out"
                                         ) from None
            # The holder we waited on may have unlinked the file between our open and flock;
            # then we locked an orphaned inode and must retry on the current file.
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd
        self._before = set(os.listdir(self.root))
        # A killed run's half-published outputs; only the lock holder may touch outputs.
        self._discard_pending()

    def unlock(self) -> None:
        if self._lock_fd is not None:
            self._adopt_new()
            # Unlink before releasing: a waiter that opened the old file and locks it after
            # this close finds its inode no longer at run.lock and retries (see lock()).
            self.lock_path.unlink(missing_ok=True)
            os.close(self._lock_fd)
            self._lock_fd = None


def _plain(name: str) -> bool:
    return name not in ("", ".", "..") and "/" not in name and "\x00" not in name


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None
