# A small FlowGRU trained on synthetic drives on a 2-core CPU (the reproduction of
# docs/results.md; about 25 minutes per model with one thread):
#   flowgru synth --out data/synth_train --drives 12 --frames 60 --seed 0 --size 416x128
#   flowgru flow --data data/synth_train --method dis
#   flowgru train --config synthetic_cpu_small --out runs/flowgru
#   flowgru train --config synthetic_cpu_small --out runs/per_frame --set model.memory=none
# Differences from the paper's setting, all for a short CPU run: width 0.25, 384x128 crops,
# clips of 10 frames from 20-frame chunks, batch 4, lr 1e-3 with the release's step schedule
# compressed to 40 epochs, bf16 autocast, and the "residual" init (He-normal ReLU convs, the
# flow refine network starting as the identity). Flow: DIS, as the paper.
model:
  variant: official
  width: 0.25
  memory: flowgru
  init: residual
  standardise_range: 1.0   # the bundled models' form (frames on [0, 1]); the release: 255
  smoothness: second_order # as the bundled models were trained; the release's: release
data:
  kind: synthetic
  root: data/synth_train
  split: null              # every 20-frame chunk of every drive
  gt: auto
  crop: [128, 384]         # [height, width]
  clip_length: 10
  chunk_size: 20
  frame_offset: 0
  flow: dis
  workers: 0
optim:
  lr: 1.0e-3
  betas: [0.9, 0.999]
  milestones: [25, 33, 37]  # the release's 100/140/170 of 200 epochs, scaled to 40
  gamma: 0.5
  grad_clip: 10.0
train:
  epochs: 40
  batch_size: 4
  bptt: 1
  precision: bf16
  device: cpu
  seed: 0
  log_every: 5
  image_every: 100
  ckpt_every: 50
  keep_last: 2
val:
  root: null
