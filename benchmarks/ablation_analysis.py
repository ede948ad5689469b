"""Where the positives of the two label assigners (A0 ``visible_mbd``, E0 ``center``) fall on the
ablation's data: for each positive point of a GT, whether its anchor pixel (at the network input,
``--input-size``, default the study's 320x240) lies on the GT's own visible pixels, on another
object, or on the background, by the GT's visib_fract; and the overlap of the two strategies'
positive sets (docs/ablation.md, E0).

    python benchmarks/ablation_analysis.py --data runs/ablation/data --images 100 \
        [--input-size 320 240] [--json out.json]

Augmentation is off, so the labels are those of the unaugmented training images.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

BINS = ((0.0, 0.3), (0.3, 0.7), (0.7, 1.01))


def analyze(root: str | Path, images: int, input_size: Sequence[int] = (320, 240),
            objects: Sequence[int] = (1, 2, 6, 7, 8)) -> dict[str, Any]:  # fmt: skip
    import cv2

    from sempose.data.bop import BopDataset
    from sempose.data.dataset import BopTrainDataset

    ds = BopDataset(root)
    split = ds.split("train_pbr")
    w, h = int(input_size[0]), int(input_size[1])
    sets = {
        s: BopTrainDataset([(split, 1.0)], objects=objects, input_size=(w, h), strategy=s,
                           visibility_cache="default" if s == "visible_mbd" else None)
        for s in ("visible_mbd", "visible_mask", "center")
    }  # fmt: skip
    counts = {s: {b: np.zeros(4) for b in range(len(BINS))} for s in sets}  # own, other, bg, gts
    inter = union = 0  # visible_mbd (A0) against center (E0)
    n_img = min(images, len(sets["center"]))
    for idx in range(n_img):
        samples = {s: d.load(idx) for s, d in sets.items()}
        meta = samples["center"]["meta"]
        gts = [g for g in split.gts(meta["scene_id"], meta["im_id"]) if g["obj_id"] in objects]
        if len(gts) != meta["num_gt"] or any(x["meta"]["num_gt"] != len(gts) for x in samples.values()):
            continue  # a box left the image: indices would not match
        vis = [
            cv2.resize(split.mask_visib(meta["scene_id"], meta["im_id"], int(g["gt_idx"])).astype(np.uint8),
                       (w, h), interpolation=cv2.INTER_NEAREST) > 0
            for g in gts
        ]  # fmt: skip
        owner = np.full((h, w), -1)
        for gi, m in enumerate(vis):
            owner[m] = gi
        pos = {}
        for s, x in samples.items():
            gidx = x["targets"]["gt_index"].numpy()
            anchors = x["targets"]["anchors"].numpy()
            p = np.flatnonzero(gidx >= 0)
            pos[s] = set(zip(p.tolist(), gidx[p].tolist(), strict=True))
            xs = np.clip(anchors[p, 0].astype(int), 0, w - 1)
            ys = np.clip(anchors[p, 1].astype(int), 0, h - 1)
            on = owner[ys, xs]
            for gi, g in enumerate(gts):
                b = next(k for k, (lo, hi) in enumerate(BINS) if lo <= float(g["visib_fract"]) < hi)
                sel = gidx[p] == gi
                c = counts[s][b]
                c[0] += np.sum(on[sel] == gi)
                c[1] += np.sum((on[sel] >= 0) & (on[sel] != gi))
                c[2] += np.sum(on[sel] < 0)
                c[3] += 1
        inter += len(pos["visible_mbd"] & pos["center"])
        union += len(pos["visible_mbd"] | pos["center"])
    out: dict[str, Any] = {"images": n_img, "jaccard_positive_sets": inter / max(union, 1), "bins": {}}
    for b, (lo, hi) in enumerate(BINS):
        key = f"{lo:.1f}-{min(hi, 1.0):.1f}"
        out["bins"][key] = {}
        for s in sets:
            own, other, bg, ngt = counts[s][b]
            tot = max(own + other + bg, 1)
            out["bins"][key][s] = {
                "gts": int(ngt),
                "positives_per_gt": round(float(tot / max(ngt, 1)), 2),
                "on_own_visible": round(float(own / tot), 3),
                "on_other_object": round(float(other / tot), 3),
                "on_background": round(float(bg / tot), 3),
            }
    return out


def markdown(res: dict[str, Any]) -> str:
    lines = [
        "| visib_fract | GTs | assigner | positives / GT | on own visible pixels | on another object | "
        "on background |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for key, per in res["bins"].items():
        for s, v in per.items():
            lines.append(
                f"| {key} | {v['gts']} | {s} | {v['positives_per_gt']:.1f} | "
                f"{100 * v['on_own_visible']:.0f} % | {100 * v['on_other_object']:.0f} % | "
                f"{100 * v['on_background']:.0f} % |"
            )
    lines.append("")
    lines.append(f"Jaccard overlap of the two positive sets: {res['jaccard_positive_sets']:.2f} "
                 f"({res['images']} training images).")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="runs/ablation/data")
    ap.add_argument("--images", type=int, default=100)
    ap.add_argument("--json", default=None)
    ap.add_argument("--input-size", type=int, nargs=2, default=[320, 240], metavar=("W", "H"),
                    help="network input size of the labels (default 320 240, the study's)")  # fmt: skip
    ap.add_argument(
        "--errors", nargs="+", default=None, metavar="CHECKPOINT",
        help="instead: median |dx|, |dy|, |dz| and rotation error of these checkpoints",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.errors:
        rows = {str(c): translation_errors(args.data, c) for c in args.errors}
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
        for c, r in rows.items():
            print(c, json.dumps({k: round(v, 1) for k, v in r.items()}))
        return 0
    res = analyze(args.data, args.images, input_size=args.input_size)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    print(markdown(res))
    return 0


def translation_errors(
    root: str | Path, checkpoint: str | Path, max_images: int | None = None
) -> dict[str, float]:
    """Median |Δx|, |Δy|, |Δz| (mm) and median rotation error (deg) of a checkpoint on the test
    split: each GT is matched to the detection of its obj_id whose box centre is nearest to the
    GT's projected centre (score > 0.1, else the best-scored one of that obj_id)."""
    import torch

    from sempose.data.bop import BopDataset
    from sempose.predict import SEMPose, predict_items, split_items

    torch.set_num_threads(1)
    ds = BopDataset(root)
    split = ds.split("test")
    ids = split.image_ids[:max_images] if max_images else split.image_ids
    net = SEMPose.from_checkpoint(checkpoint, device="cpu", score_threshold=0.01)
    err: list[tuple[float, float, float, float]] = []
    for it, _rgb, K, dets, _dt in predict_items(net, split_items(split, ids), 8, progress=False, raw=True):
        for g in split.gts(it.scene_id, it.im_id):
            if float(g.get("visib_fract", 1.0)) < 0.1:
                continue
            same = [d for d in dets if d.obj_id == g["obj_id"]]
            if not same:
                continue
            t = np.asarray(g["t"], float).reshape(3)
            uv = np.asarray(K, float) @ t
            uv = uv[:2] / uv[2]
            conf = [d for d in same if d.score > 0.1] or [max(same, key=lambda d: d.score)]
            d = min(conf, key=lambda d: float(np.hypot(*((d.box[:2] + d.box[2:]) / 2 - uv))))
            dt = np.abs(np.asarray(d.t, float).reshape(3) - t)
            Rg = np.asarray(g["R"], float).reshape(3, 3)
            c = (np.trace(np.asarray(d.R, float).reshape(3, 3).T @ Rg) - 1) / 2
            err.append((dt[0], dt[1], dt[2], float(np.degrees(np.arccos(np.clip(c, -1, 1))))))
    e = np.array(err)
    return {
        "matched": len(e),
        "median_dx_mm": float(np.median(e[:, 0])),
        "median_dy_mm": float(np.median(e[:, 1])),
        "median_dz_mm": float(np.median(e[:, 2])),
        "median_re_deg": float(np.median(e[:, 3])),
    }


if __name__ == "__main__":
    raise SystemExit(main())
