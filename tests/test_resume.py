"""Nothing lost: kill and resume, --force, changed settings, the workspace lock, and what a
non-interactive run prints. All through the real `vole-mvs` executable."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import VOLE, run_vole, vole_env
from vole_mvs.errors import USAGE_EXIT, WorkspaceBusyError
from vole_mvs.stages import STAGE_ORDER
from vole_mvs.workspace import Workspace


def stage_dirs(out: Path) -> dict[str, Path]:
    return {p.name: p for p in out.iterdir() if p.is_dir() and p.name.split("-")[0] in
            STAGE_ORDER and not p.name.endswith(".partial")}


def done_mtimes(out: Path) -> dict[str, int]:
    return {n: (p / "done.json").stat().st_mtime_ns for n, p in stage_dirs(out).items()}


def leftovers(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.rglob("*")
                  if p.name.endswith(".partial") or ".pending" in p.name or ".tmp" in p.name)


def _children(pid: int) -> list[tuple[int, str]]:
    """(pid, command name) of the live children of `pid`, from /proc."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        comm = stat[stat.index("(") + 1: stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append((int(d.name), comm))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


# --------------------------------------------------------------------------- kill / resume


@pytest.mark.slow
def test_killed_ten_times_then_resumed_gives_the_same_volume(good_run, tmp_path):
    """10 runs SIGKILLed at seeded random moments, then one that finishes: the volume is the
    uninterrupted run's to the last printed digit, and no half-made file is left.

    The workspace starts with the good run's finished sfm stage: COLMAP 3.8's CPU matcher
    is not deterministic, so a recomputed sparse model is another, equally valid one
    whose volume differs in the first decimal; every stage after it is deterministic, and
    those are the ones the kills interrupt here (scale, views, dense, hull, graph cut,
    refinement, preview and publishing). Killing colmap itself is tested below.
    """
    out = tmp_path / "out"
    sfm = next(p for p in stage_dirs(good_run.out).values() if p.name.startswith("sfm-"))
    ws = Workspace(out)
    ws.prepare()  # a workspace: the tool replaces only what its manifest lists
    shutil.copytree(sfm, ws.claim(out / sfm.name))
    rng = random.Random(20240613)
    argv = [str(VOLE), "reconstruct", str(good_run.scene), "--out", str(out), "--quiet"]
    kills = 0
    for i in range(10):
        # later rounds may run longer: finished stages are skipped, so kills move on from
        # start-up and the scale stage to dense, hull, graph cut and publishing
        delay = rng.uniform(0.3, 2.0 + i)
        p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             env=vole_env(), text=True)
        try:
            p.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGKILL)
            p.wait()
            kills += 1
        else:
            assert p.returncode == 0, p.stderr.read()
        p.stderr.close()
    assert kills >= 5, "the kills landed after the runs had finished: nothing was tested"

    r = run_vole("reconstruct", good_run.scene, "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    want = good_run.report["volume_ml"]
    assert report["volume_ml"] == want
    assert f"{report['volume_ml']:.1f}" == f"{want:.1f}"
    keys = ("label", "volume_ml", "method", "watertight", "points", "faces")
    assert [{k: it[k] for k in keys} for it in report["items"]] == \
        [{k: it[k] for k in keys} for it in good_run.report["items"]]
    assert json.loads((out / "report.json").read_text())["volume_ml"] == want
    assert leftovers(out) == []
    assert not (out / "run.lock").exists()


def test_killing_vole_mvs_kills_its_colmap(capture, tmp_path):
    """A SIGKILLed run takes its colmap with it. The stand-in colmap says one line and then
    sits silent, as the real one does for minutes in a large bundle adjustment: without
    PR_SET_PDEATHSIG nothing would stop it (a chatty colmap would at least die of SIGPIPE
    on its next line), and it would go on writing into the stage folder that the next run
    has already restarted."""
    fake = tmp_path / "colmap"
    fake.write_text("#!/bin/sh\necho 'Feature extraction'\nexec sleep 120\n")
    fake.chmod(0o755)
    out = tmp_path / "out"
    p = subprocess.Popen([str(VOLE), "reconstruct", str(capture), "--out", str(out), "--quiet"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         env=vole_env(VOLE_COLMAP_BIN=str(fake)))
    child = []
    deadline = time.monotonic() + 60
    while not child and time.monotonic() < deadline and p.poll() is None:
        child = [pid for pid, comm in _children(p.pid) if comm == "sleep"]
        time.sleep(0.05)
    assert child, "the stand-in colmap never started"
    p.send_signal(signal.SIGKILL)
    p.wait()
    deadline = time.monotonic() + 5
    while _alive(child[0]) and time.monotonic() < deadline:
        time.sleep(0.05)
    alive = _alive(child[0])
    if alive:
        os.kill(child[0], signal.SIGKILL)
    assert not alive, "colmap outlived the run that started it"
    assert [n for n in os.listdir(out) if n.startswith("sfm-")] == \
        [n for n in os.listdir(out) if n.startswith("sfm-") and n.endswith(".partial")]


# --------------------------------------------------------------------------- --force, settings


@pytest.mark.slow
@pytest.mark.parametrize("stage", STAGE_ORDER)
def test_force_reruns_the_stage_and_those_after_it_only(good_run, tmp_path, stage):
    out = good_run.copy(tmp_path / "out")
    before = done_mtimes(out)
    assert sorted({n.split("-")[0] for n in before}) == sorted(STAGE_ORDER)
    r = run_vole("reconstruct", good_run.scene, "--out", out, "--json", "--force", stage)
    assert r.returncode == 0, r.stderr
    after = done_mtimes(out)
    assert after.keys() == before.keys()
    rerun = STAGE_ORDER[STAGE_ORDER.index(stage):]
    for name, t in after.items():
        if name.split("-")[0] in rerun:
            assert t > before[name], f"{name} was not recomputed"
        else:
            assert t == before[name], f"{name} was recomputed"
    assert json.loads(r.stdout)["volume_ml"] == good_run.report["volume_ml"]


def test_force_unknown_stage(good_run, tmp_path):
    out = good_run.copy(tmp_path / "out")
    before = done_mtimes(out)
    r = run_vole("reconstruct", good_run.scene, "--out", out, "--force", "mesh-ish")
    # --force takes a choice: click refuses other values as a usage error, before any stage
    assert r.returncode == USAGE_EXIT
    assert "mesh-ish" in r.stderr and "sfm" in r.stderr and "Traceback" not in r.stderr
    assert done_mtimes(out) == before


@pytest.mark.slow
def test_changed_setting_reruns_only_what_depends_on_it(good_run, tmp_path):
    out = good_run.copy(tmp_path / "out")
    before = done_mtimes(out)
    r = run_vole("reconstruct", good_run.scene, "--out", out, "--json", "--method", "hull")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["method"] == "hull"
    after = done_mtimes(out)
    new = sorted(set(after) - set(before))
    assert len(new) == 1 and new[0].startswith("mesh-"), new
    assert {n: after[n] for n in before} == before  # sfm, scale, masks, dense reused untouched
    # and back: the default's stages are all still there, nothing is recomputed
    r = run_vole("reconstruct", good_run.scene, "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["volume_ml"] == good_run.report["volume_ml"]
    assert done_mtimes(out) == after


# --------------------------------------------------------------------------- the lock


def test_second_run_into_the_same_out_is_refused(good_run, tmp_path):
    out = good_run.copy(tmp_path / "out")
    report = (out / "report.json").read_bytes()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom vole_mvs.workspace import Workspace\n"
         "w = Workspace(sys.argv[1]); w.prepare(); w.lock(); print('locked', flush=True)\n"
         "time.sleep(600)\n", str(out)], stdout=subprocess.PIPE, text=True, env=vole_env())
    try:
        assert holder.stdout.readline().strip() == "locked"
        r = run_vole("reconstruct", good_run.scene, "--out", out)
        assert r.returncode == WorkspaceBusyError.exit_code, r.stderr
        lines = r.stderr.strip().splitlines()
        assert lines == [f"error: {out}: another vole-mvs run (pid {holder.pid}) is using this "
                         "folder — wait for it to finish or choose another --out"], r.stderr
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert (out / "report.json").read_bytes() == report
    # the holder died without unlocking: its run.lock is still there but binds no one
    assert (out / "run.lock").read_text().strip() == str(holder.pid)
    r = run_vole("reconstruct", good_run.scene, "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    assert not (out / "run.lock").exists()


def test_stale_lock_naming_a_live_process_does_not_block(tmp_path):
    # pid files outlive their runs and pids are recycled: the old existence-and-pid check
    # refused forever when a dead run's pid now belonged to anything alive (here: pytest)
    ws = Workspace(tmp_path / "out")
    ws.prepare()
    (ws.root / "run.lock").write_text(f"{os.getpid()}\n")
    ws.lock()
    assert (ws.root / "run.lock").read_text().strip() == str(os.getpid())
    other = Workspace(tmp_path / "out")
    with pytest.raises(WorkspaceBusyError, match=f"pid {os.getpid()}"):
        other.lock()
    ws.unlock()
    assert not (ws.root / "run.lock").exists()
    other.lock()
    other.unlock()


def test_pending_outputs_are_published_together(tmp_path):
    ws = Workspace(tmp_path / "out")
    ws.prepare()
    ws.lock()
    for p in (ws.report, ws.mesh):
        ws.claim(p).write_text("old\n")  # a previous run's outputs
    ws.pending(ws.mesh).write_text("new\n")
    assert ws.mesh.read_text() == "old\n"  # a run that dies now leaves the old set
    ws.pending(ws.report).write_text("new\n")
    ws.publish()
    assert ws.mesh.read_text() == ws.report.read_text() == "new\n"
    ws.pending(ws.mesh).write_text("half\n")
    ws.unlock()
    ws.lock()  # the next run discards what a dead one left pending
    assert not list(ws.root.glob("*.pending*"))
    ws.unlock()


def test_a_tool_run_again_logs_beside_its_first_log(tmp_path):
    ws = Workspace(tmp_path / "out")
    ws.prepare()
    assert ws.log("mapper") == ws.logs / "mapper.log"  # nothing run yet
    first, again = ws.new_log("mapper"), ws.new_log("mapper")
    assert (first.name, again.name) == ("mapper.log", "mapper-2.log")
    assert ws.log("mapper") == again and ws.new_log("matcher").name == "matcher.log"
    assert Workspace(ws.root).new_log("mapper").name == "mapper.log"  # a new run starts over


# --------------------------------------------------------------------------- the console


def test_json_prints_only_json(good_run):
    report = json.loads(good_run.stdout)  # the whole of stdout, nothing else
    assert report["volume_ml"] > 0 and report["warnings"] == good_run.report["warnings"]
    assert good_run.stderr == ""


def test_json_mode_sends_stray_output_to_stderr():
    # what --json wraps the run in; a C++ library printing through fd 1 is the real case
    code = ("import os, json\nfrom vole_mvs.progress import stdout_to_stderr\n"
            "with stdout_to_stderr():\n    os.write(1, b'native printf\\n')\n"
            "    print('python print')\nprint(json.dumps({'volume_ml': 1.5}))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=vole_env())
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout) == {"volume_ml": 1.5}
    assert "native printf" in p.stderr and "python print" in p.stderr


def test_non_interactive_progress_is_plain_lines(good_run, tmp_path):
    out = good_run.copy(tmp_path / "out")
    r = run_vole("reconstruct", good_run.scene, "--out", out)
    assert r.returncode == 0, r.stderr
    text = r.stdout + r.stderr
    assert "\r" not in text and "\x1b" not in text, repr(text[:400])
    assert not any(0x2800 <= ord(c) <= 0x28FF for c in text), "spinner glyphs in a log"
    stages = [ln.split()[0] for ln in r.stderr.splitlines() if ln.strip()
              and not ln.startswith("warning:")]
    # every stage is cached: each only loads its results; then the report is written
    assert stages == ["load", *STAGE_ORDER, "report"], r.stderr
    assert f"{good_run.report['volume_ml']:.1f} mL" in r.stdout
