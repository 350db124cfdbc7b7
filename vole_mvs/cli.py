"""Command line: a thin typer layer over the library; the only place that prints and exits."""

from __future__ import annotations

import json
import sys
import traceback
from contextlib import nullcontext
from enum import Enum
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .errors import BATCH_FAILED_EXIT, EXIT_CODES, INTERNAL_EXIT, VoleError
from .stages import STAGE_ORDER

# typer shows a str-Enum's values as the option's choices in --help and refuses others
# with click's usage error (exit 2) before anything runs.
Preset = Enum("Preset", {v: v for v in ("fast", "default", "accurate")}, type=str)
Method = Enum("Method", {v: v for v in ("auto", "fused", "graphcut", "hull")}, type=str)
ScaleFrom = Enum("ScaleFrom", {v: v for v in ("ar", "checkerboard", "factor")}, type=str)
Layout = Enum("Layout", {v: v for v in ("native", "transforms", "polycam", "record3d", "stray",
                                         "mtf", "colmap")}, type=str)
Mvs = Enum("Mvs", {v: v for v in ("builtin", "openmvs")}, type=str)
Stage = Enum("Stage", {v: v for v in STAGE_ORDER}, type=str)

# Options `reconstruct` and `batch` share (typer reads an option's declaration per command).
_PRESET = typer.Option("default", help="speed / accuracy preset")
_METHOD = typer.Option(None, help="volume method (default: auto)")
_MASK_INVERT = typer.Option(False, "--mask-invert", help="masks store food as 0")
_FRAME_SKIP = typer.Option(1, "--frame-skip", min=1, help="keep every K-th frame")
_SCALE_FROM = typer.Option("ar", "--scale-from", help="where the metric scale comes from")
_SQUARE_MM = typer.Option(12.0, "--square-mm", help="checkerboard square size (mm)")
_SCALE = typer.Option(1.0, "--scale", help="--scale-from factor: metres per unit")
_QUIET = typer.Option(False, "--quiet", "-q", help="no progress display")

_EPILOG = ("Exit codes: " + "; ".join(f"{c} {what}" for c, what in EXIT_CODES)
           + ". Capture layouts: `vole-mvs scene-format` prints SCENE_FORMAT.md.")

app = typer.Typer(add_completion=False, no_args_is_help=True, epilog=_EPILOG,
                  help="Metric mesh and volume (mL) of a food item from an AR phone capture.")
console = Console(stderr=True)
out_console = Console()
_state = {"debug": False}


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        out_console.print(f"vole-mvs {version('vole-mvs')}", highlight=False)
        raise typer.Exit(0)


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="show tracebacks on errors"),
          _v: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                  help="print the version and exit")):
    _state["debug"] = debug


def _val(e):
    return None if e is None else e.value


def _fail(err: BaseException) -> None:
    if _state["debug"]:
        traceback.print_exception(err)
    if isinstance(err, VoleError):
        # escape: paths and quoted file lines may hold "[...]", which rich would eat as markup
        console.print(f"[bold red]error:[/] {escape(err.line())}", highlight=False,
                      soft_wrap=True)
        raise typer.Exit(err.exit_code)
    console.print(f"[bold red]internal error:[/] {type(err).__name__}: {escape(str(err))} "
                  "(rerun with --debug for the traceback)", highlight=False, soft_wrap=True)
    raise typer.Exit(INTERNAL_EXIT)


