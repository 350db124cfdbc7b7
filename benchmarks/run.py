"""Entry point: `python -m benchmarks.run --suite SUITE` (one of SUITES below).

Each suite writes its results to results/<suite>-<time>.json and rewrites its section(s) of
README.md (between <!-- BEGIN:name --> and <!-- END:name -->) and its plots in plots/.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from . import (
    ablation,
    accuracy,
    batch,
    generalisation,
    interval_fit,
    openmvs,
    quick,
    realphoto,
    scaling,
    sparse,
    summary,
    uncertainty,
)
from .common import ROOT, SUITE_SCENES, log, scene
from .report import Sink, machine, save, update_section

SUITES = ("quick", "standard", "sparse", "accuracy", "ablation", "scaling", "batch",
          "openmvs", "uncertainty", "generalisation", "realphoto")
SPARSE_SCENES = ("donut",)
ABLATION_SCENES = ("donut",)
ABLATION_FRAMES = 160
"""A longer capture than the suite's 80 frames, so that --frame-skip 20 still keeps 8."""


def _names(text: str | None, default) -> list[str]:
    return [s for s in text.split(",") if s] if text else list(default)


def _size(text: str | None) -> dict:
    if not text:
        return {}
    w, h = (int(v) for v in text.lower().split("x"))
    return {"width": w, "height": h}


def _finish(sink: Sink, suite: str, data: dict, t0: float) -> dict:
    data["machine"] = machine()
    data["wall_s"] = round(time.perf_counter() - t0, 1)
    log(f"{suite}: results in {save(sink, suite, data)}")
    return data


def _latest(sink: Sink, name: str) -> dict | None:
    p = sink.results / f"{name}-latest.json"
    return json.loads(p.read_text()) if p.exists() else None


def _rerender(sink: Sink, suite: str, work: Path | None = None) -> int:
    def latest(name: str) -> dict | None:
        return _latest(sink, name)

    if suite == "generalisation":
        done = [d for d in (latest(f"generalisation-{s}") for s in ("tuning", "validation")) if d]
        if work is not None:
            # a run cut short left only its per-scene records: finish from those
            have = {d["set"] for d in done}
            for s in ("tuning", "validation"):
                if s not in have and (work / "gen" / f"records-{s}-scale.json").exists():
                    d = generalisation.from_records(work / "gen", s)
                    d["machine"] = machine()
                    save(sink, f"generalisation-{s}", d)
                    done.append(d)
        for d in done:
            update_section(sink.readme, f"generalisation-{d['set']}", generalisation.section(d))
        seen = [d for d in (latest(f"generalisation-{s}-observability")
                            for s in ("tuning", "validation", "plates")) if d]
        for d in seen:
            update_section(sink.readme, f"generalisation-{d['set']}-observability",
                           generalisation.section(d))
        done += seen
        full = _full_sections(sink, work) if work is not None else 0
        return 0 if done or full else 1
    simple = {"quick": quick.section, "scaling": scaling.section, "ablation": ablation.section,
              "openmvs": openmvs.section, "uncertainty": uncertainty.section,
              "realphoto": lambda d, _sink: realphoto.section(d)}
    if suite in simple:
        data = latest(suite)
        if data:
            update_section(sink.readme, suite, simple[suite](data, sink))
        return 0 if data else 1
    if suite in ("standard", "batch") and latest("batch"):
        update_section(sink.readme, "batch", batch.section(latest("batch")))
    sp, acc = latest("sparse"), latest("accuracy")
    if sp and suite in ("standard", "sparse"):
        update_section(sink.readme, "sparse", sparse.section(sp))
    if acc and suite in ("standard", "accuracy"):
        update_section(sink.readme, "accuracy", accuracy.section(acc, sink, sp))
        update_section(sink.readme, "standard", summary.section(sp, acc))
    return 0


