"""The one output policy of every command that writes files (docs/design.md, Conventions).

- **Inputs are never replaced**: an output that is an input file, or lies inside an input
  folder, is refused (:func:`check_not_input`), ``--overwrite`` or not.
- **Output files** (``export --out``, ``targets --out``, ``viz-labels --out``): an existing file
  is refused unless ``--overwrite`` (:func:`check_output_file`).
- **Output folders** (:func:`claim`): a folder is *ours* when it holds the manifest
  :data:`MANIFEST` that a sempose command wrote there, listing every file and folder that
  command created or rewrote. A non-empty folder is refused unless ``--overwrite`` (or, for
  commands that continue their own work, ``reuse=True``: ``train --resume``, ``demo``), and
  ``--overwrite`` deletes only what the manifest lists: user files stay, in the folder and in
  the command's sub-folders. Where the folder is not ours, an entry the command writes
  (``names``) that exists already is refused even with ``--overwrite``: it is somebody's data.
- **No symlink is written through**: an output folder holding a symlink is refused (the
  command's writes would land outside it), and deletion never follows one.
- **One writer at a time**: :func:`claim` holds an exclusive ``flock`` on :data:`LOCK` in the
  folder for the whole command, so a second command into the same folder is refused while the
  first runs.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from sempose import atomic
from sempose.errors import InvalidInputError

#: The manifest of an output folder: ``{"command": ..., "files": [...], "dirs": [...]}``, paths
#: relative to the folder.
MANIFEST = ".sempose-outputs.json"
#: The lock file of an output folder (held while a command writes there).
LOCK = ".sempose.lock"
_OWN = (MANIFEST, LOCK)

__all__ = ["LOCK", "MANIFEST", "Claim", "check_not_input", "check_output_file", "claim", "read_manifest"]


def _resolved(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.abspath(path)).resolve(strict=False)


def check_not_input(
    out: str | os.PathLike[str],
    inputs: Iterable[tuple[str, str | os.PathLike[str] | None]],
    what: str = "--out",
) -> None:
    """Refuses ``out`` when it is one of the ``inputs`` (``(argument, path)`` pairs; ``None``
    paths skipped) or lies inside an input folder: writing there would replace the input."""
    o = _resolved(out)
    for arg, path in inputs:
        if path is None:
            continue
        p = _resolved(path)
        if o == p or (os.path.exists(out) and os.path.exists(path) and os.path.samefile(out, path)):
            raise InvalidInputError(f"{what} {out}: is the input {arg} {path}; choose another path")
        if p in o.parents and p.is_dir():
            raise InvalidInputError(
                f"{what} {out}: lies inside the input {arg} {path}; sempose never writes into its inputs"
            )


def check_output_file(
    out: str | os.PathLike[str],
    overwrite: bool,
    inputs: Iterable[tuple[str, str | os.PathLike[str] | None]] = (),
    what: str = "--out",
) -> Path:
    """Checks a file to write: not an input (:func:`check_not_input`), not a folder, not a
    symlink, and not an existing file unless ``overwrite``. Returns it as a Path."""
    path = Path(out)
    check_not_input(path, inputs, what)
    if path.is_symlink():
        raise InvalidInputError(f"{what} {path}: is a symlink; sempose does not write through symlinks")
    if path.is_dir():
        raise InvalidInputError(f"{what} {path}: is a folder, expected a file path")
    if path.exists() and not overwrite:
        raise InvalidInputError(
            f"{what} {path}: exists; pass --overwrite to replace it, or choose another path"
        )
    return path


def read_manifest(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The manifest of ``folder`` (see :data:`MANIFEST`), or ``None`` when there is none or it
    cannot be read (then the folder is not ours)."""
    path = Path(folder) / MANIFEST
    if path.is_symlink() or not path.is_file():
        return None
    try:
        data = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or not isinstance(data.get("files"), list):
        return None
    return data


def _stat_key(st: os.stat_result) -> tuple[int, int, int, int]:
    return (st.st_dev, st.st_ino, st.st_mtime_ns, st.st_size)


def _walk(root: Path) -> tuple[dict[str, tuple[int, int, int, int]], set[str], list[str]]:
    """(files -> stat key, folders, symlinks) under ``root``, relative, never following links."""
    files: dict[str, tuple[int, int, int, int]] = {}
    dirs: set[str] = set()
    links: list[str] = []
    for base, dnames, fnames in os.walk(root, followlinks=False):
        rel = os.path.relpath(base, root)
        for name in list(dnames) + fnames:
            full = os.path.join(base, name)
            r = os.path.normpath(os.path.join(rel, name))
            st = os.lstat(full)
            if os.path.islink(full):
                links.append(r)
            elif name in dnames:
                dirs.add(r)
            elif r not in _OWN:
                files[r] = _stat_key(st)
    return files, dirs, sorted(links)


def _inside(root: Path, rel: str) -> Path | None:
    """``root / rel`` when ``rel`` is a relative path that stays inside ``root``."""
    if os.path.isabs(rel) or ".." in Path(rel).parts:
        return None
    return root / rel


def _delete_listed(root: Path, manifest: dict[str, Any]) -> None:
    """Deletes the files the manifest lists, then its folders that are left empty."""
    for rel in manifest.get("files", []):
        p = _inside(root, str(rel))
        if p is not None and not p.is_symlink() and p.is_file() and not _crosses_link(root, p):
            p.unlink()
    dirs = [str(d) for d in manifest.get("dirs", [])]
    for rel in sorted(dirs, key=lambda d: -len(Path(d).parts)):
        p = _inside(root, rel)
        if p is not None and p.is_dir() and not p.is_symlink() and not _crosses_link(root, p):
            with contextlib.suppress(OSError):
                p.rmdir()  # only when empty: user files keep their folder


