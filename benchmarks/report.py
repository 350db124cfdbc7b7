"""Results on disk: JSON under results/, Markdown sections of README.md, machine stamps."""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
PLOTS = HERE / "plots"
README = HERE / "README.md"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict:
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "cpu_model": cpu_model(),
            "python": platform.python_version(),
            "date": dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")}


def stamp(m: dict) -> str:
    return (f"_Measured {m['date']} on {m['cpu_model']}, {m['cpus']} CPUs, {m['platform']}, "
            f"Python {m['python']}._")


def save(suite: str, data: dict) -> Path:
    """results/<suite>-<timestamp>.json plus results/<suite>-latest.json."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    ts = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = json.dumps(data, indent=1, default=str) + "\n"
    path = RESULTS / f"{suite}-{ts}.json"
    path.write_text(text)
    (RESULTS / f"{suite}-latest.json").write_text(text)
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


def table(headers: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(c if isinstance(c, str) else fmt(c) for c in r) + " |"
              for r in rows]
    return "\n".join(lines)


def plot_link(path: Path, alt: str) -> str:
    return f"![{alt}]({path.relative_to(HERE).as_posix()})"


def update_section(suite: str, body: str, readme: Path = README) -> None:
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
