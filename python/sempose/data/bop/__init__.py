"""BOP datasets: reading (:mod:`.reader`), writing (:mod:`.writer`), ``models_info.json``
(:mod:`.models_info`). The file formats are described in docs/design.md, "BOP formats".

Layout handled (``root`` is a dataset folder such as ``lmo/`` or ``ycbv/``)::

    camera.json | camera_*.json        intrinsics of the sensor (fx, fy, cx, cy, width, height, depth_scale)
    models/ (models_eval/, ...)        models_info.json + obj_{obj_id:06d}.ply (mm, colours, normals)
    test_targets_bop19.json            [{scene_id, im_id, obj_id, inst_count}, ...]
    <split>/{scene_id:06d}/            one folder per scene of a split (train_pbr, test, ...)
        scene_camera.json              {im_id: {cam_K (9, row-major), depth_scale, ...}}
        scene_gt.json                  {im_id: [{obj_id, cam_R_m2c (9, row-major), cam_t_m2c (3, mm)}]}
        scene_gt_info.json             {im_id: [{bbox_obj, bbox_visib (x,y,w,h px), px_count_*, visib_fract}]}
        rgb/ | gray/                   {im_id:06d}.png | .jpg | .tif
        depth/                         {im_id:06d}.png, uint16, value · depth_scale = mm
        mask/, mask_visib/             {im_id:06d}_{gt_idx:06d}.png, gt_idx = index in scene_gt

Conventions: millimetres everywhere, ``x_cam = R @ x_model + t``; JSON keys are strings of
integers (converted to ``int`` by the reader). Every missing or malformed file raises
:class:`sempose.DatasetError` naming the file.
"""

# atomic_write_*: the writer's no-fsync atomic writes, still imported by modules outside data/;
# new code calls sempose.atomic directly.
from sempose.data.bop.files import atomic_write_bytes, atomic_write_text
from sempose.data.bop.models_info import compute_model_info
from sempose.data.bop.reader import BopDataset, BopSplit, GtRecord
from sempose.data.bop.writer import BopWriter

__all__ = [
    "BopDataset",
    "BopSplit",
    "BopWriter",
    "GtRecord",
    "atomic_write_bytes",
    "atomic_write_text",
    "compute_model_info",
]