def _crosses_link(root: Path, p: Path) -> bool:
    q = p.parent
    while q != root and root in q.parents:
        if q.is_symlink():
            return True
        q = q.parent
    return False


def _lock(path: Path) -> int | None:
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        return None
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return -1
    return fd


class Claim:
    """An output folder held by one command (see :func:`claim`)."""

    def __init__(self, root: Path, command: str, before: dict[str, tuple[int, int, int, int]],
                 before_dirs: set[str], kept: list[str], kept_dirs: list[str]) -> None:  # fmt: skip
        self.root = root
        self.command = command
        self._before = before
        self._before_dirs = before_dirs
        self._kept = kept
        self._kept_dirs = kept_dirs

    def write_manifest(self) -> Path:
        """Records what the command wrote (every file new or rewritten since the claim, plus what
        an earlier run of it recorded and is still there)."""
        files, dirs, _ = _walk(self.root)
        mine = {r for r, key in files.items() if self._before.get(r) != key}
        mine |= {r for r in self._kept if r in files}
        mine_dirs = {d for d in dirs if d not in self._before_dirs} | {
            d for d in self._kept_dirs if d in dirs
        }
        data = {"command": self.command, "files": sorted(mine), "dirs": sorted(mine_dirs)}
        return atomic.write_text(self.root / MANIFEST, json.dumps(data, indent=0) + "\n")


@contextlib.contextmanager
def claim(
    out: str | os.PathLike[str],
    command: str,
    *,
    overwrite: bool = False,
    reuse: bool = False,
    names: Sequence[str] = (),
    legacy: Sequence[str] = (),
    inputs: Iterable[tuple[str, str | os.PathLike[str] | None]] = (),
    hint: str = "",
    what: str = "--out",
) -> Iterator[Claim]:
    """Holds the output folder ``out`` of ``command`` for the block (the module docstring has
    the rules): checks it, locks it, deletes the previous outputs with ``overwrite``, and writes
    the manifest when the block ends (also on error, so that a failed run's files are known).

    ``reuse``: a non-empty folder of this command is continued as it is (``train --resume``,
    ``demo``); ``names``: the top-level entries the command writes; ``legacy``: entries that mark
    a folder the command wrote before it kept a manifest (then it counts as the command's);
    ``hint``: extra advice in the refusal of a non-empty folder."""
    root = Path(out)
    check_not_input(root, inputs, what)
    if root.exists() and not root.is_dir():
        raise InvalidInputError(f"{what} {root}: exists and is not a folder")
    root.mkdir(parents=True, exist_ok=True)
    files, dirs, links = _walk(root)
    if links:
        raise InvalidInputError(
            f"{what} {root}: holds a symlink ({links[0]}); sempose does not write through symlinks: "
            "remove it or choose another folder"
        )
    fd = _lock(root / LOCK)
    if fd == -1:
        raise InvalidInputError(
            f"{what} {root}: another sempose command writes there now; wait for it or choose another folder"
        )
    try:
        manifest = read_manifest(root)
        older = manifest is None and any((root / n).is_file() for n in legacy)
        ours = (manifest is not None and manifest.get("command") == command) or older
        if older:  # written before manifests: the command's own top-level files by name
            manifest = {"command": command, "files": [n for n in names if (root / n).is_file()], "dirs": []}
        non_empty = bool(files or dirs)
        kept: list[str] = []
        kept_dirs: list[str] = []
        if non_empty and not (reuse and ours):
            if not overwrite:
                top = sorted(p.name for p in root.iterdir() if p.name not in _OWN)
                listing = ", ".join(top[:4]) + (", ..." if len(top) > 4 else "")
                whose = f"holds the outputs of an earlier sempose {command}" if ours else "is not empty"
                raise InvalidInputError(
                    f"{what} {root}: {whose} ({listing}); pass --overwrite to replace "
                    f"{'them' if ours else 'what a sempose command wrote there'}"
                    f"{hint}, or choose another folder"
                )
            if manifest is not None:
                _delete_listed(root, manifest)
            listed = set(map(str, manifest.get("files", []))) if manifest else set()
            theirs = [n for n in names if (root / n).exists() and not _only_listed(root, n, listed)]
            if theirs and not ours:
                raise InvalidInputError(
                    f"{what} {root}: {root / theirs[0]} exists and was not written by sempose {command}; "
                    "--overwrite replaces only a command's own outputs: move it or choose another folder"
                )
            files, dirs, _ = _walk(root)
        elif ours and manifest is not None:
            kept = [str(f) for f in manifest.get("files", [])]
            kept_dirs = [str(d) for d in manifest.get("dirs", [])]
        c = Claim(root, command, files, dirs, kept, kept_dirs)
        try:
            yield c
        finally:
            c.write_manifest()
    finally:
        if fd is not None:
            os.close(fd)


def _only_listed(root: Path, name: str, listed: set[str]) -> bool:
    """Whether ``root/name`` holds nothing but empty folders (what deleting our files left)."""
    p = root / name
    if p.is_file():
        return name in listed
    return not any(q.is_file() or q.is_symlink() for q in p.rglob("*"))
