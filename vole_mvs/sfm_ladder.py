"""SfM that escalates when registration is weak: a ladder of ever costlier settings.

The defaults fit rendered textures (800 px, 1024 features, AR-chosen pairs); real
photographs of a smooth object registered 3 of 66 frames with them where COLMAP's own
defaults registered 38 (issue 12). Each rung adds to the one before; the first is the
preset itself, so a capture that registers well costs nothing more. The ladder stops at the
first rung that registers `MIN_SHARE` of the frames, and otherwise keeps the rung that
registered most. A rung whose stage fails for the capture's sake (no verified pair, no pair
to start a model from, too few images registered) counts as registering none, and the
ladder goes on.

Order: first more and finer features, then more pairs, then lower thresholds. Pairs grow
by cost: more AR partners, then vocabulary-tree retrieval (a tree built from the capture's
own features; n·k more pairs, k = 10), then exhaustive matching (n²/2 pairs), which is only
tried up to `EXHAUSTIVE_MAX_FRAMES`. The relaxed initialisation comes last: lower mapper
thresholds let weaker evidence in (a wrong start or registration included), where the rungs
before it only add evidence.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

from .colmap.conf import SfmConf
from .errors import ReconstructionError
from .stages.sfm import SfmResult
from .workspace import Workspace


@dataclass(frozen=True)
class Rung:
    name: str
    """What the rung changes, as recorded in report.json."""
    change: dict
    """SfmConf fields it sets (on top of the rungs before it)."""
    max_frames: int | None = None
    """Captures of more frames skip the rung (and its change does not carry on)."""


EXHAUSTIVE_MAX_FRAMES = 100
"""Largest capture matched exhaustively: its n(n-1)/2 pairs are 4950 at 100 frames, five
times the 10·n that retrieval adds there, and 45k at 300 frames."""

RELAXED = {"init_min_num_inliers": 50, "init_min_tri_angle": 8.0,
           "abs_pose_min_num_inliers": 15, "abs_pose_min_inlier_ratio": 0.15,
           "min_num_matches": 10}
"""The relaxed initialisation: COLMAP's own two relaxations (inliers and angle of the
starting pair halved) at once, which COLMAP tries only where no model starts at all, and
lower bars for registering an image (15 inliers, 15 % of its matches; COLMAP: 30, 25 %)
and for a pair to count (10 matches; COLMAP: 15)."""

RUNGS = (
    Rung("preset", {}),
    Rung("more features, larger images", {"max_num_features": 4096, "max_image_size": 1600}),
    Rung("first octave -1", {"first_octave": -1}),
    Rung("more pair partners", {"pair_max_neighbors": 16, "pair_max_angle_deg": 60.0}),
    Rung("vocabulary-tree retrieval", {"retrieval_neighbors": 10}),
    Rung("exhaustive matching", {"matcher": "exhaustive"}, max_frames=EXHAUSTIVE_MAX_FRAMES),
    Rung("relaxed initialisation", RELAXED),
)

MIN_SHARE = 0.95
"""Share of the frames a rung must register for the ladder to stop there."""


def rung_confs(conf: SfmConf, n_frames: int,
               rungs: tuple[Rung, ...] = RUNGS) -> list[tuple[str, SfmConf]]:
    """The settings of each rung for a capture of `n_frames`, cumulative; a rung that
    changes nothing, or is not for this many frames, is skipped."""
    out, c = [], conf
    for r in rungs:
        if r.max_frames is not None and n_frames > r.max_frames:
            continue
        nxt = replace(c, **r.change)
        if r.change and nxt == c:
            continue
        out.append((r.name, nxt))
        c = nxt
    return out


def run_ladder(main, scene, ws: Workspace, conf: SfmConf, *, preset: str, progress=None,
               rungs: tuple[Rung, ...] = RUNGS) -> tuple[SfmResult, SfmConf, dict]:
    """Climb `rungs` until `MIN_SHARE` of the frames register; `main` is `stages.sfm.main`.

    Returns the chosen stage's result, its settings and the record for report.json (the
    rung reached, and per rung tried: registered frames, seconds, why the ladder went on).
    """
    n = len(scene.frames)
    tried: list[dict] = []
    best: tuple[int, SfmResult, SfmConf, str] | None = None
    last_error: ReconstructionError | None = None
    for name, c in rung_confs(conf, n, rungs):
        if tried and progress:
            progress(f"escalating: {name}")
        t0 = time.perf_counter()
        try:
            out = main(scene, ws, c, preset=preset, progress=progress)
        except ReconstructionError as e:
            last_error = e
            tried.append({"rung": name, "registered": 0, "seconds": _secs(t0),
                          "why": e.message})
            continue
        reg = int(out.info["images_registered"])
        entry = {"rung": name, "registered": reg, "seconds": _secs(t0)}
        tried.append(entry)
        if best is None or reg > best[0]:
            best = (reg, out, c, name)
        if reg >= MIN_SHARE * n:
            break
        entry["why"] = f"registered {reg} of {n} (< {MIN_SHARE:.0%})"
    if best is None:
        raise last_error
    reg, out, c, name = best
    return out, c, {"rung": name, "registered": reg, "frames": n, "tried": tried}


def _secs(t0: float) -> float:
    return round(time.perf_counter() - t0, 2)
