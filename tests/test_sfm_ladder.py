"""Weak registration climbs the SfM ladder; the rung reached is recorded."""

from __future__ import annotations

import json
import sqlite3
from dataclasses import asdict, replace

import pytest

from vole_mvs.colmap.conf import SFM_PRESETS
from vole_mvs.colmap.database import pair_id, read_image_ids
from vole_mvs.colmap.sfm import frame_pairs
from vole_mvs.colmap.vocab_tree import MAX_WORDS, descriptor_counts, parse_retrieval, tree_shape
from vole_mvs.scene import load_scene
from vole_mvs.sfm_ladder import (
    EXHAUSTIVE_MAX_FRAMES,
    MIN_SHARE,
    RELAXED,
    RUNGS,
    run_ladder,
    rung_confs,
)
from vole_mvs.stages import sfm
from vole_mvs.workspace import Workspace

# 320x240 is below the smallest capture the default preset registers fully (conftest): the
# preset registers 9 of its 16 frames
SMALL = dict(shapes=("donut",), frames=16, width=320, height=240, seed=2)
# 10 frames 36° apart at 240x180: the rungs up to more pair partners register 2–5 of them
SPARSE = dict(shapes=("donut",), frames=10, width=240, height=180, seed=2)


def _render(tmp_path_factory, name: str, spec: dict):
    from tools.render_scene import CaptureSpec, render_capture

    base = tmp_path_factory.mktemp(name)
    return load_scene(render_capture(CaptureSpec(layout="native", **spec), base))


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    return _render(tmp_path_factory, "small", SMALL)


def _workspace(path) -> Workspace:
    ws = Workspace(path)
    ws.prepare()
    return ws


def test_rungs_add_up_and_start_at_the_preset():
    conf = SFM_PRESETS["default"]
    confs = rung_confs(conf, 16)
    assert confs[0] == ("preset", conf)
    names = [name for name, _ in confs]
    assert names.index("vocabulary-tree retrieval") < names.index("exhaustive matching")
    last = confs[-1][1]
    assert names[-1] == "relaxed initialisation"
    assert last.matcher == "exhaustive" and last.first_octave == -1
    assert last.max_num_features == 4096 and last.retrieval_neighbors > 0  # still in force
    assert last.init_min_num_inliers == RELAXED["init_min_num_inliers"]
    assert len(rung_confs(SFM_PRESETS["accurate"], 16)) < len(RUNGS)  # no-op rungs skipped


def test_large_captures_skip_exhaustive_matching():
    big = rung_confs(SFM_PRESETS["default"], EXHAUSTIVE_MAX_FRAMES + 1)
    assert "exhaustive matching" not in [name for name, _ in big]
    assert all(c.matcher == "ar_pairs" for _, c in big)  # its change does not carry on
    assert big[-1][0] == "relaxed initialisation"


def test_tree_shape_fits_few_descriptors():
    # the builder aborts when asked for more words than descriptors
    for n in (300, 5785, 100_000, 10_000_000):
        assert tree_shape(n) <= min(n, MAX_WORDS)
    assert tree_shape(5785) > tree_shape(300)


def test_retriever_output_is_read_by_image_id():
    text = ("$ colmap vocab_tree_retriever ...\nIndexing image [1/2] in 0.040s\n"
            "Querying for image a, b.jpg [1/2] in 0.024s\n"
            "  image_id=1, image_name=a, b.jpg, score=0.45\n"
            "  image_id=2, image_name=c [1/2].jpg, score=0.07\n"
            "Querying for image c [1/2].jpg [2/2] in 0.020s\n"
            "  image_id=1, image_name=a, b.jpg, score=0.06\n")
    assert parse_retrieval(text, {"a, b.jpg": 1, "c [1/2].jpg": 2}) == {1: [1, 2], 2: [1]}


