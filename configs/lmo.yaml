# SEMPose paper recipe on LM-O (paper Sec. 4.1), as a GPU user would run it:
#   AdamW (lr 4e-4, betas 0.9/0.999, wd 5e-4, eps 1e-8), OneCycle peaking at 4e-4 with linear
#   warm-up over the first 0.5 % of the steps then linear decay, grad clipping at L2 norm 35,
#   batch 16, 150 epochs, ResNet-50 + TS-FPN, 640x480 input.
#   Training data: PBR only (train_pbr, rendered for the LM objects); test: the LM-O real test images.
# What the paper does not state, chosen as its peers (GDR-Net, EfficientPose, RADet, mmdetection's FCOS):
#   - ImageNet ResNet-50 (torchvision IMAGENET1K_V1) with FrozenBatchNorm2d and a frozen stem +
#     layer1. Offline, put resnet50-0676ba61.pth into $TORCH_HOME/hub/checkpoints (the error says
#     where) or --set model_overrides.backbone.weights=/path/to/resnet50.pth.
#   - GT with visib_fract < 0.1 get no positives and are ignored by the loss (data.min_visib_fract):
#     PBR scenes hold many almost hidden objects.
#   - PBR-to-real augmentation as GDR-Net: background replacement with random real images (p 0.5,
#     needs a folder: --set data.augment.background_dir=/data/VOCdevkit/VOC2012/JPEGImages),
#     colour (multiply, contrast, HSV, add; p 0.8), blur, noise and cut-out (coarse dropout).
#   - Model selection on a held-out PBR scene (49), never on the test split.
# Schedule: 150 epochs, each one pass over the training images (as the paper and mmdetection count
# an epoch): data.epoch_size = 49,000 = BOP's 50,000 LM PBR images - the 1,000 of held-out scene 49.
# 150 epochs x 3,062 steps of 16 = 459,300 steps = 7.35 M images. `--print-config` prints this and,
# where data.root is readable, says whether the dataset there has as many images.
# Time per run (an estimate: no measured step time exists yet; benchmarks/gpu_check.py measures
# it and `sempose train` prints the projection after 25 steps): ~9 TFLOP per step of 16 (torch's
# FlopCounterMode; see configs/ycbv.yaml) -> 0.04-0.09 s/step at 10-25 % of an H100's dense bf16
# peak, 5-12 h for 459,300 steps; on the paper's RTX 4090D 0.25-0.6 s/step, 1.3-3 days.
# Dataset paths are arguments:
#   sempose train --config configs/lmo.yaml --set data.root=/data/bop/lmo \
#       --set data.augment.background_dir=/data/VOCdevkit/VOC2012/JPEGImages --out runs/lmo
#   torchrun --nproc_per_node 4 -m sempose.cli train --config configs/lmo.yaml \
#       --set data.root=/data/bop/lmo --set data.augment.background_dir=... \
#       --set schedule.batch_size=4 --out runs/lmo   # 4 GPUs x 4 = 16
model: sempose-r50
model_overrides:
  objects: [1, 5, 6, 8, 9, 10, 11, 12]   # the 8 LM-O objects
  input_size: [640, 480]          # [width, height]
  backbone:
    weights: IMAGENET1K_V1        # torch hub cache / download, or a local .pth/.safetensors path
data:
  root: null                      # --set data.root=/path/to/lmo
  train:
    - {split: train_pbr, ratio: 1.0}
  epoch_size: 49000               # = the training images (see the header): one pass per epoch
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
    blur_prob: 0.3
    blur_sigma: 1.5
    noise_prob: 0.3
    noise_std: 8.0
    dropout_prob: 0.3             # cut-out
    dropout_holes: 4
    dropout_size: 0.1
    invert_prob: 0.0
    background_dir: null          # REQUIRED with background_prob > 0: PASCAL VOC 2012 JPEGImages (README, LM-O)
    background_prob: 0.5          # as GDR-Net's CHANGE_BG_PROB on PBR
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
  epochs: 150                     # x 3,062 steps (data.epoch_size // batch_size) = 459,300 steps
  iterations: null
  batch_size: 16                  # per process
  seed: 0
  amp: auto                       # bf16 on GPUs that support it, else fp16 (GradScaler)
  channels_last: true
  sync_bn: true
  device: auto
  log_every: 50
  val_every: 20000                # 23 validations of 200 images
  ckpt_every: 5000
