"""Run a command as a measured child: wall time and peak memory of its whole process tree."""

from __future__ import annotations

import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

_PAGE = os.sysconf("SC_PAGE_SIZE")


@dataclass
class Measured:
    returncode: int
    seconds: float
    peak_tree_mb: float
    """Largest sum of RSS over the process and all its descendants, sampled every poll_s."""
    peak_single_mb: float
    """Largest RSS of any single process of the tree (kernel's ru_maxrss, exact)."""

    @property
    def peak_mb(self) -> float:
        # sampling can miss a short spike that ru_maxrss catches, so take the larger
        return max(self.peak_tree_mb, self.peak_single_mb)


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        # the command name may hold spaces and parentheses: fields start after the last ')'
        ppid = int(stat[stat.rindex(")") + 2:].split()[1])
        kids.setdefault(ppid, []).append(int(d))
    return kids


def tree_rss_mb(pid: int) -> float:
    kids = _children()
    todo, total = [pid], 0
    while todo:
        p = todo.pop()
        todo += kids.get(p, [])
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * _PAGE
        except OSError:
            pass
    return total / 2**20


def run_measured(argv: list[str], *, log: Path | None = None, env: dict | None = None,
                 cwd: Path | None = None, timeout: float | None = None,
                 poll_s: float = 0.5) -> Measured:
    """Run argv to completion (stdout+stderr into `log`); never raises on a non-zero exit."""
    out = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115 - closed below
    t0 = time.perf_counter()
    try:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=cwd)
        peak = 0.0
        while True:
            # wait4, not Popen.wait: its rusage carries the tree's ru_maxrss
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            peak = max(peak, tree_rss_mb(proc.pid))
            if timeout is not None and time.perf_counter() - t0 > timeout:
                proc.kill()
            time.sleep(poll_s)
        proc.returncode = os.waitstatus_to_exitcode(status)
    finally:
        if log:
            out.close()
    return Measured(proc.returncode, time.perf_counter() - t0, peak, ru.ru_maxrss / 1024)
