# CPU training on the embedded synthetic default, sized for 20 minutes on a 2-core machine: the
# demo's dataset recipe (5 objects standing on a table in their most probable rest pose, 2-5
# per image at 0.4-0.9 m, 320x240 images with YCB-V's camera at half resolution), read at 160x120.
# Same optimiser and schedule shape as the paper (AdamW + OneCycle + clipping); a small network
# (sempose-r18-cpu: ResNet-18 from scratch, 64-channel TS-FPN/heads) and more, larger-lr steps.
# Model selection on a held-out training scene (train_pbr scene 7 = its last 100 images, removed
# from training), never on the test split, which stays for `sempose eval`:
#   sempose synth --out datasets/synth --train-images 800 --test-images 100 --images-per-scene 100 \
#       --width 320 --height 240 --K 533.389 533.7435 156.49345 120.65545 \
#       --object-ids 1,2,6-8 --rotations tabletop --rest-poses 1 --depth 400-900 --objects-per-image 2-5
#   sempose preprocess --dataset-root datasets/synth --split train_pbr
#   sempose train --config configs/synth-cpu.yaml --set data.root=datasets/synth --out runs/synth
model: sempose-r18-cpu
model_overrides:
  objects: [1, 2, 6, 7, 8]
  input_size: [160, 120]          # half the images' resolution: ~2x the steps of 320x240 per minute
  loss:
    symmetric_rotation: true      # min over the symmetries of models_info (can, crate)
    rotation_loss: chordal        # as the demo (sempose.demo.TRAIN_CONFIG says why)
  postprocess:
    score_thresh: 0.01            # BOP matching keeps the best-scored estimate per object anyway
data:
  root: null                      # --set data.root=datasets/synth
  train:
    - {split: train_pbr, ratio: 1.0}
  val:
    split: train_pbr              # held out: scene 7 is removed from training
    scenes: [7]                   # needs >= 800 images at 100 per scene; fewer: --set data.val.scenes=[<a scene>]
    max_images: 24                # evenly spaced over the scene
    batch_size: 8
    score_threshold: 0.01
    metric: add_or_adds_recall_0.1d
  visibility_cache: default       # from `sempose preprocess` (computed on the fly when absent)
  num_workers: 1                  # 2 cores: one trains, one loads
  augment:
    enabled: true
    color_prob: 0.5
    brightness: 0.25
    contrast: 0.25
    saturation: 0.25
    hue: 0.02
    add: 15.0
    blur_prob: 0.05
    noise_prob: 0.1
    noise_std: 4.0
    dropout_prob: 0.0
    scale: 0.0
    shift: 0.0
    crop: null  # [w, h]: train on random windows of the input-size image
optim:
  lr: 1.0e-3                      # OneCycle peak (the paper: 4e-4 at batch 16 over 150 epochs)
  warmup_frac: 0.03
  clip_grad_norm: 35.0
schedule:
  # One step (batch 8, 160x120, forward + backward + AdamW) takes about 0.5 s on 2 idle cores:
  # 2000 steps and 7 validations fit in about 18 minutes. time_limit_min stops cleanly (final
  # validation + latest.pt) if the machine is busier than that.
  iterations: 2000
  batch_size: 8
  seed: 0
  device: cpu
  threads: null
  log_every: 10
  val_every: 250
  ckpt_every: 250
  time_limit_min: 20
