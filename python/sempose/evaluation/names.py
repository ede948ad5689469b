"""One key and one display name per metric, everywhere (``sempose eval``'s table, the report,
the training log and the plots); the glossary in docs/metrics.md is this table in words.

The key is the one of ``metrics.json`` (and of the training history); :func:`label` gives the
display name of any key, including the ``mean_`` / ``overall_`` forms of the protocol summaries.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["METRICS", "Metric", "label"]


@dataclass(frozen=True)
class Metric:
    """``key`` in ``metrics.json``; ``name`` shown to people; ``unit`` (``%`` for every recall,
    average recall and AUC: all on 0-100); ``meaning`` one line for the glossary."""

    key: str
    name: str
    unit: str
    meaning: str


def _rows() -> list[Metric]:
    rows = [
        Metric("ar", "AR", "%", "BOP19 average recall: mean of AR_VSD, AR_MSSD and AR_MSPD"),
        Metric("ar_vsd", "AR_VSD", "%", "mean recall of VSD over τ 0.05-0.5 d and θ 0.05-0.5 (δ 15 mm)"),
        Metric("ar_mssd", "AR_MSSD", "%", "mean recall of MSSD / diameter below 0.05, 0.10, ..., 0.50"),
        Metric("ar_mspd", "AR_MSPD", "%", "mean recall of MSPD · 640 / image width below 5, 10, ..., 50 px"),
    ]
    for th in ("0.02", "0.05", "0.1"):
        rows.append(
            Metric(
                f"add_or_adds_recall_{th}d",
                f"ADD(-S) {th}d",
                "%",
                f"recall of ADD (ADD-S for symmetric objects) below {th} × diameter",
            )
        )
        rows.append(
            Metric(f"adds_recall_{th}d", f"ADD-S {th}d", "%", f"recall of ADD-S below {th} × diameter")
        )
    rows += [
        Metric(
            "auc_adds_vocap", "AUC ADD-S", "%", "PoseCNN/VOCap area under the ADD-S accuracy curve, 0-10 cm"
        ),
        Metric("auc_add_or_adds_vocap", "AUC ADD(-S)", "%", "the same for ADD(-S)"),
        Metric("auc_adds_mean_recall", "AUC ADD-S mr", "%", "GDR-Net: mean ADD-S recall at 1, 2, ..., 10 cm"),
        Metric("auc_add_or_adds_mean_recall", "AUC ADD(-S) mr", "%", "the same for ADD(-S)"),
        Metric(
            "mean_rotation_error_sym_deg",
            "re mean (°)",
            "deg",
            "rotation error reduced by the object's symmetries, mean over matched targets",
        ),
        Metric("median_rotation_error_sym_deg", "re median (°)", "deg", "its median"),
        Metric(
            "mean_rotation_error_deg",
            "re plain mean (°)",
            "deg",
            "plain rotation angle between estimate and GT (not symmetry-reduced), mean over matched targets",
        ),
        Metric("median_rotation_error_deg", "re plain median (°)", "deg", "its median"),
        Metric(
            "mean_translation_error_cm", "te mean (cm)", "cm", "translation error, mean over matched targets"
        ),
        Metric("median_translation_error_cm", "te median (cm)", "cm", "its median"),
        Metric("targets", "targets", "", "valid GT instances to find (bop_toolkit's count)"),
        Metric("estimates", "estimates", "", "estimates evaluated (the top inst_count per target)"),
        Metric("matched", "matched", "", "targets matched by ADD(-S) without threshold"),
        Metric("missed", "missed", "", "targets - matched"),
    ]
    return rows


METRICS: dict[str, Metric] = {m.key: m for m in _rows()}
"""Every reported metric by key."""


def label(key: str) -> str:
    """The display name of ``key`` (``mean_``/``overall_`` prefixes of the protocol summaries
    read "mean ..."/"all ..."); an unknown key comes back unchanged."""
    if key in METRICS:
        return METRICS[key].name
    for prefix, word in (("mean_", "mean "), ("overall_", "")):
        if key.startswith(prefix) and key[len(prefix) :] in METRICS:
            return word + METRICS[key[len(prefix) :]].name
    return key
