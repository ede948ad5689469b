"""Scoring: which estimates are evaluated, their candidate pairs with the ground truth, and the
errors of every pair (ADD, ADD-S, MSSD, MSPD, rotation / translation errors from the Rust core,
:mod:`sempose.metrics`; VSD from :mod:`sempose.evaluation.vsd`). Matching and counting follow in
:mod:`sempose.evaluation.matching` and :mod:`sempose.evaluation.aggregation`."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose.data.bop import BopDataset, BopSplit
from sempose.data.results import Results
from sempose.errors import DatasetError
from sempose.evaluation.matching import PairTable, count_at
from sempose.evaluation.protocols import EvalConfig

__all__ = [
    "POSE_ERRORS",
    "TargetGt",
    "candidate_pairs",
    "pose_errors",
    "select_estimates",
    "symmetric_rotation_error",
    "vsd_scores",
]

POSE_ERRORS = ("add", "adds", "mssd", "mspd", "re", "te")
"""The errors computed for every candidate pair (mm; MSPD px; ``re`` deg)."""


@dataclass
class TargetGt:
    """The targets of a split and their valid ground truth as flat arrays (prepared once).

    A *group* is one target ``(scene_id, im_id, obj_id)``: ``group_keys`` (sorted),
    ``group_index`` (key -> group), ``inst_count`` (G,) instances to find, ``group_obj`` (G,)
    object ids, ``group_img`` (G,) index into ``image_K`` (I, 3, 3). The valid GT instances of
    group ``g`` are rows ``group_gt[group_gt_off[g]:group_gt_off[g + 1]]`` of ``gt_R`` (N, 3, 3)
    and ``gt_t`` (N, 3) mm; ``gt_where`` (N,) their ``(scene_id, im_id, gt_idx)``. ``obj_ids``:
    the objects with targets, sorted; ``n_gt_invalid``: GT instances below ``visib_gt_min``."""

    group_keys: list[tuple[int, int, int]]
    group_index: dict[tuple[int, int, int], int]
    inst_count: npt.NDArray[np.int64]
    group_obj: npt.NDArray[np.int64]
    group_img: npt.NDArray[np.int64]
    group_gt_off: npt.NDArray[np.int64]
    group_gt: npt.NDArray[np.int64]
    gt_R: npt.NDArray[np.float64]
    gt_t: npt.NDArray[np.float64]
    image_K: npt.NDArray[np.float64]
    obj_ids: list[int]
    n_gt_invalid: int
    gt_where: list[tuple[int, int, int]]

    @property
    def n_valid(self) -> npt.NDArray[np.int64]:
        """(G,) valid GT instances per group: what each target counts (bop_toolkit score.py)."""
        return np.diff(self.group_gt_off)

    @property
    def n_targets(self) -> int:
        """Target instances: the valid GT instances of all groups (not the sum of inst_count)."""
        return int(len(self.group_gt))

    def targets_of(self, obj_id: int) -> int:
        return int(self.n_valid[self.group_obj == obj_id].sum())


@dataclass
class Selection:
    """The evaluated estimates: ``ests`` (E,) rows of the results, ``est_group`` (E,) their
    groups; ``n_in_targets`` estimates whose (image, object) is a target, ``n_dropped`` of them
    beyond the top ``inst_count`` by score."""

    ests: npt.NDArray[np.int64]
    est_group: npt.NDArray[np.int64]
    n_in_targets: int
    n_dropped: int


def select_estimates(results: Results, gt: TargetGt) -> Selection:
    """bop_toolkit's rule: per target group, the top ``inst_count`` estimates by score (ties in
    file order); estimates of images/objects that are not targets are ignored."""
    gidx = np.fromiter(
        (
            gt.group_index.get((s, i, o), -1)
            for s, i, o in zip(
                results.scene_id.tolist(), results.im_id.tolist(), results.obj_id.tolist(), strict=True
            )
        ),
        dtype=np.int64,
        count=len(results),
    )
    in_target = np.flatnonzero(gidx >= 0)
    # Sort by group, descending score, then file order; keep the top inst_count per group.
    order = in_target[np.lexsort((in_target, -results.score[in_target], gidx[in_target]))]
    g_sorted = gidx[order]
    starts = np.flatnonzero(np.r_[True, g_sorted[1:] != g_sorted[:-1]]) if len(order) else np.zeros(0, int)
    rank = np.arange(len(order)) - np.repeat(starts, np.diff(np.r_[starts, len(order)]))
    keep = rank < gt.inst_count[g_sorted]
    return Selection(order[keep], g_sorted[keep], len(in_target), int((~keep).sum()))


def candidate_pairs(gt: TargetGt, est_group: npt.NDArray[np.int64]) -> PairTable:
    """Every evaluated estimate with every valid GT instance of its group."""
    n_valid = np.diff(gt.group_gt_off)
    per_est = n_valid[est_group]
    m = int(per_est.sum())
    pair_est = np.repeat(np.arange(len(est_group)), per_est)
    within = np.arange(m) - np.repeat(np.cumsum(per_est) - per_est, per_est)
    pair_gt = gt.group_gt[gt.group_gt_off[est_group][pair_est] + within]
    return PairTable(est_group[pair_est], pair_est, pair_gt)


def pose_errors(
    gt: TargetGt,
    model_set: Any,
    model_index: dict[int, int],
    R_est: npt.NDArray[np.float64],
    t_est: npt.NDArray[np.float64],
    pairs: PairTable,
    config: EvalConfig,
    progress: Callable[[int], Any] | None = None,
) -> tuple[dict[str, npt.NDArray[np.float64]], dict[str, float]]:
    """:data:`POSE_ERRORS` of every pair, in chunks of ``config.chunk_size`` pairs into the Rust
    core; ``R_est``/``t_est`` are the evaluated estimates' poses (``pairs.est`` indexes them),
    scored as given (bop_toolkit). Returns the errors and the seconds spent per error type."""
    from sempose import metrics

    m = len(pairs)
    errs = {k: np.empty(m, np.float64) for k in POSE_ERRORS}
    per_metric = dict.fromkeys(POSE_ERRORS, 0.0)
    model_idx = np.array([model_index[o] for o in gt.group_obj.tolist()], np.int64)[pairs.group]
    tol = config.rot_tol
    for a in range(0, m, config.chunk_size):
        b = min(m, a + config.chunk_size)
        mi = np.ascontiguousarray(model_idx[a:b])
        Re = np.ascontiguousarray(R_est[pairs.est[a:b]])
        te = np.ascontiguousarray(t_est[pairs.est[a:b]])
        Rg = np.ascontiguousarray(gt.gt_R[pairs.gt[a:b]])
        tg = np.ascontiguousarray(gt.gt_t[pairs.gt[a:b]])
        K = np.ascontiguousarray(gt.image_K[gt.group_img[pairs.group[a:b]]])
        for key, fn, args in (
            ("add", model_set.add, (mi, Re, te, Rg, tg, tol)),
            ("adds", model_set.add_s, (mi, Re, te, Rg, tg, tol)),
            ("mssd", model_set.mssd, (mi, Re, te, Rg, tg, tol)),
            ("mspd", model_set.mspd, (mi, Re, te, Rg, tg, K, tol)),
            ("re", metrics.rotation_error, (Re, Rg, tol)),
            ("te", metrics.translation_error, (te, tg)),
        ):
            t1 = time.perf_counter()
            errs[key][a:b] = fn(*args)
            per_metric[key] += time.perf_counter() - t1
        if progress is not None:
            progress(b - a)
    return errs, per_metric


def symmetric_rotation_error(
    R_est: npt.NDArray[np.float64], R_gt: npt.NDArray[np.float64], S: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Rotation error reduced by the symmetries: ``min_k angle(R_est, R_gt S_k)`` in degrees.

    ``R_est``, ``R_gt`` (N, 3, 3); ``S`` (K, 3, 3) the rotation parts of the object's symmetry
    transforms (:func:`sempose.metrics.symmetry_transforms`, identity included; a continuous
    symmetry is discretised as there, so the minimum is exact to half a step). Returns (N,)."""
    M = np.einsum("nji,njk->nik", R_est, R_gt)  # R_est^T R_gt
    tr = np.einsum("nij,kji->nk", M, S)  # trace(R_est^T R_gt S_k)
    c = np.clip((tr.max(axis=1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(c))


def symmetric_rotation_errors(
    gt: TargetGt,
    models_info: dict[int, dict[str, Any]],
    R_est: npt.NDArray[np.float64],
    pairs: PairTable,
    re: npt.NDArray[np.float64],
    matched: npt.NDArray[np.int64],
    max_sym_disc_step: float,
) -> npt.NDArray[np.float64]:
    """``re`` with the pairs ``matched`` of objects with ``models_info`` symmetries replaced by
    :func:`symmetric_rotation_error`."""
    from sempose import metrics

    out = re.copy()
    if not len(pairs):
        return out
    pair_obj = gt.group_obj[pairs.group[matched]]
    for o in np.unique(pair_obj).tolist():
        info = models_info[o]
        if not (info.get("symmetries_discrete") or info.get("symmetries_continuous")):
            continue
        S = metrics.symmetry_transforms(info, max_sym_disc_step)
        so = matched[pair_obj == o]
        out[so] = symmetric_rotation_error(R_est[pairs.est[so]], gt.gt_R[pairs.gt[so]], S[:, :3, :3])
    return out


def vsd_scores(
    gt: TargetGt,
    models: BopDataset,
    split: BopSplit,
    models_info: dict[int, dict[str, Any]],
    config: EvalConfig,
    results: Results,
    ests: npt.NDArray[np.int64],
    pairs: PairTable,
    fallback: BopDataset | None = None,
) -> dict[str, Any]:
    """AR_VSD (BOP19) per object and overall, or a note why it was not computed; ``models``: the
    dataset whose ``models_dir`` holds the evaluation models (``models_eval/`` where present, as
    for the other errors and bop_toolkit; ``fallback``'s ``models/`` for an object whose evaluation
    model is a point set, which cannot be drawn). ``errors`` (M, T): the VSD error of every pair
    per τ."""
    import trimesh

    from sempose.evaluation.vsd import VsdRenderer

    c, sp = config, split
    settings: dict[str, Any] = {
        "delta_mm": c.vsd_delta_mm,
        "taus_fraction_of_diameter": list(c.vsd_taus),
        "correct_below": list(c.vsd_thresholds),
        "renderer": "sempose CPU z-buffer (Rust), in place of bop_toolkit's OpenGL renderer; "
        "rotations drawn as given",
        "models_dir": models.models_dir.name,
    }
    images = sorted({gt.group_keys[g][:2] for g in set(pairs.group.tolist())})
    missing = [k for k in images if not sp.depth_path(*k).is_file()]
    if missing:
        if c.vsd is True:
            raise DatasetError(f"{sp.depth_path(*missing[0])}: depth image not found (needed for VSD)")
        settings["note"] = f"not computed: no depth image {sp.depth_path(*missing[0])}"
        return {"overall": {"ar_vsd": None}, "per_object": {}, "settings": settings, "errors": None}
    meshes = []
    point_sets: list[int] = []
    for oid in gt.obj_ids:
        path = models.model_path(oid)
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
            if not len(getattr(mesh, "faces", ())) and fallback is not None:
                # a point set (no faces) cannot be drawn: the dataset's models/ mesh instead
                point_sets.append(oid)
                path = fallback.model_path(oid)
                mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types on a bad file
            raise DatasetError(f"{path}: cannot load the model for VSD: {exc}") from None
        if not len(getattr(mesh, "faces", ())):
            raise DatasetError(f"{path}: the model for VSD has no faces (a point set cannot be drawn)")
        meshes.append(mesh)
    if point_sets:
        settings["models_dir"] = (
            f"{models.models_dir.name} (objects {', '.join(map(str, point_sets))}: "
            f"{fallback.models_dir.name if fallback is not None else '?'}, their "
            f"{models.models_dir.name} PLY has no faces)"
        )
    model_index = {o: i for i, o in enumerate(gt.obj_ids)}
    vr = VsdRenderer(meshes)
    m = len(pairs)
    T = len(c.vsd_taus)
    e = np.ones((m, T))
    img_of_pair = [gt.group_keys[g][:2] for g in pairs.group.tolist()]
    order = sorted(range(m), key=lambda i: img_of_pair[i])
    current = None
    depth = np.zeros((0, 0), np.float32)
    for i in order:
        key = img_of_pair[i]
        if key != current:
            current, depth = key, sp.depth(*key)
            vr.clear()
        g = int(pairs.group[i])
        o = gt.group_keys[g][2]
        est = int(ests[pairs.est[i]])
        gi = int(pairs.gt[i])
        e[i] = vr.errors(
            depth,
            gt.image_K[gt.group_img[g]],
            model_index[o],
            results.R[est],
            results.t[est],
            gt.gt_R[gi],
            gt.gt_t[gi],
            float(models_info[o]["diameter"]),
            c.vsd_delta_mm,
            c.vsd_taus,
            gt_key=gi,
        )
    n_groups = len(gt.group_keys)
    obj_pos = {o: k for k, o in enumerate(gt.obj_ids)}
    gpos = np.array([obj_pos[o] for o in gt.group_obj.tolist()], np.int64)
    per_obj_counts = np.zeros(len(gt.obj_ids))
    n_cells = 0
    for ti in range(T):
        for th in c.vsd_thresholds:
            cnt = count_at(pairs, e[:, ti], th, n_groups)
            per_obj_counts += np.bincount(gpos, weights=cnt, minlength=len(gt.obj_ids))
            n_cells += 1
    n_t = np.array([gt.targets_of(o) for o in gt.obj_ids], float)
    per_object = {
        o: {"ar_vsd": 100.0 * per_obj_counts[k] / (n_cells * n_t[k]) if n_t[k] else None}
        for o, k in obj_pos.items()
    }
    total = float(n_t.sum())
    overall = {"ar_vsd": 100.0 * float(per_obj_counts.sum()) / (n_cells * total) if total else None}
    return {"overall": overall, "per_object": per_object, "settings": settings, "errors": e}