@app.command(epilog=_EPILOG)
def reconstruct(
    scene: Path = typer.Argument(..., help="capture folder (any layout of SCENE_FORMAT.md)"),
    out: str = typer.Option(..., "--out", "-o", help="workspace folder for all outputs (new, "
                            "empty, or the workspace of an earlier run)"),
    preset: Preset = _PRESET,
    fmt: Layout = typer.Option(None, "--format", help="force a capture layout"),
    method: Method = _METHOD,
    mask_invert: bool = _MASK_INVERT,
    frame_skip: int = _FRAME_SKIP,
    hamming: int = typer.Option(0, "--hamming", min=0,
                                help="drop frames within D bits (phash) of the last kept"),
    blur: float = typer.Option(None, "--blur-threshold", help="drop frames less sharp than this "
                               "share of the median sharpness (e.g. 0.35)"),
    min_frames: int = typer.Option(8, "--min-frames", min=3, help="fewest usable frames"),
    scale_from: ScaleFrom = _SCALE_FROM,
    square_mm: float = _SQUARE_MM,
    scale: float = _SCALE,
    mvs: Mvs = typer.Option("builtin", "--mvs", help="dense stereo: builtin, or openmvs "
                            "(binaries on PATH)"),
    force: Stage = typer.Option(None, "--force", help="rerun from this stage"),
    sparse: Path = typer.Option(None, "--sparse", help="reuse this COLMAP model of SCENE's "
                                "images (cameras/images/points3D): no SfM is run"),
    max_frames: int = typer.Option(None, "--max-frames", help="most frames a capture may hold "
                                   "(default 5000)"),
    max_pixels: int = typer.Option(None, "--max-pixels", help="most pixels of one image "
                                   "(default 50000000)"),
    mask_noise: str = typer.Option(None, "--mask-noise", help="masks a few pixels off (a "
                                   "segmenter's): the hull takes their outline noise, auto "
                                   "(found from the masks) or PX; fills gaps under ~3x it"),
    max_video_gb: float = typer.Option(None, "--max-video-gb", help="most decoded video of a "
                                       "Stray capture, GB of raw RGB (default 40)"),
    food: str = typer.Option(None, "--food", help="what the items are, for mass and energy: "
                             "NAME for every item or 1=apple,2=bread (else labels.json beside "
                             "the masks); names from vole_mvs/data/foods.csv"),
    quiet: bool = _QUIET,
    as_json: bool = typer.Option(False, "--json", help="print report.json to stdout"),
):
    """Reconstruct SCENE into OUT: sparse model, metric scale, masks, mesh, volume."""
    from .config import build_conf
    from .pipeline import run
    from .progress import stdout_to_stderr

    try:
        conf = build_conf(_val(preset), method=_val(method), frame_skip=frame_skip,
                          hamming=hamming, blur=blur, min_frames=min_frames,
                          scale_from=_val(scale_from), square_mm=square_mm, factor=scale,
                          mvs=_val(mvs), max_frames=max_frames, max_pixels=max_pixels,
                          max_video_gb=max_video_gb, mask_noise=mask_noise)
        with stdout_to_stderr() if as_json else nullcontext():
            report = run(scene, out, conf, fmt=_val(fmt), mask_invert=mask_invert,
                         force=_val(force), quiet=quiet or as_json, console=console,
                         sparse_model=sparse, food=food)
    except (VoleError, Exception) as err:  # noqa: BLE001 - the CLI owns every exit path
        _fail(err)
        return
    if as_json:
        sys.stdout.write(json.dumps(report, indent=2) + "\n")
    else:
        _summary(report)


def _summary(r: dict) -> None:
    # the name comes from the capture's scene.json: never markup
    t = Table(title=f"vole-mvs · {escape(str(r.get('scene_name', '')))}", show_header=False)
    t.add_row("volume", f"[bold]{r['volume_ml']:.1f} mL[/]")
    for item in r.get("items", [])[1:] if len(r.get("items", [])) > 1 else []:
        t.add_row(f"  item {item['label']}", f"{item['volume_ml']:.1f} mL")
    if r.get("gt_volume_ml") is not None:
        t.add_row("ground truth", f"{r['gt_volume_ml']:.1f} mL ({r['error_pct']:+.2f} %)")
    if r.get("volume_ml_ci"):
        lo, hi = r["volume_ml_ci"]
        t.add_row("90 % interval", f"{lo:.1f} – {hi:.1f} mL")
    if r.get("mass_g") is not None:
        t.add_row("mass, energy", f"{r['mass_g']:.0f} g, {r['energy_kcal']:.0f} kcal")
    t.add_row("method", str(r.get("method")))
    t.add_row("images", f"{r['images_registered']} / {r['images_total']} registered")
    t.add_row("scale", f"{r['scale_source']} (rms {r.get('scale_rms_mm')} mm)")
    t.add_row("points", f"{r.get('points_sparse')} sparse, {r.get('points_object')} on the food")
    t.add_row("mesh", f"{r.get('mesh_faces')} faces, watertight={r.get('watertight')}")
    t.add_row("time", f"{r['seconds']['total']:.1f} s")
    t.add_row("outputs", escape(str(Path(r["workspace"]))))
    t.add_row("page", escape(str(Path(r["workspace"]) / "report.html")))
    out_console.print(t)
    for w in r.get("warnings", []):
        console.print(f"[yellow]warning:[/] {escape(w)}", highlight=False, soft_wrap=True)


@app.command("scene-format")
def scene_format():
    """Print SCENE_FORMAT.md: the capture layouts, mask rule and world-up rules."""
    from importlib.resources import files

    sys.stdout.write(files("vole_mvs").joinpath("docs", "SCENE_FORMAT.md").read_text("utf-8"))


