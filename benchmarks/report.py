"""Results on disk: JSON under results/, Markdown sections of README.md, machine stamps."""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent


class Sink:
    """Where a run's outputs go: README.md with plots/ beside it and results/ (JSON).

    The default is benchmarks/ itself; smoke tests point it elsewhere so that they never
    overwrite measured tables.
    """

    def __init__(self, readme: Path | None = None):
        self.readme = Path(readme or HERE / "README.md").resolve()
        self.plots = self.readme.parent / "plots"
        self.results = self.readme.parent / "results"

    def plot_path(self, name: str) -> Path:
        self.plots.mkdir(parents=True, exist_ok=True)
        return self.plots / f"{name}.png"

    def link(self, path: Path, alt: str) -> str:
        return f"![{alt}]({path.relative_to(self.readme.parent).as_posix()})"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _colmap_version() -> str:
    try:
        from vole_mvs.colmap.binary import colmap_info

        return colmap_info().version
    except Exception:  # noqa: BLE001 - a stamp must not fail a finished suite
        return "unknown"


def _git() -> str:
    """Commit of the code measured (+dirty when the tree has changes): vole_mvs moves on."""
    import subprocess

    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, text=True,
                             capture_output=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "vole_mvs"],
                               cwd=HERE.parent, text=True, capture_output=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{rev}{'+dirty' if dirty else ''}" if rev else "unknown"


def machine() -> dict:
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "cpu_model": cpu_model(),
            "python": platform.python_version(), "colmap": _colmap_version(), "git": _git(),
            # other work on the machine slows every number here: say how busy it was
            "load_avg": [round(v, 2) for v in os.getloadavg()],
            "date": dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")}


def stamp(m: dict) -> str:
    load = m.get("load_avg")
    busy = f", load average {load[1]:.1f} (5 min) when it ended" if load else ""
    code = f", vole-mvs {m['git']}" if "git" in m else ""
    return (f"_Measured {m['date']} on {m['cpu_model']}, {m['cpus']} CPUs, {m['platform']}, "
            f"Python {m['python']}{', COLMAP ' + m['colmap'] if 'colmap' in m else ''}{code}"
            f"{busy}._")


def save(sink: Sink, suite: str, data: dict) -> Path:
    """results/<suite>-<timestamp>.json plus results/<suite>-latest.json."""
    sink.results.mkdir(parents=True, exist_ok=True)
    ts = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = json.dumps(data, indent=1, default=str) + "\n"
    path = sink.results / f"{suite}-{ts}.json"
    path.write_text(text)
    (sink.results / f"{suite}-latest.json").write_text(text)
    return path


def fmt(v, nd: int = 2) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def pm(mean, std, nd: int = 2) -> str:
    """mean ± std, or just the mean for a single run."""
    if mean is None:
        return "–"
    return fmt(mean, nd) if not std else f"{mean:.{nd}f} ± {std:.{nd}f}"


CHAMFER_HEAD = "Chamfer mm (ICP)"
CHAMFER_NOTE = ("Chamfer: mean of the two directed mean distances between 20 000 surface samples "
                "of the mesh and of the true mesh, in the AR world the mesh is in (holds the AR "
                "registration offset), and in brackets after a rigid ICP onto the truth (the "
                "shape error alone).")


def chamfer_cell(recs: list[dict]) -> str:
    """'AR-world (after ICP)' Chamfer means over runs, in mm."""
    import numpy as np

    ch = [r.get("chamfer", {}) for r in recs]
    a = [c["mean_mm"] for c in ch if "mean_mm" in c]
    b = [c["icp_mean_mm"] for c in ch if "icp_mean_mm" in c]
    if not a:
        return "–"
    return f"{np.mean(a):.2f} ({np.mean(b):.2f})" if b else f"{np.mean(a):.2f}"


def table(headers: list[str], rows: list[list]) -> str:
    # a literal | would end the cell
    headers = [h.replace("|", "\\|") for h in headers]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(c if isinstance(c, str) else fmt(c) for c in r) + " |"
              for r in rows]
    return "\n".join(lines)


def update_section(readme: Path, suite: str, body: str) -> None:
    """Replace the text between <!-- BEGIN:suite --> and <!-- END:suite --> (append if new)."""
    begin, end = f"<!-- BEGIN:{suite} -->", f"<!-- END:{suite} -->"
    block = f"{begin}\n{body.strip()}\n{end}"
    text = readme.read_text() if readme.exists() else ""
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _: block, text)
    else:
        text = text.rstrip() + f"\n\n{block}\n"
    readme.write_text(text)
