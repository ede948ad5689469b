"""Loader throughput vs the training step's demand: can one loader worker keep a step fed?

Measures, on the CPU:

1. **loader images/s per worker**: :class:`sempose.data.dataset.BopTrainDataset` ``__getitem__``
   in this process (= one DataLoader worker): decoding + resize + augmentation (colour chain,
   scale/shift) + label assignment through the Rust core (``visible_mbd``, on the fly);
2. **training demand images/s**: the CPU training step of ``configs/synth-cpu.yaml``'s network
   (forward + loss + backward + AdamW step, batch 8, ``torch`` threads as in the config) on the
   same samples.

The figure is ``ratio = loader / demand`` with target ``>= 3`` (one worker feeds the CPU step three
times over; a GPU step is fed by adding workers, images/s per worker being the unit).

Data: ``--data ROOT --split S`` (e.g. ``sempose synth`` output), otherwise a generated BOP split
of 640x480 images with 4 objects each (boxes 60-220 px), written with
:class:`sempose.data.bop.BopWriter` into a temporary folder.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def make_split(root: Path, n_images: int = 24, seed: int = 0) -> None:
    import trimesh
    from scipy.spatial.transform import Rotation

    from sempose.data.bop import BopWriter

    rng = np.random.default_rng(seed)
    w = BopWriter(root)
    K = np.array([[572.4, 0, 319.5], [0, 573.6, 239.5], [0, 0, 1]])
    w.write_camera(K, 640, 480, depth_scale=1.0)
    meshes = {}
    for i in range(1, 6):
        m = trimesh.creation.box(extents=rng.uniform(40, 120, 3))
        m.visual.vertex_colors = rng.integers(0, 256, (len(m.vertices), 4)).astype(np.uint8)
        meshes[i] = m
    w.write_models(meshes)
    cams, gts, infos = {}, {}, {}
    for im in range(n_images):
        img = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3)).astype(np.uint8), (0, 0), 3)
        g_list, i_list, masks = [], [], []
        for oid in rng.choice(np.arange(1, 6), 4, replace=False):
            bw, bh = rng.integers(60, 220, 2)
            x, y = int(rng.integers(0, 640 - bw)), int(rng.integers(0, 480 - bh))
            color = rng.integers(0, 256, 3)
            cv2.ellipse(
                img, (x + bw // 2, y + bh // 2), (int(bw) // 2, int(bh) // 2), 0, 0, 360, color.tolist(), -1
            )
            mask = np.zeros((480, 640), bool)
            mask[y : y + bh, x : x + bw] = True
            u, v = x + bw / 2, y + bh / 2
            z = float(rng.uniform(600, 1200))
            t = np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
            g_list.append({"obj_id": int(oid), "R": Rotation.random(random_state=rng).as_matrix(), "t": t})
            i_list.append(
                {
                    "bbox_obj": [x, y, int(bw), int(bh)],
                    "bbox_visib": [x, y, int(bw), int(bh)],
                    "px_count_all": int(bw * bh),
                    "px_count_valid": int(bw * bh),
                    "px_count_visib": int(bw * bh),
                    "visib_fract": 1.0,
                }
            )
            masks.append(mask)
        w.write_image("train_pbr", 0, im, img, masks=masks, masks_visib=masks, rgb_ext="jpg")
        cams[im], gts[im], infos[im] = {"K": K, "depth_scale": 1.0}, g_list, i_list
    w.write_scene_json("train_pbr", 0, cams, gts, infos)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--split", default="train_pbr")
    ap.add_argument("--samples", type=int, default=48)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="training config override")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "python"))
    import torch

    from sempose.data.bop import BopDataset
    from sempose.data.dataset import BopTrainDataset, ResumableSampler, collate
    from sempose.model import build_model
    from sempose.train.config import load_config
    from sempose.train.run import load_model_config, loss_symmetries
    from sempose.train.trainer import sempose_step

    cfg = load_config(ROOT / "configs" / "synth-cpu.yaml", ["data.root=unused", *args.overrides])
    torch.set_num_threads(cfg.schedule.threads or 2)
    cv2.setNumThreads(1)
    mcfg = load_model_config(cfg)
    tmp = None
    if args.data is None:
        tmp = tempfile.TemporaryDirectory()
        data_root = Path(tmp.name) / "bench"
        make_split(data_root)
        split_name = "train_pbr"
    else:
        data_root, split_name = args.data, args.split
    split = BopDataset(data_root).split(split_name)
    objects = sorted({g["obj_id"] for s, i in split.image_ids[:50] for g in split.gts(s, i)})
    if not set(objects) <= set(mcfg.objects):
        mcfg = load_config_with_objects(cfg, objects)
    # one worker = one thread for the Rust assigner too (as in DataLoader workers)
    ds = BopTrainDataset(
        [(split, 1.0)],
        mcfg.objects,
        mcfg.input_size,
        cfg.data.augment,
        mcfg.assigner,
        assign_kwargs={"num_threads": 1, **mcfg.assign_kwargs()},
        # as sempose train builds it: the symmetry targets when the loss needs them
        symmetries=loss_symmetries(BopDataset(data_root), mcfg.objects)
        if mcfg.loss.symmetric_rotation
        else None,
    )
    sampler = ResumableSampler([len(ds)], seed=0)
    keys = [k for _, k in zip(range(args.samples), _cycle(sampler), strict=False)]

    # 1. loader, one process = one worker
    ds[keys[0]]  # warm-up (imports, caches)
    t0 = time.perf_counter()
    samples = [ds[k] for k in keys]
    loader_ips = len(keys) / (time.perf_counter() - t0)

    # 2. training step demand
    torch.manual_seed(0)
    model = build_model(mcfg).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    bs = cfg.schedule.batch_size
    batches = [collate(samples[i : i + bs]) for i in range(0, len(samples) - bs + 1, bs)]
    dev = torch.device("cpu")

    def step(b):
        opt.zero_grad()
        out = sempose_step(model, b, dev)
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        opt.step()

    step(batches[0])  # warm-up
    t0 = time.perf_counter()
    for i in range(args.steps):
        step(batches[i % len(batches)])
    train_ips = args.steps * bs / (time.perf_counter() - t0)
    ratio = loader_ips / train_ips
    print(
        f"loader: {loader_ips:.1f} images/s per worker (decode + augment + labels, "
        f"{mcfg.input_size[0]}x{mcfg.input_size[1]}, strategy {mcfg.assigner})"
    )
    print(
        f"train step demand: {train_ips:.1f} images/s (batch {bs}, {torch.get_num_threads()} threads, "
        f"{mcfg.name})"
    )
    print(f"ratio {ratio:.2f} (target >= 3)")
    if tmp is not None:
        tmp.cleanup()
    print(
        json.dumps(
            {
                "benchmark": "loader",
                "figures": [
                    {
                        "name": "loader images/s per worker",
                        "value": round(loader_ips, 2),
                        "unit": "img/s",
                        "baseline": round(train_ips, 2),
                        "baseline_name": "CPU training step demand (img/s)",
                        "ratio": round(ratio, 3),
                        "target": ">= 3",
                        "pass": bool(ratio >= 3.0),
                    },
                ],
            }
        )
    )
    return 0


def _cycle(sampler):
    epoch = 0
    while True:
        sampler.set_epoch(epoch)
        yield from sampler
        epoch += 1


def load_config_with_objects(cfg, objects):
    from sempose.model import load_config as load_model

    over = dict(cfg.model_overrides or {})
    over["objects"] = list(objects)
    return load_model(cfg.model, over)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    sys.exit(main())