def test_weak_registration_escalates(tmp_path_factory, tmp_path):
    scene = _render(tmp_path_factory, "sparse", SPARSE)
    ws = _workspace(tmp_path / "out")
    out, conf, record = run_ladder(sfm.main, scene, ws, SFM_PRESETS["default"],
                                   preset="default")
    tried = record["tried"]
    n = len(scene.frames)
    assert tried[0]["rung"] == "preset" and tried[0]["registered"] < MIN_SHARE * n
    # a rung whose stage gave up (too few images) is recorded and the ladder goes on
    assert all("why" in t for t in tried[:-1]) and "why" not in tried[-1]
    # it stopped at the first rung that registered enough (here the retrieval rung; SIFT on
    # another CPU may shift that by a rung)
    order = [name for name, _ in rung_confs(SFM_PRESETS["default"], n)]
    assert [t["rung"] for t in tried] == order[:len(tried)]
    assert record["rung"] == tried[-1]["rung"] != "preset"
    assert record["registered"] >= MIN_SHARE * n
    assert out.info["images_registered"] == record["registered"]
    assert out.info["conf"] == json.loads(json.dumps(asdict(conf)))
    # the rungs that gave up leave their stage unfinished
    assert [p for p in ws.root.glob("sfm-*") if ws.is_done(p)] == [out.folder]


def test_retrieval_adds_verified_pairs_beyond_the_ar_pairs(small_scene, tmp_path):
    ws = _workspace(tmp_path / "out")
    conf = replace(SFM_PRESETS["default"], retrieval_neighbors=6)
    res = sfm.main(small_scene, ws, conf, preset="default")
    db = res.folder / "database.db"
    tree_log = ws.log("matcher_vocab_tree").read_text()
    assert (res.folder / "vocab_tree.bin").stat().st_size > 0
    # the tree is built from the capture's own descriptors, all of them
    assert f"Loaded a total of {sum(descriptor_counts(db))} descriptors" in tree_log
    retrieved = {tuple(p) for p in json.loads((res.folder / "retrieval.json").read_text())
                 ["pairs"]}
    extra = retrieved - set(frame_pairs(small_scene, conf))
    assert extra
    ids = read_image_ids(db)
    by_pair = {pair_id(ids[res.names[i]], ids[res.names[j]]): (i, j) for i, j in extra}
    con = sqlite3.connect(db)
    try:
        verified = {by_pair[pid] for pid, rows in
                    con.execute("SELECT pair_id, rows FROM two_view_geometries")
                    if pid in by_pair and rows > 0}
    finally:
        con.close()
    assert verified  # matched and verified like the AR pairs, not only listed


def test_relaxed_rung_reaches_the_mapper_and_is_chosen(small_scene, tmp_path):
    ws = _workspace(tmp_path / "out")
    rungs = tuple(r for r in RUNGS if r.name in ("preset", "relaxed initialisation"))
    out, conf, record = run_ladder(sfm.main, small_scene, ws, SFM_PRESETS["default"],
                                   preset="default", rungs=rungs)
    assert [t["rung"] for t in record["tried"]] == ["preset", "relaxed initialisation"]
    assert record["rung"] == "relaxed initialisation"
    assert record["registered"] > record["tried"][0]["registered"]
    argv = ws.log("mapper").read_text().splitlines()[0].split()
    for key, value in RELAXED.items():
        assert argv[argv.index(f"--Mapper.{key}") + 1] == str(value)


def test_full_registration_stays_on_the_first_rung(capture, tmp_path):
    ws = _workspace(tmp_path / "out")
    out, conf, record = run_ladder(sfm.main, load_scene(capture), ws, SFM_PRESETS["default"],
                                   preset="default")
    assert record["rung"] == "preset" and len(record["tried"]) == 1
    assert conf == SFM_PRESETS["default"]
    assert [p.name for p in ws.root.glob("sfm-*")] == [out.folder.name]
    argv = ws.log("mapper").read_text().splitlines()[0]
    assert "init_min_num_inliers" not in argv  # the default leaves COLMAP's own values
