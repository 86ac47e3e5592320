# Issue 26: the bundled width-0.25 models retrained with ~12x the compute of synthetic_cpu_small,
# on 48 synthetic drives, validated on 4 other drives (docs/results.md, "Retraining in progress
# (issue 26)"). The data: bash scripts/issue26_data.sh DATA; both runs: bash scripts/issue26_train.sh
# DATA (starts or resumes; the per-frame run adds --set model.memory=none, nothing else differs).
# Only what the paper leaves open differs from synthetic_cpu_small, identically for both models:
#   - clips of 20 frames (the paper's length) from 20-frame chunks of the 60-frame drives
#     (3 clips per drive and epoch, 144 clips, 36 steps of batch 4 per epoch);
#   - 60 epochs = 2,160 steps = 43,200 optimiser updates (K = 1) = 172,800 training frames,
#     12x synthetic_cpu_small's 14,400; lr 1e-3 halved at epochs 30/42/51 (the release's
#     100/140/170 of 200, scaled to 60);
#   - validation every 2 epochs on the 4 validation drives (all 60 frames, no resize, no crop,
#     DIS flow as in training), and the checkpoints kept so that the reported model
#     can be chosen by the validation drives only (a checkpoint every 12 steps, all kept).
# The crop (384x128 of 416x128), batch, K = 1, lr, loss and init are unchanged. Precision:
# fp32 (the paper's) instead of bf16 autocast, a speed setting only: on the AMD EPYC (Zen 3,
# AVX2, no bf16 instructions) this was started on, a bf16 conv step is ~40x slower than fp32
# (3.0 s vs 0.07 s for a 32-channel 3x3 conv on 4x64x192, one thread); keep fp32 on resume.
# Paths are relative to the working directory; issue26_train.sh passes the real ones.
model:
  variant: official
  width: 0.25
  memory: flowgru
  init: residual
  standardise_range: 1.0
  smoothness: second_order
data:
  kind: synthetic
  root: data/issue26/synth_train
  split: null
  gt: auto
  crop: [128, 384]
  clip_length: 20
  chunk_size: 20
  frame_offset: 0
  flow: dis
  workers: 0
optim:
  lr: 1.0e-3
  betas: [0.9, 0.999]
  milestones: [30, 42, 51]
  gamma: 0.5
  grad_clip: 10.0
train:
  epochs: 60
  batch_size: 4
  bptt: 1
  precision: fp32           # see the header: bf16 autocast is ~40x slower on CPUs without bf16 units
  device: cpu
  seed: 0
  log_every: 6
  image_every: 360
  ckpt_every: 12            # 3 a epoch: a stop loses at most 12 steps
  keep_last: 200           # all of them (4.4 MB each): the choice by validation needs them
  progress: false
val:
  root: data/issue26/synth_val
  every: 2
  frames: 60
  sequences: 4
  size: null
  flow: null
  cap: 80.0
  crop: none
