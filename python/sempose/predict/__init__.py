"""Inference: ``SEMPose.from_checkpoint(path).predict(image, K)`` and ``sempose predict``.

Quick use::

    from sempose.predict import SEMPose
    net = SEMPose.from_checkpoint("runs/synth/best.pt")
    for det in net.predict(rgb, K):          # rgb (H, W, 3) uint8 RGB, K (3, 3) px
        print(det.obj_id, det.score, det.box, det.R, det.t)   # box x1y1x2y2 px, t in mm

Images of any size are resized to the network input (K follows through
:func:`sempose.geometry.scale_intrinsics`); boxes come back in the original image, R and t in the
original camera (they do not change under a change of intrinsics).

Modules: :mod:`~sempose.predict.predictor` (:class:`SEMPose`, :class:`Detection`),
:mod:`~sempose.predict.pipeline` (batch runs, :func:`run_prediction`) and
:mod:`~sempose.predict.overlays` (the overlays without ground truth).

:func:`run_prediction` (``sempose predict``) runs batches over a BOP split or image files and
writes into ``out_dir``:

- ``{method}_{dataset}-{split}.csv``: BOP results (:func:`sempose.data.results.write_results`);
  ``time`` = the batch's wall time (decode + resize + network + post-processing) divided by the
  number of images in the batch, identical on every row of an image;
- ``json/{scene_id:06d}_{im_id:06d}.json`` (or ``json/<image stem>.json``, with images from
  :func:`glob_items`; ``<stem>_<im_id:06d>`` for stems that repeat): the detections;
- ``overlays/...png``: the image drawn as the report's overlays: per detection the contour of the
  projected model (when the models are known) or the projected 3D bounding box from
  ``models_info.json``, and the 2D box, coloured per object id, with labels and a legend.

The detections are the final ones (:mod:`sempose.predict.final`: a score threshold chosen on
validation, at most a few per object); ``raw=True`` / ``--raw-topk`` gives the network's top-k.
"""

from sempose.predict.final import choose_score_threshold, final_detections
from sempose.predict.overlays import box_corners, draw_overlay, object_color, overlay_selection, project
from sempose.predict.pipeline import (
    ImageItem,
    glob_items,
    load_camera_json,
    predict_items,
    read_rgb,
    run_prediction,
    split_items,
)
from sempose.predict.predictor import Detection, SEMPose

__all__ = [
    "Detection",
    "ImageItem",
    "SEMPose",
    "box_corners",
    "choose_score_threshold",
    "draw_overlay",
    "final_detections",
    "glob_items",
    "load_camera_json",
    "object_color",
    "overlay_selection",
    "predict_items",
    "project",
    "read_rgb",
    "run_prediction",
    "split_items",
]
