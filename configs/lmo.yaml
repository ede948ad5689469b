# SEMPose paper recipe on LM-O (paper Sec. 4.1, DESIGN §7):
#   AdamW (lr 4e-4, betas 0.9/0.999, wd 5e-4, eps 1e-8), OneCycle peaking at 4e-4 with linear
#   warm-up over the first 0.5 % of the steps then linear decay, grad clipping at L2 norm 35,
#   batch 16, 150 epochs, ResNet-50 + TS-FPN, 640x480 input.
#   Training data: PBR only (train_pbr, rendered for the LM objects); test: the LM-O real test images.
# Dataset paths are arguments:
#   sempose train --config configs/lmo.yaml --set data.root=/data/bop/lmo --out runs/lmo
#   torchrun --nproc_per_node 4 -m sempose.cli train --config configs/lmo.yaml \
#       --set data.root=/data/bop/lmo --set schedule.batch_size=4 --out runs/lmo   # 4 GPUs x 4 = 16
model: sempose-r50
model_overrides:
  objects: [1, 5, 6, 8, 9, 10, 11, 12]   # the 8 LM-O objects
  input_size: [640, 480]          # [width, height]
data:
  root: null                      # --set data.root=/path/to/lmo
  train:
    - {split: train_pbr, ratio: 1.0}
  epoch_size: null                # samples per epoch (default: all PBR images)
  val:
    split: test
    max_images: 200               # a fixed, evenly spaced subset of the test split
    batch_size: 8
    metric: add_or_adds_recall_0.1d
  min_visib_fract: 0.0
  num_workers: 8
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
    background_dir: null          # e.g. a VOC/COCO image folder; used with background_prob
    background_prob: 0.0              # PBR images already have random backgrounds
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
  epochs: 150
  iterations: null
  batch_size: 16                  # per process
  seed: 0
  amp: auto                       # bf16 on GPUs that support it, else fp16
  channels_last: true
  device: auto
  log_every: 50
  val_every: 20000
  ckpt_every: 2000
