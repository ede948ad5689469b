"""Shared fixtures: tiny BOP datasets written by the tests themselves (:mod:`support.bop_data`).

``tiny_bop`` is written once per session and shared, read-only: a test that changes its files
(corrupts a JSON, removes an image, renames an object) takes ``tiny_bop_copy``, its own copy.
Every test that took ``tiny_bop`` is checked afterwards to have left the files as they were, so
a forgotten copy fails that test instead of leaking into later ones.
"""

from __future__ import annotations

import copy
import dataclasses
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from support.bop_data import TinyDataset, make_dataset


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """``relative path -> (size, mtime_ns)`` of every file under ``root``."""
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _freeze(ds: TinyDataset) -> None:
    """Makes the arrays of the shared dataset (images, masks, GT poses) read-only."""
    for recs in ds.gt.values():
        for rec in recs:
            for a in rec.values():
                if isinstance(a, np.ndarray):
                    a.setflags(write=False)
    for images in (ds.rgb, ds.depth):
        for a in images.values():
            a.setflags(write=False)
    for masks in (ds.masks, ds.masks_visib):
        for ms in masks.values():
            for m in ms:
                m.setflags(write=False)


@pytest.fixture(scope="session")
def tiny_bop_session(tmp_path_factory) -> TinyDataset:
    """The shared, read-only tiny dataset (use ``tiny_bop`` or ``tiny_bop_copy`` in tests)."""
    ds = make_dataset(tmp_path_factory.mktemp("tiny_bop") / "tiny")
    _freeze(ds)
    return ds


@pytest.fixture
def tiny_bop(tiny_bop_session: TinyDataset) -> Iterator[TinyDataset]:
    """A 3-object, 2-scene, 3-images-per-scene test split with images, masks, depth and targets,
    shared by every test that only reads it."""
    before = _snapshot(tiny_bop_session.root)
    yield tiny_bop_session
    after = _snapshot(tiny_bop_session.root)
    changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    assert not changed, f"the test changed the shared tiny_bop (take tiny_bop_copy): {changed[:5]}"


@pytest.fixture
def tiny_bop_copy(tiny_bop_session: TinyDataset, tmp_path: Path) -> TinyDataset:
    """The tiny dataset copied into the test's own folder, files and records: free to change."""
    root = tmp_path / "tiny"
    shutil.copytree(tiny_bop_session.root, root)
    records = {k: copy.deepcopy(getattr(tiny_bop_session, k)) for k in ("gt", "camera", "targets")}
    return dataclasses.replace(tiny_bop_session, root=root, **records)
