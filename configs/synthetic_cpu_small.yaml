# A small FlowGRU trained on synthetic drives on a laptop-class CPU (2 cores, < 1 hour):
#   flowgru synth --out data/synthetic --drives 4 --frames 60 --seed 0
#   flowgru train --config synthetic_cpu_small --out runs/synthetic_cpu_small
# Ground-truth flow of the synthetic renderer (flow_gt/); use data.flow=dis to train as on
# KITTI. Step time measured with benchmarks/bench_train.py.
model:
  variant: official
  width: 0.25
data:
  kind: synthetic
  root: data/synthetic
  split: null              # every 10-frame chunk of every drive
  gt: auto
  crop: [96, 320]          # [height, width]
  clip_length: 5
  chunk_size: 10
  frame_offset: 0
  flow: gt
  workers: 0
optim:
  lr: 1.0e-4
  betas: [0.9, 0.999]
  milestones: [30, 42, 51]  # the release's 100/140/170 of 200, scaled to 60 epochs
  gamma: 0.5
train:
  epochs: 60
  batch_size: 4
  bptt: 1
  precision: fp32
  device: cpu
  log_every: 5
  image_every: 50
  ckpt_every: 50
  keep_last: 2
val:
  root: data/synthetic
  every: 10
  frames: 20
  sequences: 2
  flow: gt
