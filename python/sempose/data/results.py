"""BOP results CSV: strict reader and atomic writer (docs/design.md, "BOP formats").

Format (one pose estimate per row)::

    scene_id,im_id,obj_id,score,R,t,time
    48,1,1,0.98,r11 r12 r13 r21 r22 r23 r31 r32 r33,tx ty tz,0.031

``R`` row-major (model → camera), ``t`` in mm, ``time`` the seconds spent on the **whole image**
(the same value on every row of an image; ``-1`` when unknown). File name
``{method}_{dataset}-{split}.csv`` with no ``_`` in ``method`` (:func:`results_filename`).

The reader is strict: every malformed row raises :class:`sempose.DatasetError` with
``<file>:<line>:`` and the reason; nothing is dropped. Checks: header, exactly 7 fields, integer
ids ≥ 0 written with ASCII digits only and below 2⁶³, finite numbers, R a rotation
(:func:`first_non_rotation`; reading defaults to :data:`sempose.metrics.EVAL_ROTATION_TOL` = 0.1,
since real BOP files, ground truth included, are orthonormal only to about 1e-2 and are scored
as given), ``obj_id`` among the known objects, ``(scene_id, im_id)`` in the split, and one time
per image (rows of an image agree within :data:`TIME_TOL` = 1 ms, as in bop_toolkit). The checks
that need a dataset run when ``obj_ids``/``image_ids`` are given (:func:`read_results` with a
split does it for you).
"""

from __future__ import annotations

import os
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose import atomic, metrics
from sempose.data.bop.files import open_regular
from sempose.errors import DatasetError, InvalidInputError
from sempose.metrics import EVAL_ROTATION_TOL, ROTATION_TOL

__all__ = [
    "HEADER",
    "TIME_TOL",
    "Results",
    "ResultsCheck",
    "check_results",
    "check_rot_tol",
    "first_non_rotation",
    "parse_results_filename",
    "read_results",
    "results_filename",
    "write_results",
]

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
FIELDS = tuple(HEADER.split(","))
# Tolerances of the rotation check come from the Rust core (sempose.metrics): the writer uses the
# strict ROTATION_TOL (1e-4); the reader and `sempose eval --rot-tol` default to EVAL_ROTATION_TOL
# (0.1), because real BOP result files and ground truth are orthonormal only to about 1e-2
# (bop_toolkit's LM-O test file: 1,067 of 1,445 rows beyond 1e-4, up to 1.4e-2) and bop_toolkit
# scores them as given; a defect above 0.1, or det R <= 0, is clearly not a rotation.
MAX_ROT_TOL: float = metrics.MAX_ROTATION_TOL
"""Largest accepted rotation tolerance (the core's)."""
_INT64_MAX = 2**63 - 1
TIME_TOL = 1e-3
"""Largest difference (s) between the times given on the rows of one image (bop_toolkit's)."""

_I64 = npt.NDArray[np.int64]
_F64 = npt.NDArray[np.float64]


