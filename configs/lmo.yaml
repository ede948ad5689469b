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
#   - An epoch is data.epoch_size = 16,000 images: 150 epochs = 150,000 steps of 16 = 2.4 M
#     images, ~48 passes over the 50k PBR images.
# Time per run (reasoned, not measured: no GPU has run it yet; benchmarks/gpu_check.py
# measures it): 0.15-0.35 s/step on one H100 (bf16, channels_last; see configs/ycbv.yaml for the
# arithmetic) -> 6-15 h for 150,000 steps, at most about a day even at 0.5 s/step. `sempose train`
# prints the projected wall time on its device after its first 25 steps.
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
  epoch_size: 16000               # images per epoch (see the header)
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
  epochs: 150                     # x data.epoch_size / batch_size = 150,000 steps
  iterations: null
  batch_size: 16                  # per process
  seed: 0
  amp: auto                       # bf16 on GPUs that support it, else fp16 (GradScaler)
  channels_last: true
  sync_bn: true
  device: auto
  log_every: 50
  val_every: 10000
  ckpt_every: 2000
