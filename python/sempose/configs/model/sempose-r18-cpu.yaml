# Small SEMPose for CPU training on the embedded synthetic default (about 15 minutes on 2 cores).
# ResNet-18 from scratch (trainable BatchNorm), TS-FPN and heads at 64 channels (GroupNorm 16),
# 2 convs in the class/box towers, 2+1 depthwise-separable convs in the iterative pose heads
# (one iteration, as in the paper). The structure is the paper's; only widths and depths are
# reduced. The demo trains it at 160x120 input (model_overrides.input_size); measured on this
# project's 2-core machine (2 torch threads, bf16 autocast on its AMX CPU): a training step with
# batch 8 takes 0.30-0.37 s (2178-2663 steps in the demo's 13.5 minutes of training).
# Options for other budgets: backbone.width (scaled channels), neck.levels (3 = P3-P5).
name: sempose-r18-cpu
objects: [1, 2, 3, 4, 5, 6, 7, 8]  # the synthetic default (sempose synth); the trainer may override
input_size: [320, 240]          # [width, height]
assigner: visible_mbd
ablations: []
backbone:
  name: resnet18
  weights: null
  norm: bn
  frozen_stages: 0
neck:
  type: tsfpn
  channels: 64
  attention_kernel: 7
head:
  channels: null
  num_convs: 2
  gn_groups: 16
  prior_prob: 0.01
  pose_head: iterative
  pose_convs: 2
  iter_convs: 1
  iterations: 1
  first_kernel: 1                # PInM conv after CoordConv; the paper gives no size (1: latency, see bench_model)
coder:
  rotation: 6d
  translation: offset_depth
  focal_ref: 1000.0
  rotation_frame: egocentric    # the paper; allocentric = R relative to the viewing ray (GDR-Net)
loss:
  cls: 1.0
  box: 1.0
  rot: 1.0
  trans_xy: 10.0
  trans_z: 10.0
  focal_alpha: 0.25
  focal_gamma: 2.0
  translation: split
  symmetric_rotation: false
postprocess:
  score_thresh: 0.05
  topk_candidates: 1000
  pre_nms_topk: 1000
  nms_thresh: 0.6
  max_detections: 100