@app.command()
def batch(
    data: Path = typer.Argument(..., help="data set folder: capture folders (any depth) or a "
                                "captures.csv / captures.txt manifest"),
    out: Path = typer.Option(..., "--out", "-o", help="results folder: OUT/<capture>/ "
                             "workspaces, results.csv, results.parquet, summary.json"),
    scheduler: str = typer.Option(None, "--scheduler", help="an existing Dask scheduler, "
                                  "e.g. tcp://host:8786 (default: a LocalCluster here)"),
    workers: int = typer.Option(None, "--workers", help="LocalCluster worker processes "
                                "(default: cores / threads)"),
    threads: int = typer.Option(None, "--threads", help="cores per capture (default 2, or "
                                "cores / --workers)"),
    preset: Preset = _PRESET,
    fmt: Layout = typer.Option(None, "--format", help="force one layout for every capture"),
    method: Method = _METHOD,
    mask_invert: bool = _MASK_INVERT,
    frame_skip: int = _FRAME_SKIP,
    scale_from: ScaleFrom = _SCALE_FROM,
    square_mm: float = _SQUARE_MM,
    scale: float = _SCALE,
    quiet: bool = _QUIET,
    as_json: bool = typer.Option(False, "--json", help="print summary.json to stdout"),
):
    """Reconstruct every capture of DATA on Dask (one task per capture) into OUT."""
    from .batch import BatchOptions, find_captures, plan
    from .config import build_conf
    from .progress import stdout_to_stderr

    try:
        p = plan(workers, threads) if scheduler is None else plan(1, threads or 2)
        preset, method, scale_from, fmt = map(_val, (preset, method, scale_from, fmt))
        opts = BatchOptions(preset=preset, method=method, frame_skip=frame_skip,
                            scale_from=scale_from, square_mm=square_mm, scale=scale,
                            format=fmt, mask_invert=mask_invert, threads=p.threads)
        build_conf(preset, method=method, scale_from=scale_from)  # bad options fail here
        caps = find_captures(data, exclude=out)
    except (VoleError, Exception) as err:  # noqa: BLE001 - the CLI owns every exit path
        _fail(err)
        return
    # --json: worker processes inherit file descriptor 1 when they start; anything a library
    # prints there must not land in the JSON document
    with stdout_to_stderr() if as_json else nullcontext():
        summ = _batch_on_cluster(scheduler, p, caps, out, opts, quiet)
    if as_json:
        sys.stdout.write(json.dumps(summ, indent=2) + "\n")
    else:
        _batch_summary(summ, out)
    if summ["failed"]:
        raise typer.Exit(BATCH_FAILED_EXIT)


def _batch_on_cluster(scheduler, p, caps, out, opts, quiet) -> dict:
    from .batch import local_client, remote_client

    try:
        client = remote_client(scheduler) if scheduler else local_client(p)
    except (VoleError, Exception) as err:  # noqa: BLE001
        _fail(err)
    with client:
        where = scheduler or f"LocalCluster, {p.workers} worker(s) x {p.threads} thread(s)"
        console.print(f"{len(caps)} capture(s) on {where}; dashboard: {client.dashboard_link}",
                      highlight=False, soft_wrap=True, markup=False)
        try:
            return _batch_progress(client, caps, out, opts, quiet)
        except (VoleError, Exception) as err:  # noqa: BLE001
            _fail(err)
        finally:
            if scheduler is None:
                client.cluster.close()


def _batch_progress(client, caps, out, opts, quiet) -> dict:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from .batch.runner import run_batch

    def line(row: dict) -> None:
        what = (f"{row.get('volume_ml'):.1f} mL" if row["status"] == "done"
                else f"failed: {row.get('error')}")
        console.print(f"{row['capture']}: {what}", markup=False, highlight=False,
                      soft_wrap=True)

    if quiet:
        return run_batch(client, caps, out, opts)
    if not console.is_terminal:
        return run_batch(client, caps, out, opts, on_row=line)
    with Progress("captures", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as bar:
        task = bar.add_task("captures", total=len(caps))

        def row_done(row: dict) -> None:
            line(row)
            bar.advance(task)

        return run_batch(client, caps, out, opts, on_row=row_done)


def _batch_summary(s: dict, out: Path) -> None:
    t = Table(title="vole-mvs batch", show_header=False)
    t.add_row("captures", f"{s['done']} done, {s['failed']} failed of {s['captures']}")
    if s["mape_pct"] is not None:
        w = s["worst_error"]
        t.add_row("vs truth", f"MAPE {s['mape_pct']:.2f} % over {s['with_truth']}, worst "
                  f"{w['error_pct']:+.2f} % ({escape(w['capture'])})")
    t.add_row("time", f"{s['wall_s']:.1f} s wall, {s['capture_seconds_mean'] or 0:.1f} s "
              "per capture")
    t.add_row("results", escape(str(out / "results.csv")))
    out_console.print(t)
    for name in s["failed_captures"]:
        console.print(f"[yellow]failed:[/] {escape(name)}", highlight=False, soft_wrap=True)


@app.command()
def doctor():
    """Check colmap, Python packages, optional OpenMVS, disk and memory."""
    from .doctor import print_report

    code = print_report(out_console, console)
    if code:
        raise typer.Exit(code)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
