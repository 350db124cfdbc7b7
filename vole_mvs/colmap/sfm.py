"""COLMAP sparse reconstruction: database, SIFT, matching, mapping (one function per stage)."""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from ..errors import ReconstructionError, ToolError
from ..geometry import view_angles
from ..scene.model import Scene
from . import vocab_tree
from .binary import run_colmap
from .conf import SfmConf
from .database import DbCamera, DbImage, create_database, database_stats, read_image_ids
from .matching import match_pairs
from .model import largest_model


@dataclass(frozen=True)
class ImageSet:
    """The frames as COLMAP sees them: one root folder and names relative to it."""

    root: Path
    names: list[str]


def image_set(scene: Scene) -> ImageSet:
    paths = [f.image_path.resolve() for f in scene.frames]
    root = Path(os.path.commonpath([p.parent for p in paths]))
    return ImageSet(root, [p.relative_to(root).as_posix() for p in paths])


SAME_CAMERA_TOL = 0.005
"""Per-frame intrinsics within this share of the focal length (pixel terms) and 1e-3
(distortion terms) of a camera's first frame share that COLMAP camera: AR apps report K
per frame with 1-2 px of jitter, and one camera per frame weakens the bundle adjustment."""


def _frame_camera(k) -> tuple[str, tuple[float, ...]]:
    params = (k.fx, k.fy, k.cx, k.cy, *k.dist)
    model = k.model if k.dist else "PINHOLE"
    if model == "PINHOLE" and abs(k.fx - k.fy) <= 1e-4 * k.fx:
        # Square pixels, as AR apps report them: one focal length for bundle adjustment to
        # refine; with fx and fy free one of them drifts and the volume with it.
        model, params = "SIMPLE_PINHOLE", ((k.fx + k.fy) / 2, k.cx, k.cy)
    return model, params


def _near(a: tuple[float, ...], b: tuple[float, ...], n_pixel_terms: int) -> bool:
    tol = SAME_CAMERA_TOL * a[0]
    return all(abs(x - y) <= (tol if i < n_pixel_terms else 1e-3)
               for i, (x, y) in enumerate(zip(a, b, strict=True)))


def _cameras_for(scene: Scene) -> tuple[list[DbCamera], list[int]]:
    """One COLMAP camera per distinct intrinsics (near-equal ones merged, see SAME_CAMERA_TOL;
    one per image size when there are none)."""
    groups: list[tuple[tuple, list[tuple[float, ...]]]] = []  # (model, w, h), members
    index = []
    for f in scene.frames:
        if f.intrinsics is not None:
            k = f.intrinsics
            model, params = _frame_camera(k)
            n_pix = 3 if model == "SIMPLE_PINHOLE" else 4
            key = (model, k.width, k.height, True)
        else:
            with Image.open(f.image_path) as im:
                w, h = im.size
            # COLMAP's own guess for an unknown focal length (default_focal_length_factor).
            key, params, n_pix = ("SIMPLE_RADIAL", w, h, False), (1.2 * max(w, h), w / 2,
                                                                  h / 2, 0.0), 4
        for gi, (gkey, members) in enumerate(groups):
            if gkey == key and len(members[0]) == len(params) and _near(members[0], params,
                                                                         n_pix):
                members.append(params)
                index.append(gi)
                break
        else:
            groups.append((key, [params]))
            index.append(len(groups) - 1)
    cams = [DbCamera(key[0], key[1], key[2],
                     tuple(float(v) for v in np.median(np.array(members), axis=0)), key[3])
            for key, members in groups]
    return cams, index


def prepare_database(scene: Scene, images: ImageSet, db_path: Path) -> dict[str, int]:
    cams, index = _cameras_for(scene)
    dbimgs = []
    for f, name, ci in zip(scene.frames, images.names, index, strict=True):
        prior = tuple(float(v) for v in f.center) if scene.has_ar else None
        dbimgs.append(DbImage(name, ci, prior))
    return create_database(db_path, cams, dbimgs)


