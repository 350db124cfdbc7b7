"""Frame selection on frames made of known near-duplicates, distinct and blurred images."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from vole_mvs.errors import InputError
from vole_mvs.frames import select_frames
from vole_mvs.scene.model import Frame, Scene

W, H = 160, 120


def texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (H // 8, W // 8, 3), dtype=np.uint8)
    img = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC)
    fine = rng.integers(-40, 40, (H, W, 3))
    return np.clip(img.astype(int) + fine, 0, 255).astype(np.uint8)


def scene_of(tmp_path: Path, images: list[np.ndarray]) -> Scene:
    d = tmp_path / "images"
    d.mkdir(exist_ok=True)
    frames = []
    for k, img in enumerate(images):
        p = d / f"f_{k:03d}.png"
        cv2.imwrite(str(p), img)
        frames.append(Frame(name=p.name, image_path=p, center=np.array([0.01 * k, 0, 0])))
    return Scene(root=tmp_path, format="native", frames=frames, name="t")


def near_duplicate(img: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(1000 + seed)
    return np.clip(img.astype(int) + rng.integers(-4, 5, img.shape), 0, 255).astype(np.uint8)


def test_every_keeps_every_kth(tmp_path):
    # no image is opened when no rule needs pixels
    frames = [Frame(name=f"{k}.jpg", image_path=tmp_path / f"{k}.jpg", center=np.zeros(3))
              for k in range(20)]
    s = Scene(tmp_path, "native", frames, "t")
    sub, rep = select_frames(s, every=3, min_frames=7)
    assert rep.kept == [0, 3, 6, 9, 12, 15, 18]
    assert [f.name for f in sub.frames] == ["0.jpg", "3.jpg", "6.jpg", "9.jpg", "12.jpg",
                                            "15.jpg", "18.jpg"]
    assert (rep.total, rep.dropped_every, rep.dropped_blur, rep.dropped_hamming) == (20, 13, 0, 0)
    assert rep.summary() == "kept 7 of 20 frames (every 3: -13)"


def test_hamming_drops_near_duplicates(tmp_path):
    # 5 distinct views, each held for 3 frames (a phone pausing)
    images = [near_duplicate(texture(v), 3 * v + r) for v in range(5) for r in range(3)]
    s = scene_of(tmp_path, images)
    sub, rep = select_frames(s, hamming=10, min_frames=5)
    assert rep.kept == [0, 3, 6, 9, 12]
    assert rep.dropped_hamming == 10
    assert [f.name for f in sub.frames] == [f"f_{k:03d}.png" for k in (0, 3, 6, 9, 12)]
    # disabled: everything stays
    _, rep0 = select_frames(s, hamming=0, min_frames=5)
    assert rep0.kept == list(range(15))


def test_hamming_compares_with_last_kept(tmp_path):
    # a slow drift: each frame is a little further from frame 0; the reference only
    # moves when a frame is kept, so drift is caught instead of being absorbed.
    base = texture(7)
    images = []
    for k in range(10):
        shift = 3 * k
        images.append(np.roll(base, shift, axis=1))
    s = scene_of(tmp_path, images)
    _, rep = select_frames(s, hamming=12, min_frames=1)
    assert rep.kept[0] == 0 and 1 < len(rep.kept) < 10
    assert rep.kept == sorted(rep.kept)


def test_blur_drops_blurred_copies(tmp_path):
    images = [texture(v) for v in range(12)]
    blurred = {2, 5, 9}
    for k in blurred:
        images[k] = cv2.GaussianBlur(images[k], (0, 0), 3)
    s = scene_of(tmp_path, images)
    sub, rep = select_frames(s, blur_threshold=0.35)
    assert rep.kept == [k for k in range(12) if k not in blurred]
    assert rep.dropped_blur == 3
    assert rep.median_sharpness and all(rep.sharpness[k] < 0.35 * rep.median_sharpness
                                        for k in blurred)
    assert len(sub.frames) == 9


def test_rules_combine_in_order(tmp_path):
    # 6 views held for 4 frames each; the first frame of view 2 is blurred.
    images = [near_duplicate(texture(v), 4 * v + r) for v in range(6) for r in range(4)]
    images[8] = cv2.GaussianBlur(images[8], (0, 0), 3)
    s = scene_of(tmp_path, images)
    _, rep = select_frames(s, every=2, blur_threshold=0.35, hamming=10, min_frames=1)
    assert rep.dropped_every == 12
    assert rep.dropped_blur == 1
    # Blur goes first: had the blurred frame 8 become the hash reference, its sharp twin
    # 10 would have been dropped as a duplicate and view 2 lost altogether.
    assert rep.kept == [0, 4, 10, 12, 16, 20]
    assert rep.dropped_hamming == 5
    d = rep.as_dict()
    assert d["kept"] == rep.kept and "8" in d["sharpness"]


def test_too_few_left_names_the_setting(tmp_path):
    images = [near_duplicate(texture(0), r) for r in range(10)]
    s = scene_of(tmp_path, images)
    with pytest.raises(InputError) as e:
        select_frames(s, hamming=10)
    assert "leaves 1 frames, fewer than the minimum 8" in e.value.message
    assert "--hamming" in e.value.fix
    assert e.value.path == tmp_path

    with pytest.raises(InputError) as e:
        select_frames(s, every=4)
    assert "--frame-skip" in e.value.fix


def test_all_blank_is_reported(tmp_path):
    s = scene_of(tmp_path, [np.full((H, W, 3), 128, np.uint8)] * 9)
    with pytest.raises(InputError, match="every frame is blurred or blank"):
        select_frames(s, blur_threshold=0.35)


def test_threshold_above_everything(tmp_path):
    s = scene_of(tmp_path, [texture(v) for v in range(9)])
    with pytest.raises(InputError) as e:
        select_frames(s, blur_threshold=5.0)
    assert "every frame is blurred below 5.0" in e.value.message
    assert "--blur-threshold" in e.value.fix


def test_undecodable_frame(tmp_path):
    s = scene_of(tmp_path, [texture(v) for v in range(9)])
    s.frames[4].image_path.write_bytes(b"junk")
    with pytest.raises(InputError, match="f_004.png: image of frame f_004.png cannot be decoded"):
        select_frames(s, blur_threshold=0.35)


def test_bad_settings(tmp_path):
    s = scene_of(tmp_path, [texture(0)])
    with pytest.raises(InputError, match="every must be 1 or more"):
        select_frames(s, every=0)
    with pytest.raises(InputError, match="hamming must be 0 or more"):
        select_frames(s, hamming=-1)