@dataclass
class Results:
    """Pose estimates as columns (N rows).

    ``scene_id``, ``im_id``, ``obj_id`` (N,) int64; ``score`` (N,) float64; ``R`` (N, 3, 3)
    float64 model→camera; ``t`` (N, 3) float64 mm; ``time`` (N,) float64 s per image (−1 =
    unknown); ``line`` (N,) int64 source line numbers (1-based; 0 when not read from a file);
    ``path`` the source file, if any."""

    scene_id: _I64
    im_id: _I64
    obj_id: _I64
    score: _F64
    R: _F64
    t: _F64
    time: _F64
    line: _I64 = field(default_factory=lambda: np.zeros(0, np.int64))
    path: Path | None = None

    def __post_init__(self) -> None:
        n = len(self.scene_id)
        self.scene_id = np.asarray(self.scene_id, dtype=np.int64).reshape(n)
        self.im_id = np.asarray(self.im_id, dtype=np.int64).reshape(n)
        self.obj_id = np.asarray(self.obj_id, dtype=np.int64).reshape(n)
        self.score = np.asarray(self.score, dtype=np.float64).reshape(n)
        self.R = np.ascontiguousarray(np.asarray(self.R, dtype=np.float64).reshape(n, 3, 3))
        self.t = np.ascontiguousarray(np.asarray(self.t, dtype=np.float64).reshape(n, 3))
        self.time = np.asarray(self.time, dtype=np.float64).reshape(n)
        if len(self.line) != n:
            self.line = np.zeros(n, np.int64)

    def __len__(self) -> int:
        return len(self.scene_id)

    @classmethod
    def from_records(cls, records: Iterable[Mapping[str, Any]]) -> Results:
        """From dicts with keys ``scene_id, im_id, obj_id, score, R (3, 3), t (3,) mm`` and
        optional ``time`` (s, default −1)."""
        recs = list(records)
        n = len(recs)
        try:
            return cls(
                scene_id=np.array([r["scene_id"] for r in recs], np.int64).reshape(n),
                im_id=np.array([r["im_id"] for r in recs], np.int64).reshape(n),
                obj_id=np.array([r["obj_id"] for r in recs], np.int64).reshape(n),
                score=np.array([r["score"] for r in recs], np.float64).reshape(n),
                R=np.array([np.asarray(r["R"], np.float64).reshape(9) for r in recs]).reshape(n, 3, 3),
                t=np.array([np.asarray(r["t"], np.float64).reshape(3) for r in recs]).reshape(n, 3),
                time=np.array([r.get("time", -1.0) for r in recs], np.float64).reshape(n),
            )
        except KeyError as exc:
            raise InvalidInputError(f"records: missing field {exc}") from None
        except ValueError as exc:
            raise InvalidInputError(f"records: bad value: {exc}") from None

    def subset(self, index: npt.ArrayLike) -> Results:
        """Rows ``index`` (bool mask or integer indices) as a new :class:`Results`."""
        idx = np.asarray(index)
        return Results(
            self.scene_id[idx],
            self.im_id[idx],
            self.obj_id[idx],
            self.score[idx],
            self.R[idx],
            self.t[idx],
            self.time[idx],
            self.line[idx],
            self.path,
        )


def results_filename(method: str, dataset: str, split: str) -> str:
    """``{method}_{dataset}-{split}.csv``; ``method`` must not contain ``_`` (BOP rule)."""
    if not method or "_" in method:
        raise InvalidInputError(f"method: must be non-empty without '_', got {method!r}")
    return f"{method}_{dataset}-{split}.csv"


def parse_results_filename(path: str | os.PathLike[str]) -> tuple[str, str, str] | None:
    """``(method, dataset, split)`` from a BOP results file name, or ``None`` if it does not follow
    ``{method}_{dataset}-{split}.csv``."""
    name = Path(path).name
    if not name.endswith(".csv") or "_" not in name:
        return None
    method, rest = name[:-4].split("_", 1)
    if "-" not in rest or not method:
        return None
    dataset, split = rest.split("-", 1)
    return (method, dataset, split) if dataset and split else None


def check_rot_tol(tol: Any, what: str = "rot_tol") -> float:
    """``tol`` as a float when it is a rotation tolerance (a number in ``[0, MAX_ROT_TOL]``), else
    :class:`sempose.InvalidInputError` naming ``what`` (the argument or option)."""
    if not (isinstance(tol, int | float) and np.isfinite(tol) and 0 <= tol <= MAX_ROT_TOL):
        raise InvalidInputError(f"{what}: must be a number in [0, {MAX_ROT_TOL:g}], got {tol!r}")
    return float(tol)


def first_non_rotation(R: _F64, tol: float) -> tuple[int, str] | None:
    """The first of ``R`` (N, 3, 3) that is not a rotation, with the reason; ``None`` if all are.

    A rotation here has ``det R > 0``, ``max|RᵀR − I| <= tol`` and ``|det R − 1| <= tol``. The
    reason reads after "... is not a rotation" in the callers' messages (results CSV reader and
    writer, the evaluator's GT and estimates); the rule itself is the core's
    (:func:`sempose.metrics.first_non_rotation`)."""
    found = metrics.first_non_rotation(np.ascontiguousarray(R, dtype=np.float64), tol)
    if found is None:
        return None
    bad, why = found
    det = float(np.linalg.det(R[bad]))
    if not det > 0:
        return bad, f": det R = {det:.3g} <= 0 (a reflection or a degenerate matrix)"
    return bad, (
        f" ({why}; if the rotations are only imprecise, raise it with `sempose eval --rot-tol` / "
        "rot_tol=...)"
    )