def extract_features(db: Path, images: ImageSet, conf: SfmConf, log: Path) -> float:
    list_path = db.parent / "image_list.txt"
    list_path.write_text("\n".join(images.names) + "\n")
    return run_colmap("feature_extractor", {
        "database_path": db,
        "image_path": images.root,
        "image_list_path": list_path,
        "SiftExtraction.use_gpu": 0,
        "SiftExtraction.num_threads": conf.num_threads,
        "SiftExtraction.max_image_size": conf.max_image_size,
        "SiftExtraction.max_num_features": conf.max_num_features,
        "SiftExtraction.first_octave": conf.first_octave,
        "SiftExtraction.max_num_orientations": conf.max_num_orientations,
    }, log)


def _view_geometry(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres and the point the capture looks at, from the centres alone.

    An orbit looks at roughly its middle, below the phone. The rotations of layouts that
    carry full poses are not used: with them the pairs (and so the whole model) depended on
    the layout, and the same capture written as native and as transforms.json gave different
    volumes (the rendered donut: 30 and 32 pairs).
    """
    centers = scene.centers()
    target = centers.mean(0)
    target[1] = centers[:, 1].min() - 0.5 * np.ptp(centers[:, 1]) - 0.05
    return centers, target


def select_pairs(scene: Scene, conf: SfmConf) -> list[tuple[int, int]]:
    """Pairs whose rays to the food differ by at most pair_max_angle_deg, plus time neighbours.

    Views of a 360° orbit that look at the food from similar directions share most of what
    they see; that closes the loop without matching every pair (4–6× faster than exhaustive).
    Each view also gets the partner nearest each of `pair_wide_angles_deg`: the mapper starts
    only from a pair whose points meet at 16° or more, and the nearest partners of a dense
    orbit are all closer than that.
    """
    centers, target = _view_geometry(scene)
    # An even ring puts the two neighbours of a view at the same angle: rounded, the tie goes
    # to the lower index whatever the last digits of the centres (locations.txt carries 9,
    # transforms.json 17; unrounded, the templeRing's pairs differed in 2 of 194).
    ang = np.round(view_angles(centers, target), 3)
    n = len(centers)
    pairs: set[tuple[int, int]] = set()
    for i in range(n):
        order = np.argsort(ang[i], kind="stable")
        partners = [j for j in order if j != i and ang[i, j] <= conf.pair_max_angle_deg]
        for j in partners[: conf.pair_max_neighbors]:
            pairs.add((min(i, j), max(i, j)))
        for a in conf.pair_wide_angles_deg:
            j = int(np.argmin(np.abs(ang[i] - a)))
            if j != i and abs(ang[i, j] - a) <= 0.25 * a:
                pairs.add((min(i, j), max(i, j)))
        for j in range(i + 1, min(n, i + 3)):
            pairs.add((i, j))
    return sorted(pairs)


def sequential_pairs(n: int, overlap: int) -> list[tuple[int, int]]:
    """COLMAP's sequential_matcher pairs: the next `overlap` frames and frames 2**k ahead."""
    pairs = {(i, i + d) for i in range(n) for d in range(1, overlap + 1) if i + d < n}
    pairs |= {(i, i + 2**k) for i in range(n) for k in range(overlap) if i + 2**k < n}
    return sorted(pairs)


def matcher_kind(scene: Scene, conf: SfmConf) -> str:
    """The pairing actually used: ar_pairs needs AR poses and falls back to sequential."""
    if conf.matcher == "ar_pairs":
        return "ar_pairs" if scene.has_ar else "sequential"
    if conf.matcher in ("sequential", "exhaustive"):
        return conf.matcher
    raise ValueError(f"unknown matcher {conf.matcher}")


def frame_pairs(scene: Scene, conf: SfmConf) -> list[tuple[int, int]]:
    n = len(scene.frames)
    kind = matcher_kind(scene, conf)
    if kind == "ar_pairs":
        return select_pairs(scene, conf)
    if kind == "sequential":
        return sequential_pairs(n, conf.sequential_overlap)
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def retrieval_pairs(db: Path, images: ImageSet, conf: SfmConf, work: Path,
                    log: Path) -> list[tuple[int, int]]:
    """Frame pairs by vocabulary-tree retrieval (the tree is built into `work`); none when
    retrieval is off or every pair is matched anyway."""
    if conf.retrieval_neighbors <= 0 or conf.matcher == "exhaustive":
        return []
    tree = work / "vocab_tree.bin"
    shape = vocab_tree.build_tree(db, tree, log.with_name(log.stem + "_vocab_tree.log"))
    index = {iid: images.names.index(name) for name, iid in read_image_ids(db).items()}
    found = vocab_tree.retrieve_pairs(db, tree, conf.retrieval_neighbors,
                                      log.with_name(log.stem + "_retrieval.log"))
    pairs = sorted((min(index[a], index[b]), max(index[a], index[b])) for a, b in found)
    (work / "retrieval.json").write_text(json.dumps({**shape, "pairs": pairs}) + "\n")
    return pairs


def _colmap_matcher(kind: str, conf: SfmConf, pairs_path: Path, log: Path,
                    common: dict) -> None:
    if kind in ("ar_pairs", "listed"):
        run_colmap("matches_importer", {**common, "match_list_path": pairs_path,
                                        "match_type": "pairs"}, log)
    elif kind == "sequential":
        run_colmap("sequential_matcher", {**common,
                   "SequentialMatching.overlap": conf.sequential_overlap,
                   "SequentialMatching.loop_detection": 0}, log)
    else:
        run_colmap("exhaustive_matcher", common, log)


def match_features(db: Path, images: ImageSet, scene: Scene, conf: SfmConf, work: Path,
                   log: Path) -> dict[str, float]:
    """Match and verify the frame pairs; seconds of each step. Retrieved pairs are added
    to the matcher's own (`work`/retrieval.json lists them with the tree's shape)."""
    common = {"database_path": db, "SiftMatching.use_gpu": 0,
              "SiftMatching.num_threads": conf.num_threads,
              "SiftMatching.max_num_matches": conf.max_num_matches,
              "SiftMatching.max_num_trials": conf.verify_max_trials}
    if conf.match_backend not in ("colmap", "numpy"):
        raise ValueError(f"unknown match backend {conf.match_backend}")
    t0 = time.perf_counter()
    own = frame_pairs(scene, conf)
    found = retrieval_pairs(db, images, conf, work, log)
    pairs = sorted(set(own) | set(found))
    out = {"retrieve": round(time.perf_counter() - t0, 2)} if found else {}
    pairs_path = work / "pairs.txt"
    pairs_path.write_text("".join(f"{images.names[i]} {images.names[j]}\n" for i, j in pairs))
    t0 = time.perf_counter()
    if conf.match_backend == "colmap":
        # retrieved pairs beyond the matcher's own: COLMAP matches the listed pairs
        kind = "listed" if len(pairs) > len(own) else matcher_kind(scene, conf)
        _colmap_matcher(kind, conf, pairs_path, log, common)
        return {**out, "match": round(time.perf_counter() - t0, 2)}
    ids = read_image_ids(db)
    match_pairs(db, [(ids[images.names[i]], ids[images.names[j]]) for i, j in pairs],
                max_num_matches=conf.max_num_matches)
    t1 = time.perf_counter()
    # matches_importer finds the matches in the database and only verifies them.
    if conf.verify_threads is not None:
        common["SiftMatching.num_threads"] = conf.verify_threads
    run_colmap("matches_importer", {**common, "match_list_path": pairs_path,
                                    "match_type": "pairs"}, log)
    return {**out, "match": round(t1 - t0, 2), "verify": round(time.perf_counter() - t1, 2)}


def map_model(db: Path, images: ImageSet, conf: SfmConf, out: Path, log: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    opts = {
        "database_path": db, "image_path": images.root, "output_path": out,
        "Mapper.num_threads": conf.num_threads,
        "Mapper.ba_refine_focal_length": conf.refine_focal,
        "Mapper.ba_refine_principal_point": 0,
        "Mapper.ba_refine_extra_params": conf.refine_extra,
        # A start from a bad pair ends in a model of a few images; with multiple models
        # COLMAP drops such a model and starts again from another pair (what low-texture
        # items need), and a second model may hold frames the first could not take
        # (largest_model picks).
        "Mapper.multiple_models": 1,
        "Mapper.max_num_models": conf.max_num_models,
        "Mapper.extract_colors": 1,
        # None (the default) leaves COLMAP's own value: run_colmap drops the option
        "Mapper.init_min_num_inliers": conf.init_min_num_inliers,
        "Mapper.init_min_tri_angle": conf.init_min_tri_angle,
        "Mapper.abs_pose_min_num_inliers": conf.abs_pose_min_num_inliers,
        "Mapper.abs_pose_min_inlier_ratio": conf.abs_pose_min_inlier_ratio,
        "Mapper.min_num_matches": conf.min_num_matches,
    }
    if conf.fast_ba:
        opts.update({"Mapper.ba_global_images_ratio": conf.ba_global_ratio,
                     "Mapper.ba_global_points_ratio": conf.ba_global_ratio,
                     "Mapper.ba_global_max_num_iterations": conf.ba_global_iterations,
                     "Mapper.ba_local_max_num_iterations": conf.ba_local_iterations})
        if conf.ba_function_tolerance > 0:
            opts.update({"Mapper.ba_local_function_tolerance": conf.ba_function_tolerance,
                         "Mapper.ba_global_function_tolerance": conf.ba_function_tolerance})
        if conf.ba_max_refinements is not None:
            opts.update({"Mapper.ba_local_max_refinements": conf.ba_max_refinements,
                         "Mapper.ba_global_max_refinements": conf.ba_max_refinements})
    try:
        run_colmap("mapper", opts, log)
    except ToolError as e:
        if "failed to create sparse model" not in e.tail:
            raise
        # Every start ended in a model under 10 images and was dropped; map once more keeping
        # the first, so that the caller can say how many images could be registered.
        shutil.rmtree(out)
        out.mkdir()
        single = log.with_name(log.stem + "_single_model.log")
        try:
            run_colmap("mapper", {**opts, "Mapper.multiple_models": 0}, single)
        except ToolError as e2:
            if "failed to create sparse model" not in e2.tail:
                raise
            # no pair could start a model: the capture's doing, which other settings may mend
            raise ReconstructionError("COLMAP's mapper found no image pair to start a model "
                                      "from", path=single,
                                      fix="the frames need more overlap and texture") from None
    return largest_model(out)


def polish_model(model: Path, conf: SfmConf, log: Path) -> None:
    """One full global bundle adjustment of the mapped model, in place.

    The mapper's bundle adjustments stop early under fast_ba; this one runs until the cost
    changes by less than final_ba_tolerance: a few iterations that bring the focal length,
    and with it the volume, back towards the truth.
    """
    polished = model.with_name(model.name + "-polished")
    shutil.rmtree(polished, ignore_errors=True)
    polished.mkdir()
    run_colmap("bundle_adjuster", {
        "input_path": model, "output_path": polished,
        "BundleAdjustment.function_tolerance": conf.final_ba_tolerance,
        "BundleAdjustment.refine_focal_length": conf.refine_focal,
        "BundleAdjustment.refine_principal_point": 0,
        "BundleAdjustment.refine_extra_params": conf.refine_extra,
    }, log)
    for f in polished.iterdir():
        f.replace(model / f.name)
    polished.rmdir()


def check_features(db: Path, n_images: int) -> dict:
    st = database_stats(db)
    if st.pairs_verified == 0:
        raise ReconstructionError("no image pair survived geometric verification", path=db,
                                  fix="the frames need more overlap and texture; check the "
                                      "images are of one scene")
    return {"keypoints_per_image": st.keypoints / max(n_images, 1),
            "pairs_matched": st.pairs_matched, "pairs_verified": st.pairs_verified,
            "inlier_matches": st.inlier_matches}
