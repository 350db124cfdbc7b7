"""Fast checks of the synthetic-capture renderer (tools/): shapes, truth, layouts, noise."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from tools import layouts
from tools.render_scene import (
    DEV_SUITE,
    CaptureSpec,
    ar_poses,
    build_world,
    degrade_mask,
    main,
    render_capture,
    render_view,
    to_srgb8,
    true_intrinsics,
    true_poses,
)
from tools.shapes import SHAPES, ellipsoid_mesh, load_mesh_shape, make_shape, torus_mesh
from tools.textures import FOOD_TEXTURES, SOURCES, TABLE_TEXTURES, load_photo
from vole_mvs.scene.model import GL_TO_CV

SMALL = dict(frames=6, width=160, height=120)


def _read(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path))


@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> dict[str, Path]:
    """One small two-item capture per layout (out folders), rendered once for the module."""
    out = {}
    for name in layouts.LAYOUTS:
        root = tmp_path_factory.mktemp(name)
        spec = CaptureSpec(shapes=("donut", "apple"), seed=3, layout=name, **SMALL)
        render_capture(spec, root)
        out[name] = root
    return out


# --------------------------------------------------------------------------- shapes


@pytest.mark.parametrize("name", SHAPES)
def test_shape_is_a_closed_food_sized_solid_on_the_table(name):
    m = make_shape(name, seed=1)
    assert m.is_watertight and m.is_winding_consistent
    assert 50 < m.volume * 1e6 < 600
    assert 20_000 <= len(m.faces) <= 60_000
    lo, hi = m.bounds
    assert abs(lo[1]) < 1e-12
    assert abs(lo[0] + hi[0]) < 1e-9 and abs(lo[2] + hi[2]) < 1e-9
    assert 0.05 <= max(m.extents) <= 0.18


def test_shape_volumes_match_closed_forms():
    e = ellipsoid_mesh(0.045, 0.03, 0.036)
    assert e.volume == pytest.approx(4 / 3 * math.pi * 0.045 * 0.03 * 0.036, rel=0.005)
    t = torus_mesh(0.04, 0.017)
    assert t.volume == pytest.approx(2 * math.pi**2 * 0.04 * 0.017**2, rel=0.005)
    for name in ("ellipsoid", "donut"):  # flattened bottoms: cap / Pappus closed forms
        m = make_shape(name, seed=2)
        assert m.volume * 1e6 == pytest.approx(m.metadata["analytic_volume_ml"], rel=0.005)


def test_seed_and_scale_change_proportions():
    a, b = make_shape("apple", seed=0), make_shape("apple", seed=5)
    assert not np.allclose(a.extents, b.extents)
    big = make_shape("apple", seed=0, scale=1.5)
    assert big.volume == pytest.approx(a.volume * 1.5**3, rel=0.01)


def test_load_mesh_shape(tmp_path):
    path = tmp_path / "blob.ply"
    trimesh.creation.icosphere(subdivisions=3, radius=3.0).export(path)
    m = load_mesh_shape(path, 0.08)
    assert max(m.extents) == pytest.approx(0.08)
    assert abs(m.bounds[0][1]) < 1e-12 and m.is_watertight
    spec = CaptureSpec(shapes=(str(path),), frames=2, width=96, height=72, mesh_size_m=0.08)
    render_capture(spec, tmp_path / "cap")
    meta = json.loads((tmp_path / "cap/scene/scene.json").read_text())
    assert meta["items"][0]["shape"] == "blob"
    assert meta["gt_volume_ml"] == pytest.approx(m.volume * 1e6, rel=1e-4)
    with pytest.raises(ValueError, match="unknown shape"):
        CaptureSpec(shapes=("no_such_shape",))


def test_textures_ship_with_skimage():
    for name in set(FOOD_TEXTURES) | set(TABLE_TEXTURES) | set(SOURCES):
        img = load_photo(name)
        assert img.shape == (512, 512, 3) and float(img.std()) > 0.02


# --------------------------------------------------------------------------- rendering


def test_same_seed_same_bytes(tmp_path):
    spec = CaptureSpec(shapes=("donut",), seed=11, mask_error_px=2, motion_blur_frac=0.5,
                       **SMALL)
    a = render_capture(spec, tmp_path / "a")
    b = render_capture(spec, tmp_path / "b")
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert (tmp_path / "a/gt/gt.json").read_bytes() == (tmp_path / "b/gt/gt.json").read_bytes()
    c = render_capture(CaptureSpec(shapes=("donut",), seed=12, **SMALL), tmp_path / "c")
    assert (a / "images/frame_0000.jpg").read_bytes() != (c / "images/frame_0000.jpg").read_bytes()
    video = CaptureSpec(shapes=("donut",), seed=11, layout="stray", frames=4, width=160,
                        height=120)
    v1 = render_capture(video, tmp_path / "v1") / "rgb.mp4"
    v2 = render_capture(video, tmp_path / "v2") / "rgb.mp4"
    assert v1.read_bytes() == v2.read_bytes()


def _silhouette(mesh: trimesh.Trimesh, c2w: np.ndarray, k: np.ndarray, w: int, h: int):
    """Union of the projected triangles at the pixel centres (COLMAP: centre at +0.5).

    cv2 fills every pixel an edge touches; drawing at 15x and reading the sub-pixel under
    each centre ((j + 0.5) * 15 - 0.5 = 15 j + 7) shrinks that bias to 1/30 px.
    """
    s = 15
    w2c = np.linalg.inv(c2w)
    pc = mesh.vertices @ w2c[:3, :3].T + w2c[:3, 3]
    uv = pc[:, :2] / pc[:, 2:3] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
    pts = np.round((uv[mesh.faces] * s - 0.5) * 16).astype(np.int32)
    big = np.zeros((h * s, w * s), np.uint8)
    for tri in pts:  # one at a time: fillPoly's even-odd rule would cancel overlaps
        cv2.fillConvexPoly(big, tri, 1, lineType=cv2.LINE_8, shift=4)
    return big[s // 2::s, s // 2::s].astype(bool)


def test_masks_agree_with_projected_truth(tmp_path):
    spec = CaptureSpec(shapes=("concave",), seed=4, frames=5, width=240, height=180)
    scene = render_capture(spec, tmp_path)
    gt = json.loads((tmp_path / "gt/gt.json").read_text())
    mesh = trimesh.load(tmp_path / "gt/mesh_1.ply", process=False)
    i = gt["intrinsics"]
    k = np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1]])
    for fr in gt["frames"]:
        mask = _read(scene / fr["mask"]) > 127
        sil = _silhouette(mesh, np.array(fr["c2w"]), k, spec.width, spec.height)
        iou = (mask & sil).sum() / (mask | sil).sum()
        assert iou > 0.98, iou
        ys, xs = np.nonzero(mask)
        ys2, xs2 = np.nonzero(sil)
        # a half-pixel convention slip would show up as a 0.5 px shift here
        assert abs(xs.mean() - xs2.mean()) < 0.15 and abs(ys.mean() - ys2.mean()) < 0.15
    assert gt["gt_volume_ml"] == pytest.approx(mesh.volume * 1e6, rel=1e-6)


def test_truth_is_outside_the_scene(captures):
    for root in captures.values():
        scene, gt = root / "scene", root / "gt"
        names = {p.name for p in scene.rglob("*")}
        assert not names & {"gt.json", "mesh.ply", "mesh_1.ply"}
        assert (gt / "gt.json").is_file() and (gt / "mesh_1.ply").is_file()
        meta = json.loads((scene / "scene.json").read_text())
        assert meta["gt_volume_ml"] == pytest.approx(sum(i["gt_volume_ml"] for i in meta["items"]),
                                                     abs=1e-3)
        total = trimesh.load(gt / "mesh.ply", process=False)
        assert total.volume * 1e6 == pytest.approx(meta["gt_volume_ml"], rel=1e-5)


def test_mask_labels_for_several_items(captures):
    scene = captures["transforms"] / "scene"
    meta = json.loads((scene / "scene.json").read_text())
    values = sorted(i["mask_value"] for i in meta["items"])
    assert len(set(values)) == 2 and min(values) > 127
    seen = set()
    for p in sorted((scene / "masks").glob("*.png")):
        m = _read(p)
        assert m.dtype == np.uint8 and m.shape == (120, 160)
        seen |= set(np.unique(m).tolist())
    assert seen == {0, *values}


def _gt(root: Path) -> dict:
    return json.loads((root / "gt/gt.json").read_text())


def _ar(root: Path) -> list[np.ndarray]:
    return [np.array(f["c2w_ar"]) for f in _gt(root)["frames"]]


def test_native_layout(captures):
    root = captures["native"]
    scene = root / "scene"
    lines = [ln.split() for ln in (scene / "locations.txt").read_text().splitlines()
             if ln and not ln.startswith("#")]
    assert len(lines) == 6
    for (name, *xyz), c2w in zip(lines, _ar(root), strict=True):
        assert (scene / "images" / name).is_file()
        assert (scene / "masks" / (Path(name).stem + ".png")).is_file()
        assert np.allclose([float(v) for v in xyz], c2w[:3, 3], atol=1e-8)
    intr = [ln for ln in (scene / "intrinsics.txt").read_text().splitlines()
            if not ln.startswith("#")]
    fx, fy, cx, cy = (float(v) for v in intr[0].split())
    assert fx == pytest.approx(_gt(root)["ar_intrinsics"]["fx"])


def test_transforms_layout(captures):
    root = captures["transforms"]
    doc = json.loads((root / "scene/transforms.json").read_text())
    assert doc["camera_model"] == "PINHOLE" and (doc["w"], doc["h"]) == (160, 120)
    for key in ("fl_x", "fl_y", "cx", "cy"):
        assert isinstance(doc[key], float)
    for fr, c2w in zip(doc["frames"], _ar(root), strict=True):
        assert (root / "scene" / fr["file_path"]).is_file()
        assert (root / "scene" / fr["mask_path"]).is_file()
        assert np.allclose(np.array(fr["transform_matrix"]) @ GL_TO_CV, c2w)


def test_polycam_layout(captures):
    root = captures["polycam"]
    cams = sorted((root / "scene/keyframes/cameras").glob("*.json"), key=lambda p: int(p.stem))
    stamps = [int(p.stem) for p in cams]
    assert len(cams) == 6 and stamps == sorted(set(stamps))
    for p, c2w in zip(cams, _ar(root), strict=True):
        cam = json.loads(p.read_text())
        m = np.array([[cam[f"t_{r}{c}"] for c in range(4)] for r in range(3)])
        assert np.allclose(m @ GL_TO_CV[:, :], c2w[:3])
        assert {"fx", "fy", "cx", "cy", "width", "height", "blur_score"} <= set(cam)
        assert (root / "scene/keyframes/images" / f"{p.stem}.jpg").is_file()
        assert (root / "scene/masks" / f"{p.stem}.png").is_file()


def test_record3d_layout(captures):
    root = captures["record3d"]
    meta = json.loads((root / "scene/metadata.json").read_text())
    k = np.array(meta["K"]).reshape(3, 3).T  # column-major
    assert k[0, 0] == pytest.approx(_gt(root)["ar_intrinsics"]["fx"]) and k[2, 2] == 1
    assert (meta["w"], meta["h"], meta["fps"]) == (160, 120, 30)
    for n, (pose, c2w) in enumerate(zip(meta["poses"], _ar(root), strict=True)):
        r = Rotation.from_quat(pose[:4]).as_matrix()  # x, y, z, w
        assert np.allclose(r, (c2w @ GL_TO_CV)[:3, :3], atol=1e-9)
        assert np.allclose(pose[4:], c2w[:3, 3])
        assert (root / f"scene/rgb/{n}.jpg").is_file()
        assert (root / f"scene/masks/{n}.png").is_file()


def test_stray_layout(captures):
    import av

    root = captures["stray"]
    scene = root / "scene"
    text = (scene / "odometry.csv").read_text().splitlines()
    assert text[0] == "timestamp, frame, x, y, z, qx, qy, qz, qw"
    rows = list(csv.reader(text[1:], skipinitialspace=True))
    assert [int(r[1]) for r in rows] == list(range(6))
    for r, c2w in zip(rows, _ar(root), strict=True):
        v = [float(x) for x in r]
        assert np.allclose(v[2:5], c2w[:3, 3], atol=1e-8)
        rot = Rotation.from_quat(v[5:9]).as_matrix()  # Stray Scanner: OpenCV camera axes
        assert np.allclose(rot, c2w[:3, :3], atol=1e-7)
    k = np.array(list(csv.reader((scene / "camera_matrix.csv").read_text().splitlines())), float)
    assert k.shape == (3, 3) and k[2, 2] == 1
    with av.open(str(scene / "rgb.mp4")) as c:
        stream = c.streams.video[0]
        assert stream.codec_context.name == "h264"
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) == 6 and frames[0].shape == (120, 160, 3)
    first = _read(next(iter(scene.glob("masks/frame_00000.png"))))
    assert first.shape == (120, 160)


def test_mtf_layout(captures):
    root = captures["mtf"]
    scene = root / "scene"
    originals = sorted((scene / "Original").glob("frame_*_original.jpg"))
    assert [p.name for p in originals][0] == "frame_0001_original.jpg" and len(originals) == 6
    for p in originals:
        mask = _read(scene / "Mask" / f"{p.stem}_segmented_mask.jpg")
        assert mask.ndim == 2 and mask.max() > 200
    files = {p.name for p in scene.rglob("*")}
    assert not files & {"transforms.json", "locations.txt", "intrinsics.txt", "metadata.json"}
    assert json.loads((scene / "scene.json").read_text())["checkerboard"]["square_mm"] == 12


def test_checkerboard_is_where_the_truth_says(tmp_path):
    spec = CaptureSpec(shapes=("apple",), seed=5, checkerboard_mm=12, image_noise=0, frames=40,
                       width=640, height=480)
    world = build_world(spec)
    k = true_intrinsics(spec)
    poses = true_poses(spec, world)
    corners = world.board.inner_corners(world.table_y)
    best, best_uv = None, None
    for i, c2w in enumerate(poses):  # the frame that sees the board most squarely
        w2c = np.linalg.inv(c2w)
        pc = corners @ w2c[:3, :3].T + w2c[:3, 3]
        uv = pc[:, :2] / pc[:, 2:3] * [k[0, 0], k[1, 1]] + k[:2, 2]
        if (uv.min() > 20) and (uv[:, 0].max() < 620) and (uv[:, 1].max() < 460):
            area = cv2.contourArea(cv2.convexHull(uv.astype(np.float32)))
            if best is None or area > best[0]:
                best, best_uv = (area, i), uv
    assert best is not None, "board never fully in view"
    rgb, _, _ = render_view(world, poses[best[1]], k, spec.width, spec.height)
    grey = cv2.cvtColor(to_srgb8(rgb), cv2.COLOR_RGB2GRAY)
    ok, found = cv2.findChessboardCornersSB(grey, (8, 6))
    assert ok
    found = found.reshape(-1, 2) + 0.5  # cv2 pixel centres are integers
    d = np.linalg.norm(found[:, None] - best_uv[None], axis=2).min(1)
    assert d.max() < 1.0, d.max()


def test_ar_noise_magnitudes():
    spec = CaptureSpec(shapes=("apple",), seed=9, frames=400)
    world = build_world(spec)
    k = true_intrinsics(spec)
    poses = true_poses(spec, world)
    for scale in (1.0, 2.5):
        ar, k_ar = ar_poses(CaptureSpec(shapes=("apple",), seed=9, frames=400, ar_noise=scale),
                            poses, k)
        err = ar[:, :3, 3] - poses[:, :3, 3]
        # second differences cancel the smooth drift and leave 1.5x the white noise variance
        hp = err[1:-1] - (err[:-2] + err[2:]) / 2
        rms = math.sqrt((hp**2).sum(1).mean() / 1.5)
        assert rms == pytest.approx(0.003 * scale, rel=0.15)
        end = np.linalg.norm(err[-20:].mean(0))
        assert 0.007 * scale < end < 0.013 * scale
        ang = [np.degrees(np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ p[:3, :3]).as_rotvec()))
               for a, p in zip(ar, poses, strict=True)]
        assert math.sqrt(np.mean(np.square(ang))) == pytest.approx(0.3 * scale, rel=0.15)
        f_err = abs(k_ar[0, 0] / k[0, 0] - 1)
        assert 0.007 * scale <= f_err <= 0.013 * scale
        assert k_ar[0, 2] == k[0, 2]
    exact, k0 = ar_poses(CaptureSpec(shapes=("apple",), seed=9, frames=400, ar_noise=0), poses, k)
    assert np.allclose(exact, poses) and np.allclose(k0, k)


def test_orbit_circles_the_food():
    spec = CaptureSpec(shapes=("donut",), seed=2, frames=40)
    world = build_world(spec)
    poses = true_poses(spec, world)
    rel = poses[:, :3, 3] - world.centre
    az = np.unwrap(np.arctan2(rel[:, 2], rel[:, 0]))
    assert abs(az[-1] - az[0]) == pytest.approx(2 * np.pi * 39 / 40, rel=0.05)
    elev = np.degrees(np.arctan2(rel[:, 1], np.linalg.norm(rel[:, [0, 2]], axis=1)))
    assert 20 < elev.min() and elev.max() < 52
    assert np.all(poses[:, 1, 3] > world.table_y + 0.05)
    # the optical axis points at the food
    fwd = poses[:, :3, 2]
    to_food = world.centre - poses[:, :3, 3]
    cosang = (fwd * to_food).sum(1) / np.linalg.norm(to_food, axis=1)
    assert cosang.min() > math.cos(math.radians(12))


def test_degraded_masks_stay_near_the_boundary():
    circle = np.zeros((120, 160), np.uint8)
    cv2.circle(circle, (80, 60), 30, 1, -1)
    lab = circle.astype(np.int64)
    rng = np.random.default_rng(0)
    out = degrade_mask(lab, 3.0, rng)
    changed = out != lab
    assert changed.sum() > 50
    dist = cv2.distanceTransform((lab == 0).astype(np.uint8), cv2.DIST_L2, 5) + \
        cv2.distanceTransform((lab == 1).astype(np.uint8), cv2.DIST_L2, 5)
    assert dist[changed].max() <= 3 * 3.0 + 1
    assert np.array_equal(degrade_mask(lab, 0, rng), lab)


def test_cli_and_presets(tmp_path, capsys):
    assert main(["--shape", "apple", "--frames", "2", "--size", "96x72", "--layout", "native",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert Path(out[0]) == tmp_path / "scene" and out[1].startswith("gt_volume_ml ")
    assert (tmp_path / "scene/locations.txt").is_file()
    need = {"ellipsoid", "donut", "loaf", "banana", "concave", "lowtex", "masks_degraded",
            "ar_noisy", "two_items", "demo"}
    assert need <= set(DEV_SUITE)
    seeds = [s.seed for s in DEV_SUITE.values()]
    assert len(set(seeds)) == len(seeds)
    for name, s in DEV_SUITE.items():
        if name != "demo":
            assert (s.frames, s.width, s.height) == (80, 960, 720)
    assert DEV_SUITE["lowtex"].contrast == 0.15 and DEV_SUITE["ar_noisy"].ar_noise == 2.5
    assert DEV_SUITE["masks_degraded"].mask_error_px == 3
    assert len(DEV_SUITE["two_items"].shapes) == 2
