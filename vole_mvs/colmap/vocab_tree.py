"""Image retrieval by a vocabulary tree built from the capture's own SIFT features.

No tree is installed with Debian's colmap and nothing may be downloaded, so the tree is
built from the descriptors already in the database (`colmap vocab_tree_builder`); the
retriever (`colmap vocab_tree_retriever`) then names, for each frame, the frames most alike
by their visual words. Those pairs are matched like any others: retrieval only chooses
pairs, it verifies nothing.
"""

from __future__ import annotations

import re
import sqlite3
from pathlib import Path

from ..errors import ReconstructionError, ToolError
from .binary import run_colmap
from .database import read_image_ids

DESCRIPTORS_PER_WORD = 10
"""Descriptors of the capture per visual word: k-means places a word from the descriptors
that fall to it, and with one or two each the words are noise. The builder aborts when
asked for more words than there are descriptors."""

BRANCHING = 32
"""Children per node of the tree (COLMAP: 256). With 256 a capture of some 20k descriptors
got 256 words whatever was asked, as each first-level word had too few descriptors to
split again; k-means time also grows with the branching."""

MAX_WORDS = 1000
"""Most visual words: within the BRANCHING² that two levels hold. Asking for all of them
or more made FLANN's clustering about ten times slower (a minute for a capture of 20k
descriptors, at any branching from 16 to 100). A capture of a few hundred frames is told
apart with this many (COLMAP's 32k-word tree is for up to ten thousand images)."""

MAX_DESCRIPTORS = 50_000
"""The tree is built from the descriptors of a random subset of the images of at most
about this many (k-means time grows with them; the subset has the capture's own
features)."""

_QUERY = re.compile(r"^Querying for image (.*) \[(\d+)/(\d+)\]")
_HIT = re.compile(r"^\s+image_id=(\d+), image_name=.*, score=\S+$")


def tree_shape(n_descriptors: int) -> int:
    """Visual words for a tree built from this many descriptors."""
    words = min(MAX_WORDS, n_descriptors // DESCRIPTORS_PER_WORD)
    return min(n_descriptors, max(words, BRANCHING))


def descriptor_counts(db: Path) -> list[int]:
    con = sqlite3.connect(db)
    try:
        return [int(r) for (r,) in con.execute("SELECT rows FROM descriptors")]
    finally:
        con.close()


def build_tree(db: Path, tree: Path, log: Path) -> dict:
    """Build a tree from the descriptors in `db` into `tree`; its shape, for the record."""
    counts = descriptor_counts(db)
    total = sum(counts)
    if total < 2:
        raise ReconstructionError("no SIFT features to build a vocabulary tree from", path=db,
                                  fix="the images need texture for SIFT features")
    per_image = total / max(1, sum(1 for c in counts if c))
    n_images = max(1, min(len(counts), int(MAX_DESCRIPTORS / per_image)))
    used = total if n_images == len(counts) else int(n_images * per_image)
    words = tree_shape(used)
    run_colmap("vocab_tree_builder", {"database_path": db, "vocab_tree_path": tree,
                                      "num_visual_words": words, "branching": BRANCHING,
                                      "max_num_images": n_images}, log)
    return {"descriptors": total, "images_used": n_images, "words": words}


def parse_retrieval(text: str, ids: dict[str, int]) -> dict[int, list[int]]:
    """Query image id -> retrieved image ids, best first, from the retriever's output.

    COLMAP 3.8 prints ``Querying for image NAME [i/n] in 0.024s`` and then one
    ``  image_id=ID, image_name=NAME, score=S`` line per image retrieved. The retrieved
    images are read by id (names may hold commas); the query by name, looked up in `ids`.
    """
    out: dict[int, list[int]] = {}
    query: int | None = None
    for line in text.splitlines():
        m = _QUERY.match(line)
        if m:
            name = m.group(1)
            if name not in ids:
                raise ToolError(f"vocab_tree_retriever queried an unknown image {name!r}",
                                fix="a colmap other than 3.8 may print its results otherwise")
            query = ids[name]
            out[query] = []
            continue
        m = _HIT.match(line)
        if m and query is not None:
            out[query].append(int(m.group(1)))
    return out


def retrieve_pairs(db: Path, tree: Path, neighbors: int, log: Path) -> set[tuple[int, int]]:
    """Image-id pairs (smaller id first): each image with its `neighbors` most alike."""
    ids = read_image_ids(db)
    # the query image itself comes back first: ask for one more
    run_colmap("vocab_tree_retriever", {"database_path": db, "vocab_tree_path": tree,
                                        "num_images": neighbors + 1}, log)
    found = parse_retrieval(log.read_text(errors="replace"), ids)
    if len(found) != len(ids):
        raise ToolError(f"vocab_tree_retriever answered for {len(found)} of {len(ids)} images",
                        log=log, fix="the full output is in this log")
    pairs = set()
    for q, hits in found.items():
        for j in [h for h in hits if h != q][:neighbors]:
            pairs.add((min(q, j), max(q, j)))
    return pairs
