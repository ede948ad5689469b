"""Pose evaluation on BOP splits (``sempose eval``; docs/design.md, "Metrics and protocols"),
usable from Python::

    from sempose.evaluation import Evaluator, evaluate, format_table, write_report

    res = evaluate("datasets/ycbv", "sempose_ycbv-test.csv", protocol="ycbv-posecnn")
    print(format_table(res)); write_report(res, "eval_out")

    ev = Evaluator(dataset_root, "test")          # prepare GT/models once (training validation)
    ev.evaluate(Results.from_records(preds)).metrics["overall"]["auc_adds_vocap"]

**Targets**: ``test_targets_bop19.json`` when present (or ``targets=``), else every GT object
of every image with ``visib_fract >= visib_gt_min``. The *valid* GT instances of a target are its
``inst_count`` most visible ones (``visib_gt_min = -1``, the ``bop19`` preset, as bop_toolkit), or
those with ``visib_fract >= visib_gt_min``, at most ``inst_count``; only they are matched, and
they are what the recalls count (bop_toolkit ``score.py``; docs/metrics.md).
**Matching** exactly as bop_toolkit's ``match_poses`` (per error type and **per threshold**;
:mod:`sempose.evaluation.matching`): per (image, object) the top ``inst_count`` estimates by
score; at each threshold, greedy by descending score to the unmatched valid GT with the lowest
error among those strictly below the threshold. Recall = matches / targets. **Rotations** of
GT and estimates are scored as given, as bop_toolkit does (real BOP files are orthonormal only
to about 1e-2); one further than ``rot_tol`` (default 0.1) from SO(3), or with det <= 0, is an
error naming the file and line / scene_gt.json entry. Errors come from :mod:`sempose.metrics`.
**Protocols** (``protocol=`` / ``sempose eval --protocol``; one row each in
:data:`~sempose.evaluation.protocols.PROTOCOLS`, beside the table of what is known per dataset,
:data:`~sempose.evaluation.protocols.DATASETS`): ``bop19``, ``ycbv-posecnn``, ``lmo`` reproduce
published tables (headline numbers in ``metrics.json["protocol_summary"]``);
``bop-symmetries`` / ``posecnn-symmetries`` (older names ``bop`` / ``posecnn``) only choose the
symmetric-object set. :func:`read_image_list` /
:func:`targets_from_images` build targets from PoseCNN's ``keyframe.txt`` (``sempose targets``).

``metrics.json`` (:func:`write_report`; recall and AUC values in percent; ``null`` = undefined):

- ``schema`` (``"sempose.eval/1"``), ``dataset_root``, ``split``, ``results_file``, ``protocol``,
  ``symmetric_obj_ids`` (objects scored with ADD-S in ADD(-S)) and ``symmetric_source``,
  ``targets_source``, ``models_dir`` and ``models_info`` (the file used), ``matching`` (the rule
  in words), ``rotation_tolerance``, ``protocol_summary``, ``thresholds`` (all thresholds
  used, ``mspd_scale`` = image_width / 640; the tests are bop_toolkit's: ``mssd / diameter < θ``,
  ``mspd · 640 / image_width < θ``), ``valid_gt_rule`` (in words), ``warnings`` (targets with
  fewer GT instances than inst_count).
- ``counts``: ``targets`` (valid GT instances), ``inst_count_sum``,
  ``targets_with_fewer_gt_than_inst_count``, ``gt_beyond_inst_count`` (eligible by visibility
  but beyond inst_count), ``target_groups``, ``gt_below_visib_gt_min``,
  ``estimates_in_file``, ``estimates_not_in_targets`` (ignored: image/object is not a target),
  ``estimates_beyond_inst_count`` (ignored: below the top inst_count), ``estimates_evaluated``,
  ``matched``, ``missed`` (= targets − matched).
- ``time``: ``images_with_time``, ``mean_time_per_image_s`` (images whose time is not −1).
- ``timing_s``: wall seconds of the evaluation steps (``prepare_gt``, ``read_results``,
  ``load_models``, ``pose_errors`` with ``pose_errors_<metric>`` per metric, ``matching``).
- ``overall`` (pooled over all target instances), ``mean_over_objects`` (mean of the per-object
  values) and ``per_object[obj_id]`` (plus ``symmetric``, ``diameter_mm``), each with:
  ``targets, estimates, matched, missed``;
  ``add_or_adds_recall_{0.02,0.05,0.1}d`` and ``adds_recall_{...}d`` (threshold × diameter);
  ``auc_adds_vocap``, ``auc_add_or_adds_vocap`` (PoseCNN/VOCap: area under the accuracy curve up
  to 10 cm, normalised to 100); ``auc_adds_mean_recall``, ``auc_add_or_adds_mean_recall``
  (GDR-Net: mean recall at 1, 2, ..., 10 cm); ``mean_rotation_error_deg`` and
  ``mean_translation_error_cm`` (over matched targets, ADD(-S) matching; paper Table 3), their
  ``median_*`` counterparts, and ``mean/median_rotation_error_sym_deg`` (the rotation error
  reduced by the object's ``models_info`` symmetries: the minimum over the symmetry set; equal to
  the plain one for objects without symmetries);
  ``ar_mssd`` / ``ar_mspd`` (BOP average recall over 0.05..0.5 × diameter / 5..50 px × scale)
  with the per-threshold ``mssd_recalls`` / ``mspd_recalls``.
"""

from sempose.evaluation.aggregation import EvalResult
from sempose.evaluation.evaluator import Evaluator, evaluate
from sempose.evaluation.matching import PairTable, count_at, effective_errors, greedy_match, match_at
from sempose.evaluation.protocols import (
    DATASETS,
    POSECNN_YCBV_SYMMETRIC,
    PROTOCOL_ALIASES,
    PROTOCOLS,
    EvalConfig,
)
from sempose.evaluation.report import format_table, plot_curves, write_report
from sempose.evaluation.targets import read_image_list, targets_from_images

__all__ = [
    "DATASETS",
    "POSECNN_YCBV_SYMMETRIC",
    "PROTOCOLS",
    "PROTOCOL_ALIASES",
    "EvalConfig",
    "EvalResult",
    "Evaluator",
    "PairTable",
    "count_at",
    "effective_errors",
    "evaluate",
    "format_table",
    "greedy_match",
    "match_at",
    "plot_curves",
    "read_image_list",
    "targets_from_images",
    "write_report",
]