def _first_bad(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if len(idx) else None


def read_results(
    path: str | os.PathLike[str],
    obj_ids: Collection[int] | None = None,
    image_ids: Collection[tuple[int, int]] | None = None,
    rot_tol: float = EVAL_ROTATION_TOL,
    split: Any | None = None,
) -> Results:
    """Reads and validates a results CSV (see the module docstring for every check).

    ``obj_ids``: the known object ids (e.g. ``BopDataset.obj_ids``); ``image_ids``: the images of
    the split as ``(scene_id, im_id)``; ``split``: a :class:`sempose.data.bop.BopSplit` to take
    ``image_ids`` from (and ``obj_ids`` from its dataset when not given). ``None`` skips that
    check. ``rot_tol``: tolerance of the rotation check (default
    :data:`sempose.metrics.EVAL_ROTATION_TOL`).
    Raises :class:`sempose.DatasetError` ``"<file>:<line>: <reason>"`` on the first bad row.
    """
    path = Path(path)
    check_rot_tol(rot_tol)
    if split is not None:
        if image_ids is None:
            image_ids = split.image_ids
        if obj_ids is None:
            obj_ids = split.dataset.obj_ids
    with open_regular(path, MAX_RESULTS_BYTES, "results file") as raw:
        cols = _parse_rows(path, raw)
    scene_id, im_id, obj_id, score, R, t, time = cols
    n = len(scene_id)

    bad_r = first_non_rotation(R, rot_tol)
    if bad_r is not None:
        raise DatasetError(f"{path}:{bad_r[0] + 2}: R is not a rotation{bad_r[1]}")
    bad = _first_bad((time < 0) & (time != -1))
    if bad is not None:
        raise DatasetError(f"{path}:{bad + 2}: time must be >= 0 or -1 (unknown), got {time[bad]:g}")

    if obj_ids is not None:
        known = np.asarray(sorted(int(o) for o in obj_ids), np.int64)
        bad = _first_bad(~np.isin(obj_id, known))
        if bad is not None:
            raise DatasetError(
                f"{path}:{bad + 2}: unknown obj_id {obj_id[bad]} (dataset objects: "
                f"{', '.join(map(str, known.tolist()))})"
            )
    if image_ids is not None:
        im_set = image_ids if isinstance(image_ids, set | frozenset) else set(image_ids)
        for i in range(n):
            if (int(scene_id[i]), int(im_id[i])) not in im_set:
                raise DatasetError(
                    f"{path}:{i + 2}: image (scene_id={scene_id[i]}, im_id={im_id[i]}) is not in the split"
                )
    _check_times(scene_id, im_id, time, lambda i: f"{path}:{i + 2}", lambda i: f"line {i + 2}", DatasetError)
    return Results(scene_id, im_id, obj_id, score, R, t, time, np.arange(2, n + 2, dtype=np.int64), path)


#: Largest results file read (bytes): a BOP results file of a whole dataset is a few hundred MB.
MAX_RESULTS_BYTES = 4 << 30
#: Rows parsed at a time: the file is read as a stream and converted chunk by chunk, so that the
#: reader holds the columns (about the file's size) plus one chunk of text.
_CHUNK_ROWS = 4096


def _parse_rows(path: Path, raw: Any) -> tuple[_I64, _I64, _I64, _F64, _F64, _F64, _F64]:
    """The columns of a results CSV read from the binary stream ``raw`` (every row check of
    :func:`read_results` that needs no dataset)."""
    import io

    f = io.TextIOWrapper(raw, encoding="utf-8", newline="")
    ints: list[_I64] = []
    floats: list[_F64] = []
    rows: list[list[str]] = []
    blank = 0  # line number of a blank line (an error unless only blank lines follow it)
    ln = 0
    n_rows = 0

    def flush() -> None:
        nonlocal rows
        if not rows:
            return
        first = ln_of_first
        block = np.empty((len(rows), 3), np.int64)
        tokens: list[str] = []
        for k, parts in enumerate(rows):
            where = first + k
            for c in range(3):
                s = parts[c].strip()
                # ASCII digits only: str.isdigit() and int() also take e.g. Arabic-Indic '١' as 1.
                if not (s.isascii() and s.isdigit()):
                    hint = "" if s.isascii() else " (ASCII digits 0-9 only)"
                    raise DatasetError(
                        f"{path}:{where}: {FIELDS[c]} must be a non-negative integer, got {s[:40]!r}{hint}"
                    )
                if len(s.lstrip("0")) > 19 or int(s) > _INT64_MAX:
                    raise DatasetError(
                        f"{path}:{where}: {FIELDS[c]} {s[:40]}{'...' if len(s) > 40 else ''} is out of range "
                        "(at most 2^63 - 1)"
                    )
                block[k, c] = int(s)
            r_tok = parts[4].split()
            if len(r_tok) != 9:
                raise DatasetError(f"{path}:{where}: R must have 9 space-separated numbers, got {len(r_tok)}")
            t_tok = parts[5].split()
            if len(t_tok) != 3:
                raise DatasetError(f"{path}:{where}: t must have 3 space-separated numbers, got {len(t_tok)}")
            tokens.append(parts[3])
            tokens.extend(r_tok)
            tokens.extend(t_tok)
            tokens.append(parts[6])
        try:
            arr = np.array(tokens, dtype=np.float64)
        except ValueError:
            arr = None
        if arr is None or not np.isfinite(arr).all():
            names = ["score", *["R"] * 9, *["t"] * 3, "time"]
            for k, tok in enumerate(tokens):
                try:
                    x = float(tok)
                except ValueError:
                    raise DatasetError(
                        f"{path}:{first + k // 14}: {names[k % 14]} has a value that is not a number: "
                        f"{tok.strip()[:40]!r}"
                    ) from None
                if not np.isfinite(x):
                    raise DatasetError(
                        f"{path}:{first + k // 14}: {names[k % 14]} is not finite: {tok.strip()[:40]!r}"
                    )
            raise DatasetError(f"{path}:{first}: malformed numbers")  # not reached
        ints.append(block)
        floats.append(arr.reshape(len(rows), 14))
        rows = []

    ln_of_first = 2
    try:
        for line in f:
            ln += 1
            row = line.rstrip("\n").rstrip("\r")
            if ln == 1:
                header = row.strip()
                if header.lstrip("\ufeff") != HEADER:
                    raise DatasetError(f"{path}:1: bad header {header[:80]!r}, expected {HEADER!r}")
                continue
            if row.strip() == "":
                blank = blank or ln
                continue
            if blank:
                raise DatasetError(f"{path}:{blank}: empty line")
            parts = row.split(",")
            if len(parts) != 7:
                raise DatasetError(f"{path}:{ln}: expected 7 fields ({HEADER}), got {len(parts)}")
            if not row.isascii():
                # float() reads non-ASCII digits (e.g. Arabic-Indic) too: the format has none
                c = next(k for k, part in enumerate(parts) if not part.isascii())
                bad = next(ch for ch in parts[c] if not ch.isascii())
                raise DatasetError(
                    f"{path}:{ln}: {FIELDS[c]} has the non-ASCII character {bad!r} (ASCII digits 0-9 only)"
                )
            if not rows:
                ln_of_first = ln
            rows.append(parts)
            n_rows += 1
            if len(rows) >= _CHUNK_ROWS:
                flush()
        flush()
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}:{ln + 1}: cannot read: not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc.strerror or exc}") from None
    finally:
        f.detach()
    if ln == 0:
        raise DatasetError(f"{path}:1: empty file, expected the header {HEADER!r}")
    ids = np.concatenate(ints) if ints else np.zeros((0, 3), np.int64)
    num = np.concatenate(floats) if floats else np.zeros((0, 14), np.float64)

    R = np.ascontiguousarray(num[:, 1:10]).reshape(-1, 3, 3)
    t = np.ascontiguousarray(num[:, 10:13])
    return ids[:, 0].copy(), ids[:, 1].copy(), ids[:, 2].copy(), num[:, 0].copy(), R, t, num[:, 13].copy()


