"""Evaluation of pose estimates against a BOP split (docs/design.md, "Metrics and protocols").

:class:`Evaluator` prepares the targets, their ground truth and the models of a split once;
:meth:`Evaluator.evaluate` scores a result set in three steps, one module each:
:mod:`~sempose.evaluation.scoring` (evaluated estimates, candidate pairs, errors from the Rust
core), :mod:`~sempose.evaluation.matching` (bop_toolkit's matching) and
:mod:`~sempose.evaluation.aggregation` (the numbers of ``metrics.json``). What a protocol sets is
in :mod:`~sempose.evaluation.protocols`.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sempose.data.bop import BopDataset, BopSplit
from sempose.data.bop.models_info import check_model_units
from sempose.data.results import Results, first_non_rotation, read_results
from sempose.errors import DatasetError, InvalidInputError
from sempose.evaluation.aggregation import EvalResult, PairErrors, aggregate
from sempose.evaluation.matching import greedy_match
from sempose.evaluation.protocols import (
    DEFAULT_PROTOCOL,
    MSPD_REFERENCE_WIDTH,
    POSECNN_YCBV_SYMMETRIC,
    VALID_GT_RULE,
    EvalConfig,
)
from sempose.evaluation.scoring import (
    POSE_ERRORS,
    TargetGt,
    candidate_pairs,
    pose_errors,
    select_estimates,
    symmetric_rotation_errors,
    vsd_scores,
)

__all__ = ["EvalConfig", "EvalResult", "Evaluator", "evaluate"]


class Evaluator:
    """Ground truth, targets and models of one split, prepared once; :meth:`evaluate` scores any
    number of result sets against it (e.g. every validation epoch of a training run).

    ``dataset``: :class:`BopDataset` or its root; ``targets``: ``None`` (``test_targets_bop19.json``
    when the dataset has it, else every GT object of every image with ``visib_fract >=
    visib_gt_min``), a file path, or a list of ``{scene_id, im_id, obj_id, inst_count}``.
    """

    def __init__(
        self,
        dataset: BopDataset | str | os.PathLike[str],
        split: str = "test",
        targets: str | os.PathLike[str] | Sequence[Mapping[str, int]] | None = None,
        config: EvalConfig | None = None,
        progress: bool = False,
    ) -> None:
        t0 = time.perf_counter()
        self.config = config or EvalConfig()
        self._progress = progress
        self.dataset = dataset if isinstance(dataset, BopDataset) else BopDataset(dataset)
        self.split: BopSplit = self.dataset.split(split)
        mdir = self.config.models_dir
        if mdir is None:
            mdir = "models_eval" if (self.dataset.root / "models_eval").is_dir() else "models"
        self.models_dir = mdir
        self.models_ds = (
            self.dataset if self.dataset.models_dir.name == mdir else BopDataset(self.dataset.root, mdir)
        )
        # models_info (diameters, symmetries) of the evaluation models, as bop_toolkit does;
        # the dataset's models/ info where models_eval has none.
        info_ds = self.models_ds if self.models_ds.models_info_path.is_file() else self.dataset
        self.models_info = info_ds.models_info
        self.models_info_path = info_ds.models_info_path
        self.symmetric_ids, self.symmetric_source = self._symmetric_set()
        self._load_targets(targets)
        self._prepare_gt()
        self._model_set: Any = None
        self._model_index: dict[int, int] = {}
        width = self.config.image_width
        if width is None:
            # MSPD's thresholds scale with the image width: no silent 640 px.
            try:
                width = self.dataset.camera["width"]
            except DatasetError as exc:
                raise DatasetError(
                    f"{exc}; MSPD's thresholds scale with the image width, which camera.json gives "
                    "(or give it: --image-width / image_width=)"
                ) from None
            self.width_source = "camera.json"
            if isinstance(width, bool) or not (isinstance(width, int) and width > 0):
                raise DatasetError(
                    f"{self.dataset.root / 'camera.json'}: width must be a positive integer, got {width!r}"
                )
        else:
            self.width_source = "config"
        self.image_width = int(width)
        self.mspd_scale = self.image_width / float(MSPD_REFERENCE_WIDTH)
        self.prepare_s = time.perf_counter() - t0

    # -- setup ---------------------------------------------------------------------------------
    def _symmetric_set(self) -> tuple[list[int], str]:
        c = self.config
        if c.symmetric_ids is not None:
            return sorted(int(i) for i in c.symmetric_ids), "user"
        if c.protocol_row.symmetric_set == "posecnn":
            return list(POSECNN_YCBV_SYMMETRIC), "PoseCNN YCB-V set"
        ids = [
            oid
            for oid, info in self.models_info.items()
            if info.get("symmetries_discrete") or info.get("symmetries_continuous")
        ]
        return sorted(ids), "models_info symmetries"

    def _load_targets(self, targets: Any) -> None:
        if targets is None and self.dataset.targets_path.is_file():
            targets = self.dataset.targets_path
        if targets is None and self.config.protocol_row.require_targets_file:
            raise DatasetError(
                f"{self.dataset.targets_path}: file not found; protocol {self.config.protocol!r} "
                "evaluates the targets of this file (or give --targets)"
            )
        self.targets_file: Path | None = None
        if targets is None:
            self.targets_source = f"all GT with visib_fract >= {self.config.visib_gt_min:g}"
            raw = None
        elif isinstance(targets, str | os.PathLike):
            self.targets_file = Path(targets)
            self.targets_source = str(self.targets_file)
            raw = self.dataset.targets(self.targets_file)
        else:
            self.targets_source = "given list"
            raw = [{k: int(t[k]) for k in ("scene_id", "im_id", "obj_id", "inst_count")} for t in targets]
        self._raw_targets = raw

    def _prepare_gt(self) -> None:
        """``self.gt`` (:class:`TargetGt`): the target groups (image, object) with inst_count,
        the valid GT instances of every group (:data:`~sempose.evaluation.protocols.VALID_GT_RULE`)
        and the cameras; checks every GT rotation and K. Targets with fewer GT instances than
        their inst_count are named in :attr:`warnings`."""
        sp, vmin = self.split, self.config.visib_gt_min
        where = self.targets_source
        if self._raw_targets is not None:
            counts: dict[tuple[int, int, int], int] = {}
            for i, t in enumerate(self._raw_targets):
                key = (t["scene_id"], t["im_id"], t["obj_id"])
                if (key[0], key[1]) not in sp:
                    raise DatasetError(
                        f"{where}: target {i}: image (scene_id={key[0]}, im_id={key[1]}) is not in "
                        f"split {sp.name!r}"
                    )
                if key[2] not in self.models_info:
                    raise DatasetError(f"{where}: target {i}: unknown obj_id {key[2]}")
                if key in counts:
                    raise DatasetError(f"{where}: target {i}: duplicate target {key}")
                counts[key] = t["inst_count"]
            images = sorted({(k[0], k[1]) for k in counts})
        else:
            counts = {}
            images = sp.image_ids
        gt_R: list[np.ndarray] = []
        gt_t: list[np.ndarray] = []
        gt_where: list[tuple[int, int, int]] = []
        group_gts: dict[tuple[int, int, int], list[int]] = {}
        n_gt_invalid = 0
        n_beyond = 0
        short: list[tuple[tuple[int, int, int], int, int]] = []  # (target, inst_count, GT present)
        bar = _progress(len(images), self._progress, "ground truth", "image")
        info_of_scene: dict[int, bool] = {}
        known_ids = np.asarray(sorted(self.models_info), np.int64)
        for s, im in images:
            if bar is not None:
                bar.update(1)
            has_info = info_of_scene.get(s)
            if has_info is None:
                has_info = info_of_scene[s] = sp.has_gt_info(s)
            if self._raw_targets is None and not has_info and vmin > 0:
                raise DatasetError(
                    f"{sp.scene_gt_info_path(s)}: file not found; needed to select targets by "
                    f"visib_fract (or give a targets file)"
                )
            ga = sp.gt_arrays(s, im, info=has_info)
            obj = ga["obj_id"]
            unknown = ~np.isin(obj, known_ids)
            if unknown.any():
                j = int(np.flatnonzero(unknown)[0])
                raise DatasetError(
                    f"{sp.scene_gt_path(s)}: image {im} gt {j}: obj_id {int(obj[j])} is not in "
                    f"{self.models_info_path}"
                )
            # Without scene_gt_info every instance counts as fully visible (order: scene_gt).
            visib = ga["visib_fract"] if has_info else np.ones(len(obj))
            eligible = visib >= vmin  # all of them for TOP_INST_COUNT (-1)
            # bop_toolkit's order: by visib_fract descending, stable (ties in scene_gt order).
            order = np.argsort(-visib, kind="stable")
            if self._raw_targets is None:
                objs = sorted({int(o) for o in obj[eligible].tolist()})
                for o in objs:
                    counts[(s, im, o)] = int(np.count_nonzero(eligible & (obj == o)))
            else:
                objs = sorted({k[2] for k in counts if k[0] == s and k[1] == im})
            n_gt_invalid += int((~eligible).sum())
            for o in objs:
                key = (s, im, o)
                n_inst = counts.get(key)
                if n_inst is None:
                    continue
                mine = order[obj[order] == o]
                if len(mine) < n_inst:
                    short.append((key, n_inst, len(mine)))
                ok = mine[eligible[mine]]
                n_beyond += max(0, len(ok) - n_inst)
                for j in np.sort(ok[:n_inst]).tolist():  # the valid ones, in scene_gt order
                    group_gts.setdefault(key, []).append(len(gt_R))
                    gt_R.append(ga["R"][j])
                    gt_t.append(ga["t"][j])
                    gt_where.append((s, im, j))
        if bar is not None:
            bar.close()
        self.warnings: list[str] = []
        if short:
            names = "; ".join(
                f"(scene_id={k[0]}, im_id={k[1]}, obj_id={k[2]}) inst_count {n} but {g} GT"
                for k, n, g in short[:5]
            )
            more = f" and {len(short) - 5} more" if len(short) > 5 else ""
            self.warnings.append(
                f"{where}: {len(short)} target(s) with fewer GT instances than inst_count: {names}{more}; "
                "they count their GT instances only (as bop_toolkit)"
            )
            warnings.warn(self.warnings[-1], stacklevel=3)
        self.n_short_targets = len(short)
        self.n_gt_beyond_inst_count = n_beyond
        keys = sorted(counts)
        if not keys:
            raise DatasetError(f"{sp.path}: no evaluation targets ({where})")
        offs = [0]
        flat: list[int] = []
        for k in keys:
            flat.extend(group_gts.get(k, []))
            offs.append(len(flat))
        gt_R_arr = np.asarray(gt_R, np.float64).reshape(-1, 3, 3)
        bad = first_non_rotation(gt_R_arr, self.config.rot_tol)
        if bad is not None:
            s_, im_, j_ = gt_where[bad[0]]
            raise DatasetError(
                f"{sp.scene_gt_path(s_)}: image {im_} gt {j_}: cam_R_m2c is not a rotation{bad[1]}"
            )
        images_of_groups = sorted({(k[0], k[1]) for k in keys})
        img_index = {k: i for i, k in enumerate(images_of_groups)}
        K = np.stack([sp.camera(*k)["K"] for k in images_of_groups]).astype(np.float64)
        ok_K = (
            np.isfinite(K).all(axis=(1, 2))
            & (K[:, 0, 0] > 0)
            & (K[:, 1, 1] > 0)
            & (K[:, 0, 1] == 0)
            & (K[:, 1, 0] == 0)
            & np.all(K[:, 2] == [0.0, 0.0, 1.0], axis=1)
        )
        if not ok_K.all():
            i = int(np.flatnonzero(~ok_K)[0])
            s_, im_ = images_of_groups[i]
            raise DatasetError(
                f"{sp.scene_dir(s_) / 'scene_camera.json'}: image {im_}: cam_K is not a camera matrix "
                f"(need fx, fy > 0, zero skew, last row 0 0 1), got {K[i].ravel().tolist()}"
            )
        group_obj = np.array([k[2] for k in keys], np.int64)
        self.gt = TargetGt(
            group_keys=keys,
            group_index={k: i for i, k in enumerate(keys)},
            inst_count=np.array([counts[k] for k in keys], np.int64),
            group_obj=group_obj,
            group_img=np.array([img_index[(k[0], k[1])] for k in keys], np.int64),
            group_gt_off=np.array(offs, np.int64),
            group_gt=np.array(flat, np.int64),
            # Real GT is orthonormal only to ~1e-2: scored as given, as bop_toolkit does.
            gt_R=np.ascontiguousarray(gt_R_arr),
            gt_t=np.asarray(gt_t, np.float64).reshape(-1, 3),
            image_K=K,
            obj_ids=sorted(set(group_obj.tolist())),
            n_gt_invalid=n_gt_invalid,
            gt_where=gt_where,
        )

    def _models(self) -> Any:
        if self._model_set is None:
            from sempose import metrics

            pts_ds = self.models_ds
            points, syms = [], []
            for i, oid in enumerate(self.gt.obj_ids):
                self._model_index[oid] = i
                pts = np.ascontiguousarray(pts_ds.model_points(oid), dtype=np.float64)
                check_model_units(
                    pts, float(self.models_info[oid]["diameter"]), self.models_info_path,
                    pts_ds.model_path(oid), oid,
                )  # fmt: skip
                points.append(pts)
                try:
                    syms.append(
                        metrics.symmetry_transforms(self.models_info[oid], self.config.max_sym_disc_step)
                    )
                except InvalidInputError as exc:
                    raise DatasetError(f"{self.models_info_path}: obj_id {oid}: symmetries: {exc}") from None
            try:
                self._model_set = metrics.ModelSet(points, syms)
            except InvalidInputError as exc:
                msg = str(exc)
                for i, oid in enumerate(self.gt.obj_ids):  # name the object instead of the list index
                    msg = msg.replace(f"points[{i}]", f"model of obj_id {oid}").replace(
                        f"symmetries[{i}]", f"symmetries of obj_id {oid}"
                    )
                raise DatasetError(f"{pts_ds.models_dir}: {msg}") from None
        return self._model_set

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self, results: Results | str | os.PathLike[str], progress: bool = True) -> EvalResult:
        """Scores ``results`` (a :class:`Results` or a results CSV path, read strictly against the
        split) and returns an :class:`EvalResult`."""
        c, gt = self.config, self.gt
        timing: dict[str, float] = {"prepare_gt": self.prepare_s}
        t0 = time.perf_counter()
        if not isinstance(results, Results):
            results = read_results(results, split=self.split)
            timing["read_results"] = time.perf_counter() - t0
        else:
            known = set(self.models_info)
            bad = [i for i, o in enumerate(results.obj_id.tolist()) if o not in known]
            if bad:
                raise InvalidInputError(f"results row {bad[0]}: unknown obj_id {results.obj_id[bad[0]]}")
        bad_r = first_non_rotation(results.R, c.rot_tol)
        if bad_r is not None:
            i = bad_r[0]
            where = (
                f"{results.path}:{int(results.line[i])}"
                if results.path is not None and results.line[i] > 0
                else f"results row {i}"
            )
            raise InvalidInputError(f"{where}: R is not a rotation{bad_r[1]}")

        selection = select_estimates(results, gt)
        pairs = candidate_pairs(gt, selection.est_group)
        R_est = np.ascontiguousarray(results.R[selection.ests])  # as given (bop_toolkit)
        t_est = results.t[selection.ests]
        t0 = time.perf_counter()
        if len(pairs):
            model_set = self._models()
            timing["load_models"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            bar = _progress(len(pairs), progress, "pose errors")
            errs, per_metric = pose_errors(
                gt, model_set, self._model_index, R_est, t_est, pairs, c, None if bar is None else bar.update
            )
            if bar is not None:
                bar.close()
            timing.update({f"pose_errors_{k}": v for k, v in per_metric.items()})
        else:
            errs = {k: np.empty(0, np.float64) for k in POSE_ERRORS}
        timing["pose_errors"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        sym = np.isin(gt.group_obj[pairs.group], np.asarray(self.symmetric_ids, np.int64))
        errs["add_or_adds"] = np.where(sym, errs["adds"], errs["add"])
        # re/te and the matched/missed counts: ADD(-S) matching with no threshold.
        matched = greedy_match(pairs, errs["add_or_adds"])
        errs["re_sym"] = symmetric_rotation_errors(
            gt, self.models_info, R_est, pairs, errs["re"], matched, c.max_sym_disc_step
        )
        timing["matching"] = time.perf_counter() - t0
        vsd = None
        if c.vsd_enabled:
            t0 = time.perf_counter()
            vsd = vsd_scores(
                gt, self.models_ds, self.split, self.models_info, c, results, selection.ests, pairs,
                fallback=self.dataset if self.models_ds is not self.dataset else None,
            )  # fmt: skip
            timing["vsd"] = time.perf_counter() - t0
        res = aggregate(
            gt,
            results,
            selection,
            pairs,
            errs,
            matched,
            config=c,
            models_info=self.models_info,
            symmetric_ids=self.symmetric_ids,
            mspd_scale=self.mspd_scale,
            header=self._header(results),
            timing=timing,
            vsd=vsd,
        )
        counts = res.metrics["counts"]
        counts["inst_count_sum"] = int(gt.inst_count.sum())
        counts["targets_with_fewer_gt_than_inst_count"] = self.n_short_targets
        counts["gt_beyond_inst_count"] = self.n_gt_beyond_inst_count
        res.metrics["warnings"] = list(self.warnings)
        res.pairs = PairErrors(
            group_keys=gt.group_keys,
            pair_group=pairs.group,
            pair_gt=np.array([gt.gt_where[g][2] for g in pairs.gt.tolist()], np.int64),
            pair_row=selection.ests[pairs.est],
            errors={**{k: errs[k] for k in ("add", "adds", "mssd", "mspd", "re", "te")}},
            vsd=None if vsd is None else vsd.get("errors"),
            vsd_taus=c.vsd_taus,
            vsd_delta_mm=c.vsd_delta_mm,
            results=results,
        )
        return res

    def _header(self, results: Results) -> dict[str, Any]:
        """The entries of ``metrics.json`` that describe what was evaluated, and how."""
        c = self.config
        return {
            "schema": "sempose.eval/1",
            "dataset_root": str(self.dataset.root),
            "split": self.split.name,
            "results_file": str(results.path) if results.path is not None else None,
            "protocol": c.protocol,
            "symmetric_obj_ids": list(self.symmetric_ids),
            "symmetric_source": self.symmetric_source,
            "targets_source": self.targets_source,
            "models_dir": self.models_dir,
            "models_info": str(self.models_info_path),
            "matching": "bop_toolkit match_poses: per (image, object) the top inst_count estimates by "
            "score; for each threshold separately, greedy by descending score to the unmatched valid GT "
            "with the lowest error among those below the threshold (per error type); recall = matches / "
            "targets. AUC (VOCap) from the thresholds at which each target becomes matched; mean "
            "rotation/translation errors over the ADD(-S) matching without threshold",
            "valid_gt_rule": VALID_GT_RULE,
            "rotation_tolerance": c.rot_tol,
            "rotations": "GT and estimate rotations scored as given (no projection onto SO(3)); "
            f"rejected beyond max|R^T R - I| or |det R - 1| > {c.rot_tol:g} or det R <= 0",
            "thresholds": {
                "add_recall_fraction_of_diameter": list(c.add_thresholds),
                "auc_vocap_max_mm": c.auc_max_mm,
                "auc_mean_recall_mm": list(c.auc_recall_mm),
                "mssd_fraction_of_diameter": list(c.mssd_thresholds),
                "mspd_px_at_640": list(c.mspd_thresholds_px),
                "mspd_scale": self.mspd_scale,
                "image_width": self.image_width,
                "image_width_source": self.width_source,
                "visib_gt_min": c.visib_gt_min,
                "max_sym_disc_step": c.max_sym_disc_step,
            },
        }


def _progress(total: int, enabled: bool, desc: str, unit: str = "pair") -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, mininterval=0.5, leave=False)


def evaluate(
    dataset: BopDataset | str | os.PathLike[str],
    results: Results | str | os.PathLike[str],
    split: str = "test",
    targets: str | os.PathLike[str] | Iterable[Mapping[str, int]] | None = None,
    config: EvalConfig | None = None,
    progress: bool = False,
    **overrides: Any,
) -> EvalResult:
    """One-shot evaluation: ``Evaluator(dataset, split, targets, config).evaluate(results)``.
    Keyword ``overrides`` set :class:`EvalConfig` fields (e.g. ``protocol="ycbv-posecnn"``, whose
    preset defaults apply to the fields not given; see :meth:`EvalConfig.preset`)."""
    if overrides:
        # a protocol preset sets its defaults (e.g. visib_gt_min) unless given explicitly
        base = config or EvalConfig.preset(overrides.get("protocol", DEFAULT_PROTOCOL))
        fields = {k: getattr(base, k) for k in base.__dataclass_fields__}
        unknown = set(overrides) - set(fields)
        if unknown:
            raise InvalidInputError(f"unknown evaluation option(s): {', '.join(sorted(unknown))}")
        fields.update(overrides)
        config = EvalConfig(**fields)
    tg = targets if targets is None or isinstance(targets, str | os.PathLike) else list(targets)
    return Evaluator(dataset, split, tg, config).evaluate(results, progress=progress)
