"""Shared fixtures: tiny datasets written by the tests themselves and a tiny trained run.

Each dataset is written once per session (per worker under pytest-xdist) and shared, read-only:

- ``tiny_bop`` (:mod:`support.bop_data`): a BOP test split written by ``BopWriter``, with the ground
  truth it wrote;
- ``tiny_synth`` (:func:`support.tiny.make_tiny_synth`): a ``sempose synth`` dataset;
- ``tiny_run``: ``tiny_synth`` and a run of ``sempose train`` on it (the tiny network, 2 steps).

A test that changes a dataset's files (corrupts a JSON, removes an image, writes a cache into it)
takes ``tiny_bop_copy`` or ``tiny_synth_copy``, its own copy. Every test that took a shared dataset
is checked afterwards to have left its files as they were, so a forgotten copy fails that test
instead of leaking into later ones.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from support.bop_data import TinyDataset, make_dataset
from support.tiny import make_tiny_synth, tiny_train_config


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """``relative path -> (size, mtime_ns)`` of every file under ``root``."""
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@contextlib.contextmanager
def _unchanged(root: Path, what: str) -> Iterator[None]:
    """Fails the test if it changed, added or removed a file under ``root``."""
    before = _snapshot(root)
    yield
    after = _snapshot(root)
    changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    assert not changed, f"the test changed the shared {what}: {changed[:5]}"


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
    """The shared, read-only tiny BOP dataset (tests take ``tiny_bop`` or ``tiny_bop_copy``)."""
    ds = make_dataset(tmp_path_factory.mktemp("tiny_bop") / "tiny")
    _freeze(ds)
    return ds


@pytest.fixture
def tiny_bop(tiny_bop_session: TinyDataset) -> Iterator[TinyDataset]:
    """A 3-object, 2-scene, 3-images-per-scene test split with images, masks, depth and targets,
    shared by every test that only reads it."""
    with _unchanged(tiny_bop_session.root, "tiny_bop (take tiny_bop_copy to change it)"):
        yield tiny_bop_session


@pytest.fixture
def tiny_bop_copy(tiny_bop_session: TinyDataset, tmp_path: Path) -> TinyDataset:
    """The tiny BOP dataset copied into the test's own folder, files and records: free to change."""
    root = tmp_path / "tiny"
    shutil.copytree(tiny_bop_session.root, root)
    records = {k: copy.deepcopy(getattr(tiny_bop_session, k)) for k in ("gt", "camera", "targets")}
    return dataclasses.replace(tiny_bop_session, root=root, **records)


@pytest.fixture(scope="session")
def tiny_synth_session(tmp_path_factory) -> Path:
    """The shared, read-only synthetic dataset (tests take ``tiny_synth`` or ``tiny_synth_copy``)."""
    return make_tiny_synth(tmp_path_factory.mktemp("tiny_synth") / "tiny")


@pytest.fixture
def tiny_synth(tiny_synth_session: Path) -> Iterator[Path]:
    """The root of a ``sempose synth`` dataset: 3 objects, 4 train_pbr and 3 test images of
    160x120, shared by every test that only reads it."""
    with _unchanged(tiny_synth_session, "tiny_synth (take tiny_synth_copy to change it)"):
        yield tiny_synth_session


@pytest.fixture
def tiny_synth_copy(tiny_synth_session: Path, tmp_path: Path) -> Path:
    """The synthetic dataset copied into the test's own folder: free to change."""
    root = tmp_path / "tiny_synth"
    shutil.copytree(tiny_synth_session, root)
    return root


@pytest.fixture(scope="session")
def tiny_run_session(tiny_synth_session: Path, tmp_path_factory) -> tuple[Path, Path]:
    from sempose.cli import main

    base = tmp_path_factory.mktemp("tiny_run")
    out = base / "run"
    (base / "tiny.yaml").write_text(yaml.safe_dump(tiny_train_config(tiny_synth_session)))
    assert main(["train", "--config", str(base / "tiny.yaml"), "--out", str(out), "--no-progress"]) == 0
    return tiny_synth_session, out


@pytest.fixture
def tiny_run(tiny_run_session: tuple[Path, Path]) -> Iterator[tuple[Path, Path]]:
    """``(dataset root, run folder)``: ``tiny_synth`` and the run of ``sempose train`` on it with
    :func:`support.tiny.tiny_train_config` (2 steps, validation on 3 test images at the end;
    labels from the Rust assigner, visible_mbd on the fly). Both are shared: read only."""
    root, out = tiny_run_session
    with _unchanged(root, "tiny_synth (take tiny_synth_copy to change it)"), _unchanged(out, "tiny_run"):
        yield root, out


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Runs the files that hold slow tests first, each file's tests in their order: under
    pytest-xdist the long files start at once and the short ones fill the workers at the end,
    instead of a long file starting last and running alone. (xdist keeps this order only with
    ``--no-loadscope-reorder``, as ``make py-test`` runs it: by default it hands out the files with
    the most tests first.)"""
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)  # stable: file order is kept
