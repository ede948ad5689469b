# A SHORTER BUDGET than the paper's recipe (configs/ycbv.yaml), for a first run or a sweep: the same
# network, data, augmentation and optimiser, but 150 "epochs" of data.epoch_size = 16,000 images:
# 150,000 steps = 2.4 M images, a tenth of the paper's 150 passes (1,520,550 steps, 24.3 M images).
# What it gives up: the OneCycle decay runs 10x faster, each real image is seen ~10 times and each
# PBR image ~24 times instead of ~108 and ~248; expect lower recalls than the paper's, by an amount
# nobody has measured here. Time per run (estimate, as configs/ycbv.yaml): 0.04-0.09 s/step on an
# H100, 2-4 h; on an RTX 4090D 0.25-0.6 s/step, 10-25 h.
#   sempose train --config configs/ycbv-short.yaml --set data.root=/data/bop/ycbv --out runs/ycbv-short
# The rest of this header is configs/ycbv.yaml's.
# SEMPose paper recipe on YCB-V (paper Sec. 4.1), as a GPU user would run it:
#   AdamW (lr 4e-4, betas 0.9/0.999, wd 5e-4, eps 1e-8), OneCycle peaking at 4e-4 with linear
#   warm-up over the first 0.5 % of the steps then linear decay, grad clipping at L2 norm 35,
#   batch 16, 150 epochs, ResNet-50 + TS-FPN, 640x480 input.
#   Training data: the 80 real sequences (train_real) + PBR (train_pbr); test: the 12 test sequences.
# What the paper does not state, chosen as its peers (GDR-Net, EfficientPose, RADet, mmdetection's FCOS):
#   - ImageNet ResNet-50 (torchvision IMAGENET1K_V1 = mmdetection's torchvision://resnet50) with
#     FrozenBatchNorm2d and a frozen stem + layer1 (model sempose-r50: norm auto, frozen_stages
#     null). Offline, put resnet50-0676ba61.pth into $TORCH_HOME/hub/checkpoints (the error says
#     where) or --set model_overrides.backbone.weights=/path/to/resnet50.pth.
#   - GT with visib_fract < 0.1 get no positives and are ignored by the loss (data.min_visib_fract).
#   - Model selection on held-out training scenes, never on the test split: PBR scene 49 (all 21
#     objects appear in PBR scenes) is removed from training and validates; best.pt is picked on it.
#   - The real:PBR mix is not stated either: half and half (data.train ratios).
# Schedule: 150 epochs, each a full pass's worth of images as the paper (and mmdetection, whose
# epoch is one pass over the dataset) count it: data.epoch_size = 162,198 = BOP's 113,198
# train_real + 50,000 train_pbr images - the 1,000 of held-out PBR scene 49. At the 0.5:0.5 mix an
# epoch draws 81,099 of each, i.e. 0.72 passes over the real and 1.66 over the PBR images.
# 150 epochs x 10,137 steps of 16 = 1,520,550 steps = 24.3 M images. `--print-config` prints this
# and, where data.root is readable, says whether the dataset there has as many images.
# configs/ycbv-short.yaml is the same recipe on a tenth of the images (150,000 steps).
# Time per run (an estimate: no measured step time exists yet; benchmarks/gpu_check.py measures
# it and `sempose train` prints the projection on its device after 25 steps): torch's
# FlopCounterMode (2 FLOPs per multiply-add) counts 0.137 TFLOP for one 640x480 forward of
# sempose-r50 and 0.57 TFLOP for forward + backward, ~9 TFLOP per step of 16. At 10-25 % of an
# H100's ~990 TFLOP/s dense bf16 that is 0.04-0.09 s/step, 17-38 h for the 1.52 M steps; on the
# paper's RTX 4090D (~150 TFLOP/s) 0.25-0.6 s/step, 4-11 days. The loader must then deliver
# 180-400 images/s: num_workers 12 assumes a 16-core host, and on-the-fly visibility maps may be
# the bound (gpu_check.py measures images/s per worker; `sempose preprocess` caches the maps).
# Dataset paths are arguments:
#   sempose train --config configs/ycbv.yaml --set data.root=/data/bop/ycbv --out runs/ycbv --print-config
#   sempose train --config configs/ycbv.yaml --set data.root=/data/bop/ycbv --out runs/ycbv
#   torchrun --nproc_per_node 4 -m sempose.cli train --config configs/ycbv.yaml \
#       --set data.root=/data/bop/ycbv --set schedule.batch_size=4 --out runs/ycbv   # 4 GPUs x 4 = 16 (SyncBN where BN trains)
model: sempose-r50
model_overrides:
  objects: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
  input_size: [640, 480]          # [width, height]
  backbone:
    weights: IMAGENET1K_V1        # torch hub cache / download, or a local .pth/.safetensors path
data:
  root: null                      # --set data.root=/path/to/ycbv
  train:                          # the real:PBR mix is not given by the paper; half and half
    - {split: train_real, ratio: 0.5}
    - {split: train_pbr, ratio: 0.5}
  epoch_size: 16000               # a tenth of the training images (see the first lines)
  val:
    split: train_pbr              # held-out training scene, never the test split
    scenes: [49]                  # removed from training
    max_images: 200               # evenly spaced over the scene
    batch_size: 8
    metric: add_or_adds_recall_0.1d
  min_visib_fract: 0.1            # below: no positives, ignored by the loss (RADet)
  num_workers: 12
  augment:
    enabled: true
    color_prob: 0.8
    brightness: 0.3
    contrast: 0.3
    saturation: 0.3
    hue: 0.03
    add: 20.0
    blur_prob: 0.2
    noise_prob: 0.2
    dropout_prob: 0.2
    invert_prob: 0.0
    background_dir: null          # e.g. VOCdevkit/VOC2012/JPEGImages; with background_prob > 0
    background_prob: 0.0          # real images have real backgrounds, PBR random ones
    scale: 0.0                    # scale/shift changes K; off to stay with the paper's fixed camera
    shift: 0.0
    crop: null  # [w, h]: train on random windows of the input-size image
optim:
  lr: 4.0e-4
  betas: [0.9, 0.999]
  weight_decay: 5.0e-4
  eps: 1.0e-8
  warmup_frac: 0.005
  div_factor: 25.0
  final_div_factor: 1.0e4
  clip_grad_norm: 35.0
schedule:
  epochs: 150                     # x 1,000 steps = 150,000 steps
  iterations: null
  batch_size: 16                  # per process
  seed: 0
  amp: auto                       # bf16 on GPUs that support it, else fp16 (GradScaler)
  channels_last: true
  sync_bn: true                   # DDP: trainable BN -> SyncBatchNorm (the frozen backbone BN stays)
  device: auto
  log_every: 50
  val_every: 10000
  ckpt_every: 2000