def _check_times(
    scene_id: _I64, im_id: _I64, time: _F64, where: Any, other: Any, exc: type[Exception]
) -> None:
    """One time per image: raises ``exc`` naming the first row whose time differs from the first
    row of the same image."""
    if len(time) == 0:
        return
    key = np.stack([scene_id, im_id], axis=1)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    ref = time[first][inv]
    bad = _first_bad(np.abs(ref - time) > TIME_TOL)
    if bad is not None:
        j = int(first[inv[bad]])
        raise exc(
            f"{where(bad)}: time {time[bad]:g} differs from {time[j]:g} given for the same image "
            f"(scene_id={scene_id[bad]}, im_id={im_id[bad]}) at {other(j)}; time is per image"
        )


def _fmt(x: float) -> str:
    return repr(float(x))


def write_results(path: str | os.PathLike[str], results: Results, rot_tol: float = ROTATION_TOL) -> Path:
    """Writes ``results`` as a BOP results CSV, atomically (temporary file + ``os.replace``).
    Numbers use the shortest exact representation, so reading back gives identical values.
    Validates first (finite values, rotations within ``rot_tol``, one time per image) and raises
    :class:`sempose.InvalidInputError` naming the row."""
    path = Path(path)
    n = len(results)
    for name, arr in (("score", results.score), ("R", results.R), ("t", results.t), ("time", results.time)):
        nonfinite = np.asarray(~np.isfinite(arr)).reshape(len(arr), -1) if n else np.zeros((0, 1), bool)
        bad = _first_bad(np.asarray(nonfinite.any(axis=1)))
        if bad is not None:
            raise InvalidInputError(f"results row {bad}: {name} is not finite")
    bad_r = first_non_rotation(results.R, rot_tol)
    if bad_r is not None:
        raise InvalidInputError(f"results row {bad_r[0]}: R is not a rotation{bad_r[1]}")
    bad = _first_bad((results.scene_id < 0) | (results.im_id < 0) | (results.obj_id < 0))
    if bad is not None:
        raise InvalidInputError(f"results row {bad}: ids must be non-negative")
    _check_times(
        results.scene_id,
        results.im_id,
        results.time,
        lambda i: f"results row {i}",
        lambda i: f"row {i}",
        InvalidInputError,
    )
    out = [HEADER]
    for i in range(n):
        out.append(
            f"{results.scene_id[i]},{results.im_id[i]},{results.obj_id[i]},{_fmt(results.score[i])},"
            + " ".join(map(_fmt, results.R[i].reshape(9)))
            + ","
            + " ".join(map(_fmt, results.t[i]))
            + f",{_fmt(results.time[i])}"
        )
    atomic.write_text(path, "\n".join(out) + "\n", fsync=False)  # many small files: no fsync
    return path