def _full_sections(sink: Sink, work: Path) -> int:
    """The `full` mode's sections from its records, with the figures of the current rules
    (benchmarks/interval_fit.py: the interval's factor fitted on the tuning set)."""
    runs: dict[str, dict] = {}

    def load(s: str) -> list[dict] | None:
        d = _latest(sink, f"generalisation-{s}-full")
        if d is None and (work / "gen" / f"records-{s}-full.json").exists():
            d = {**generalisation.from_records(work / "gen", s, mode="full"),
                 "machine": machine()}
        if d is None:
            return None
        d["partial"] = len(d["records"]) < generalisation.SETS[s][1]
        runs[s] = d
        return d["records"]

    inflate, sets = interval_fit.refit(work / "gen", load)
    for s, recs in sets.items():
        d = {**runs[s], "records": recs, "inflate_fitted_on_tuning": inflate}
        save(sink, f"generalisation-{s}-full", d)
        update_section(sink.readme, f"generalisation-{s}-full", generalisation.section(d))
    return len(sets)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__)
    ap.add_argument("--suite", choices=SUITES, default="quick")
    ap.add_argument("--scenes", help="comma-separated dev-suite presets (default: per suite)")
    ap.add_argument("--repeats", type=int, help="runs per scene (standard 3, others 1)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench",
                    help="folder for the run workspaces (default out/bench)")
    ap.add_argument("--baseline-scenes", help="scenes that also get the separate-method runs "
                    f"and baseline (a) (default {','.join(accuracy.BASELINE_SCENES)})")
    ap.add_argument("--sparse-scenes", help=f"default {','.join(SPARSE_SCENES)}")
    ap.add_argument("--max-frames", type=int, default=320, help="scaling: largest frame count")
    ap.add_argument("--skips", help="ablation: --frame-skip values (default "
                    f"{','.join(map(str, ablation.SKIPS))})")
    ap.add_argument("--hamming", help="ablation: --hamming values (default 1..12)")
    ap.add_argument("--frames", type=int, help="override every scene's frame count (smoke "
                    "tests: writes data/bench variants)")
    ap.add_argument("--size", help="override every scene's image size, e.g. 400x300")
    ap.add_argument("--merge", action="store_true", help="accuracy: keep the latest results "
                    "of the scenes not run now (complete a suite scene by scene)")
    ap.add_argument("--seeds", help="uncertainty: seed offsets of the small scene variants "
                    f"(default {','.join(map(str, uncertainty.SEEDS))})")
    ap.add_argument("--reuse", help="uncertainty: finished workspaces (comma-separated) "
                    "whose report.json is reused read only, besides the suite's own")
    ap.add_argument("--no-collect", action="store_true", help="uncertainty: reconstruct "
                    "nothing, measure the finished workspaces only")
    ap.add_argument("--from-results", action="store_true", help="only rewrite the README "
                    "sections and plots from results/<suite>-latest.json (no runs)")
    ap.add_argument("--readme", type=Path, help="write README/plots/results beside this file "
                    "instead of benchmarks/ (smoke tests)")
    ap.add_argument("--set", choices=("tuning", "validation", "plates"), default="validation",
                    help="generalisation: which generated set")
    ap.add_argument("--count", type=int, help="generalisation: first N scenes of the set")
    ap.add_argument("--mode", choices=("scale", "ar", "full", "remesh", "observability"),
                    default="scale",
                    help="generalisation: SfM + both scale estimators; ar: only the AR errors "
                    "on the drawn orbits (no images, --count may exceed the set); full: the "
                    "whole pipeline; remesh: full's runs again from the mesh stage; "
                    "observability: the space the true cameras cannot see (no images)")
    ap.add_argument("--gen-dir", type=Path, default=ROOT / "data" / "gen",
                    help="generalisation: rendered scenes (rendered there when missing)")
    ap.add_argument("--minutes", type=float, help="generalisation: stop starting scenes "
                    "after this many minutes (realphoto: the optional vole-mvs rows)")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    sink = Sink(a.readme)
    over = {**({"frames": a.frames} if a.frames else {}), **_size(a.size)}
    repeats = a.repeats or (3 if a.suite == "standard" else 1)
    work = a.out.resolve()
    t0 = time.perf_counter()
    if a.from_results:
        return _rerender(sink, a.suite, work)

    if a.suite == "quick":
        bs = scene(_names(a.scenes, ["demo"])[0], **over)
        data = _finish(sink, "quick", quick.run(bs, work, repeats), t0)
        update_section(sink.readme, "quick", quick.section(data, sink))
        return 0
    if a.suite == "scaling":
        preset = _names(a.scenes, [scaling.PRESET])[0]
        data = _finish(sink, "scaling", scaling.run(work, preset=preset, max_frames=a.max_frames,
                                                    repeats=repeats), t0)
        update_section(sink.readme, "scaling", scaling.section(data, sink))
        return 0
    if a.suite == "openmvs":
        from vole_mvs.mvs.openmvs import require_openmvs

        require_openmvs()  # before half an hour of runs, not after the first scene
        size = over or {"frames": openmvs.FRAMES, "width": openmvs.WIDTH,
                        "height": openmvs.HEIGHT}
        scenes = [scene(n, **size) for n in _names(a.scenes, openmvs.SCENES)]
        data = openmvs.run(scenes, work, partial=sink.results / "openmvs-partial.json")
        data["size"] = {"frames": scenes[0].truth["spec"]["frames"],
                        "width": scenes[0].truth["spec"]["width"],
                        "height": scenes[0].truth["spec"]["height"]}
        data = _finish(sink, "openmvs", data, t0)
        update_section(sink.readme, "openmvs", openmvs.section(data, sink))
        return 0
    if a.suite == "uncertainty":
        root = work / "uncertainty"
        seeds = tuple(int(v) for v in _names(a.seeds, uncertainty.SEEDS))
        if not a.no_collect:
            uncertainty.collect(_names(a.scenes, SUITE_SCENES), seeds, root,
                                size={**uncertainty.SMALL, **over})
        found = uncertainty.workspaces(root, [Path(p) for p in _names(a.reuse, [])])
        data = _finish(sink, "uncertainty", uncertainty.run(found, work / "uncertainty-cache"),
                       t0)
        update_section(sink.readme, "uncertainty", uncertainty.section(data))
        return 0
    if a.suite == "generalisation":
        deadline = time.time() + 60 * a.minutes if a.minutes else None
        size = _size(a.size)
        data = generalisation.run(a.set, a.gen_dir, work / "gen", count=a.count, mode=a.mode,
                                  max_frames=a.frames or 60,
                                  max_size=(size["width"], size["height"]) if size else (640, 480),
                                  deadline=deadline)
        # remesh rewrites the full mode's records and section
        name = f"generalisation-{a.set}" + ("" if a.mode == "scale" else f"-{data['mode']}")
        data = _finish(sink, name, data, t0)
        update_section(sink.readme, name, generalisation.section(data))
        return 0
    if a.suite == "realphoto":
        _realphoto_suite(sink, work, a.minutes, t0)
        return 0
    if a.suite == "ablation":
        scenes = [scene(n, **(over or {"frames": ABLATION_FRAMES}))
                  for n in _names(a.scenes, ABLATION_SCENES)]
        skips = tuple(int(v) for v in _names(a.skips, ablation.SKIPS))
        ham = tuple(int(v) for v in _names(a.hamming, ablation.HAMMING))
        data = _finish(sink, "ablation", ablation.run(scenes, work, skips, ham), t0)
        update_section(sink.readme, "ablation", ablation.section(data, sink))
        return 0

    if a.suite == "batch":
        _batch_suite(sink, work)
        return 0

    sp = None
    if a.suite in ("standard", "sparse"):
        names = _names(a.sparse_scenes or (a.scenes if a.suite == "sparse" else None),
                       SPARSE_SCENES)
        sp = _finish(sink, "sparse", sparse.run([scene(n, **over) for n in names], work),
                     time.perf_counter())
        update_section(sink.readme, "sparse", sparse.section(sp))
    if a.suite in ("standard", "accuracy"):
        scenes = [scene(n, **over) for n in _names(a.scenes, SUITE_SCENES)]
        base = tuple(_names(a.baseline_scenes, accuracy.BASELINE_SCENES))
        t1 = time.perf_counter()
        if sp is None:
            # a standalone accuracy run still compares with the last sparse benchmark (and
            # lends baseline (a) its COLMAP model while that workspace exists)
            sp = _latest(sink, "sparse")
        old = _latest(sink, "accuracy") if a.merge else None
        acc = accuracy.run(scenes, repeats, work, base, sp)
        acc = _finish(sink, "accuracy", acc, t1)
        if old:
            acc = accuracy.merge(old, acc)
            save(sink, "accuracy", acc)
        update_section(sink.readme, "accuracy", accuracy.section(acc, sink, sp))
    if a.suite in ("standard", "accuracy"):
        update_section(sink.readme, "standard", summary.section(sp, acc))
    if a.suite == "standard":
        _batch_suite(sink, work)
    return 0


def _realphoto_suite(sink: Sink, work: Path, minutes: float | None, t0: float) -> None:
    from tools.temple import find_source

    src = find_source(ROOT)
    if src is None:
        raise SystemExit("templeRing photographs not found: set VOLE_TEMPLE_DIR")
    deadline = time.time() + 60 * minutes if minutes else None
    data = realphoto.run(src, work / "realphoto", deadline=deadline,
                         partial=sink.results / "realphoto-partial.json")
    data = _finish(sink, "realphoto", data, t0)
    update_section(sink.readme, "realphoto", realphoto.section(data))


def _batch_suite(sink: Sink, work: Path) -> None:
    t0 = time.perf_counter()
    data = _finish(sink, "batch", batch.run(work), t0)
    update_section(sink.readme, "batch", batch.section(data))


if __name__ == "__main__":
    raise SystemExit(main())
