"""Descriptor matching by matrix products, checked against COLMAP 3.8's own CPU matcher on
the same database, and the pairs chosen from the AR poses."""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from vole_mvs.colmap import sfm
from vole_mvs.colmap.conf import SfmConf
from vole_mvs.colmap.matching import match_descriptors, match_pairs
from vole_mvs.geometry import view_angles
from vole_mvs.scene.load import load_scene
from vole_mvs.scene.model import Frame, Scene


def _sift_like(rng, n: int) -> np.ndarray:
    """uint8 rows of length ~512, as COLMAP stores SIFT descriptors."""
    d = np.abs(rng.normal(size=(n, 128)))
    return np.clip(d / np.linalg.norm(d, axis=1, keepdims=True) * 512, 0, 255).astype(np.uint8)


def test_planted_correspondences_are_found_and_ambiguous_ones_rejected():
    rng = np.random.default_rng(7)
    a = _sift_like(rng, 300)
    perm = rng.permutation(300)
    noisy = a[perm].astype(float) + rng.normal(0, 4, (300, 128))
    b = np.clip(noisy, 0, 255).astype(np.uint8)
    m = match_descriptors(a, b)
    # b[k] is a noisy copy of a[perm[k]]: every match must say so, and nearly all are found
    assert np.all(perm[m[:, 1]] == m[:, 0])
    assert len(m) >= 290
    # a row of b duplicated exactly: its best and second best are equal, the ratio test drops it
    b2 = np.vstack([b, b[:1]])
    m2 = match_descriptors(a, b2)
    assert perm[0] not in set(m2[:, 0].tolist())


def test_cross_check_keeps_only_mutual_best():
    rng = np.random.default_rng(8)
    a = _sift_like(rng, 50)
    b = np.vstack([a[:1], _sift_like(rng, 49)])
    one_way = match_descriptors(a, b, cross_check=False, max_ratio=1.0, max_distance=np.pi)
    mutual = match_descriptors(a, b, max_ratio=1.0, max_distance=np.pi)
    assert len(one_way) == 50  # without the rules every row of a takes some row of b
    assert set(map(tuple, mutual.tolist())) <= set(map(tuple, one_way.tolist()))
    assert [0, 0] in mutual.tolist() and len(mutual) < 50


def _read_matches(db: Path) -> dict[int, set[tuple[int, int]]]:
    con = sqlite3.connect(db)
    try:
        rows = con.execute("SELECT pair_id, rows, data FROM matches").fetchall()
    finally:
        con.close()
    return {pid: set(map(tuple, np.frombuffer(d, np.uint32).reshape(r, 2).tolist()))
            if r else set() for pid, r, d in rows}


@pytest.fixture(scope="module")
def extracted(capture, tmp_path_factory):
    """The test capture's SIFT features in a fresh database (real colmap)."""
    work = tmp_path_factory.mktemp("match")
    scene = load_scene(capture, work_dir=work / "input")
    images = sfm.image_set(scene)
    db = work / "features.db"
    sfm.prepare_database(scene, images, db)
    sfm.extract_features(db, images, SfmConf(), work / "extract.log")
    return scene, images, db, work


def test_same_matches_as_colmaps_own_matcher(extracted, tmp_path):
    scene, images, db, _ = extracted
    conf = SfmConf()
    ours_db, colmap_db = tmp_path / "ours.db", tmp_path / "colmap.db"
    shutil.copy(db, ours_db)
    shutil.copy(db, colmap_db)
    secs = sfm.match_features(colmap_db, images, scene, replace(conf, match_backend="colmap"),
                              tmp_path, tmp_path / "colmap.log")
    assert set(secs) == {"match"}
    ids = sfm.read_image_ids(ours_db)
    pairs = [(ids[images.names[i]], ids[images.names[j]]) for i, j in sfm.frame_pairs(scene, conf)]
    assert match_pairs(ours_db, pairs) == len(pairs)
    theirs, ours = _read_matches(colmap_db), _read_matches(ours_db)
    assert set(ours) == set(theirs)
    same = sum(len(ours[p] & theirs[p]) for p in ours)
    total = sum(max(len(ours[p]), len(theirs[p])) for p in ours)
    assert total > 50 * len(pairs)
    # COLMAP's nearest-neighbour search is approximate: ~1 % of its matches differ
    assert same / total >= 0.98, f"{same} of {total} matches agree"


def _matches_blob(con) -> bytes:
    return b"".join(d or b"" for (d,) in con.execute("SELECT data FROM matches ORDER BY pair_id"))


def test_colmap_only_verifies_the_matches_we_wrote(extracted, tmp_path):
    scene, images, db, _ = extracted
    work_db = tmp_path / "d.db"
    shutil.copy(db, work_db)
    secs = sfm.match_features(work_db, images, scene, SfmConf(), tmp_path, tmp_path / "m.log")
    assert set(secs) == {"match", "verify"}
    con = sqlite3.connect(work_db)
    try:
        blob = _matches_blob(con)
        n_pairs = con.execute("SELECT COUNT(*) FROM matches").fetchone()[0]
        geo = con.execute("SELECT COUNT(*), SUM(rows) FROM two_view_geometries").fetchone()
    finally:
        con.close()
    assert n_pairs == len(sfm.frame_pairs(scene, SfmConf()))
    assert geo[0] == n_pairs and geo[1] > 0  # every pair verified, inliers found
    # a second call finds every pair matched and leaves the matches as they were
    assert match_pairs(work_db, [(1, 2)]) == 0
    con = sqlite3.connect(work_db)
    try:
        again = _matches_blob(con)
    finally:
        con.close()
    assert hashlib.sha256(again).digest() == hashlib.sha256(blob).digest()


def _orbit(n: int) -> Scene:
    """n AR camera centres on a 0.3 m circle, 0.2 m above the food at the origin."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    centers = np.stack([0.3 * np.cos(t), np.full(n, 0.2), 0.3 * np.sin(t)], 1)
    frames = [Frame(f"f{i:03d}", Path(f"/nonexistent/f{i:03d}.jpg"), c)
              for i, c in enumerate(centers)]
    return Scene(Path("/nonexistent"), "native", frames)


def test_pairs_include_a_wide_partner_for_the_mappers_start():
    scene = _orbit(80)
    conf = SfmConf()
    pairs = sfm.select_pairs(scene, conf)
    centers, target = sfm._view_geometry(scene)
    ang = view_angles(centers, target)
    wide = conf.pair_wide_angles_deg[-1]
    # every view has a partner near the widest angle asked for, well past the mapper's 16°
    for i in range(80):
        partners = [b if a == i else a for a, b in pairs if i in (a, b)]
        assert abs(max(ang[i, partners]) - wide) <= 0.25 * wide
    # the nearest partners alone stay well short of it on this orbit
    narrow = sfm.select_pairs(scene, replace(conf, pair_wide_angles_deg=()))
    assert max(ang[i, j] for i, j in narrow) < 0.75 * wide
    assert len(pairs) < 6 * 80


def test_sequential_pairs_match_colmaps_rule():
    pairs = sfm.sequential_pairs(40, 10)
    assert (0, 10) in pairs and (0, 11) not in pairs
    assert (0, 16) in pairs and (0, 32) in pairs  # quadratic overlap: 2**k ahead
    assert all(0 <= a < b < 40 for a, b in pairs)