@dataclass
class ResultsCheck:
    """Outcome of :func:`check_results`: ``ok``; ``messages`` (the problems, ``file:line:
    reason``; empty when ``ok``); ``rows``, ``images`` read; ``times_available`` (every row has a
    time ``>= 0``)."""

    ok: bool
    messages: list[str]
    rows: int = 0
    images: int = 0
    times_available: bool = False


def check_results(
    path: str | os.PathLike[str],
    split: Any | None = None,
    rot_tol: float = EVAL_ROTATION_TOL,
) -> ResultsCheck:
    """Checks a results CSV as bop_toolkit's ``check_results_bop19.py`` does, without scoring:
    the format (every check of :func:`read_results`, which also holds one time per image within
    :data:`TIME_TOL`, as bop_toolkit's ``check_consistent_timings``), a non-empty file, and, beyond
    bop_toolkit, no estimate listed twice (the same image, object and pose on two rows). With
    ``split``, images and objects must belong to it."""
    try:
        res = read_results(path, rot_tol=rot_tol, split=split)
    except DatasetError as exc:
        return ResultsCheck(False, [str(exc)])
    msgs: list[str] = []
    if len(res) == 0:
        msgs.append(f"{path}: empty results (no estimate rows)")
    else:
        key = np.concatenate(
            [
                np.stack([res.scene_id, res.im_id, res.obj_id], 1).astype(np.float64),
                res.R.reshape(-1, 9),
                res.t,
            ],
            1,
        )
        _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.reshape(-1)
        dup = np.flatnonzero(first[inv] != np.arange(len(res)))
        if len(dup):
            i = int(dup[0])
            msgs.append(
                f"{path}:{int(res.line[i])}: duplicate estimate: the same image (scene_id={res.scene_id[i]}, "
                f"im_id={res.im_id[i]}), obj_id {res.obj_id[i]} and pose as line "
                f"{int(res.line[first[inv[i]]])}"
                + (f" ({len(dup)} duplicate rows in all)" if len(dup) > 1 else "")
            )
    n_img = len(np.unique(np.stack([res.scene_id, res.im_id], 1), axis=0)) if len(res) else 0
    return ResultsCheck(not msgs, msgs, len(res), n_img, bool(len(res)) and bool((res.time >= 0).all()))
